"""eval.toy_flow: the Gaussian chunk flow is exact, and the toy policies implement FlowPolicy."""

import numpy as np
import pytest
import torch

from eval.toy_flow import ChunkFlowPolicy, GaussianChunkSampler, oracle_chunks
from wam.core.policy_interface import FlowPolicy, Observation, sample_flow


def test_the_velocity_field_transports_noise_to_the_gaussian():
    mean = np.linspace(-0.5, 0.5, 8 * 7, dtype=np.float32).reshape(8, 7)
    exact = GaussianChunkSampler(mean, 0.0, 4, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(sample_flow(exact), mean, atol=1e-6)  # sigma = 0: every path ends at the mean
    draws = np.stack(
        [
            sample_flow(GaussianChunkSampler(mean * 0, 0.2, 50, torch.Generator().manual_seed(s)))
            for s in range(200)
        ]
    )
    assert abs(draws.mean()) < 0.01 and abs(draws.std() - 0.2) < 0.02  # N(0, 0.2^2) up to Euler error


def test_the_velocity_is_the_flow_matching_target_in_expectation():
    """v(x, tau) = E[x1 - x0 | x_tau = x], checked by Monte Carlo at one tau on a 1-D slice."""
    g = torch.Generator().manual_seed(1)
    mean = np.full((1, 7), 0.3, np.float32)
    s = GaussianChunkSampler(mean, 0.5, 10)
    tau = 0.6
    x0 = torch.randn(400_000, 7, generator=g)
    x1 = 0.3 + 0.5 * torch.randn(400_000, 7, generator=g)
    xt = (1 - tau) * x0 + tau * x1
    near = (xt[:, 0] - 0.4).abs() < 0.01
    target = (x1 - x0)[near, 0].mean()
    v = s.velocity(torch.full((1, 7), 0.4), tau)[0, 0]
    assert abs(float(v) - float(target)) < 0.05


def test_chunk_flow_policy_is_a_flow_policy_and_reproducible():
    def mean(obs):
        return np.full((4, 7), 0.1, np.float32)

    pol = ChunkFlowPolicy(mean, 4, sigma=0.3)
    assert isinstance(pol, FlowPolicy) and pol.horizon == 4 and pol.cameras == ()
    obs = Observation({}, np.arange(8, dtype=np.float32), "t", 0)
    pol.reset("t")
    a = [pol.infer(obs) for _ in range(3)]
    pol.reset("t")
    b = [pol.infer(obs) for _ in range(3)]
    np.testing.assert_array_equal(np.stack(a), np.stack(b))  # seeded from the first observation
    assert not np.allclose(a[0], a[1])  # successive queries draw fresh noise
    assert all(np.abs(x).max() <= 1 for x in a)


def test_oracle_chunks_spec():
    from eval.policy_specs import check_policy_spec, load_policy

    pol = load_policy("eval.toy_flow:oracle_chunks?H=12&sigma=0.05")
    assert pol.horizon == 12 and pol.sigma == 0.05 and callable(pol.attach)
    assert oracle_chunks(H=4).horizon == 4
    takes = r"no option\(s\) \['h'\]; it takes \['H', 'seed', 'sigma', 'steps'\]"
    with pytest.raises(ValueError, match=takes):
        check_policy_spec("eval.toy_flow:oracle_chunks?h=12")
