"""wam.core.flow_matching: one convention (tau 0 = noise, 1 = data), time sampling, Euler, Wan's timestep."""

import pytest
import torch

from wam.core import flow_matching as fm


def test_interpolant_endpoints_and_velocity():
    g = torch.Generator().manual_seed(0)
    x0, x1 = torch.randn(3, 4, 5, generator=g), torch.randn(3, 4, 5, generator=g)
    assert torch.equal(fm.interpolate(x0, x1, torch.zeros(3)), x0)
    assert torch.equal(fm.interpolate(x0, x1, torch.ones(3)), x1)
    tau = torch.tensor([0.2, 0.5, 0.9])
    eps = 1e-3
    numeric = (fm.interpolate(x0, x1, tau + eps) - fm.interpolate(x0, x1, tau - eps)) / (2 * eps)
    torch.testing.assert_close(numeric, fm.velocity_target(x0, x1), atol=1e-3, rtol=1e-3)


def test_interpolate_per_block_tau_broadcasts_from_the_left():
    x0, x1 = torch.zeros(2, 3, 4, 7), torch.ones(2, 3, 4, 7)
    tau = torch.tensor([[0.0, 0.5, 1.0], [0.25, 0.75, 0.1]])
    out = fm.interpolate(x0, x1, tau)
    assert torch.equal(out[:, :, 0, 0], tau)
    with pytest.raises(ValueError, match="broadcast"):
        fm.interpolate(x0, x1, torch.zeros(3))
    with pytest.raises(ValueError, match="differ in shape"):
        fm.interpolate(x0, x1[:, :2], tau)


@pytest.mark.parametrize("shift", [1.0, 5.0])
@pytest.mark.parametrize("steps", [1, 4, 10])
def test_euler_on_the_exact_velocity_reaches_the_data(steps, shift):
    g = torch.Generator().manual_seed(1)
    x0, x1 = torch.randn(8, 7, generator=g), torch.randn(8, 7, generator=g)
    grid = fm.time_grid(steps, shift)
    assert grid[0] == 0.0 and grid[-1] == 1.0 and bool((grid[1:] > grid[:-1]).all())
    x = x0.clone()
    for k in range(steps):
        x = fm.euler_step(x, fm.velocity_target(x0, x1), float(grid[k]), float(grid[k + 1]))
    torch.testing.assert_close(x, x1, atol=1e-5, rtol=1e-5)


def test_shifted_grid_spends_more_steps_at_high_noise():
    uniform, shifted = fm.time_grid(10, 1.0), fm.time_grid(10, 5.0)
    torch.testing.assert_close(uniform, torch.linspace(0, 1, 11))
    assert bool((shifted[1:-1] < uniform[1:-1]).all())  # tau stays nearer 0 (noise) for longer


def test_sample_time_uniform_shifted_and_beta():
    g = torch.Generator().manual_seed(0)
    u = fm.sample_time((20000,), "uniform", generator=g)
    assert float(u.min()) >= 0.0 and float(u.max()) < 1.0 and abs(float(u.mean()) - 0.5) < 0.01
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    raw = torch.rand(1000, generator=g1)
    s = fm.sample_time((1000,), "shifted", shift=5.0, generator=g2)
    torch.testing.assert_close(s, 1 - 5 * raw / (1 + 4 * raw))
    assert float(s.median()) < 0.25  # shift 5: most samples at high noise (tau near 0)
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    torch.testing.assert_close(
        fm.sample_time((50,), "shifted", 1.0, g1), 1 - fm.sample_time((50,), "uniform", 1.0, g2)
    )
    b = fm.sample_time((40000,), "beta", generator=torch.Generator().manual_seed(5))
    noise = (1 - b) / 0.999  # Beta(1.5, 1): mean 0.6, P(noise < 0.5) = 0.5 ** 1.5
    assert float(b.min()) > 0.0 and abs(float(noise.mean()) - 0.6) < 0.01
    assert abs(float((noise < 0.5).float().mean()) - 0.5**1.5) < 0.01
    with pytest.raises(ValueError, match="time sampling 'logit'"):
        fm.sample_time((3,), "logit")


def test_wan_timestep_runs_the_other_way():
    tau = torch.tensor([0.0, 0.25, 1.0])
    assert fm.to_wan_timestep(tau).tolist() == [1000.0, 750.0, 0.0]
