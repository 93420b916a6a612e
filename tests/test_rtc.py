"""wam.core.execution.rtc: prefix weights, guidance weight, the guided step and RTC sampling."""

import math

import numpy as np
import pytest
import torch

from eval.latency import Latency, LatencyLoop
from eval.toy_flow import ChunkFlowPolicy, GaussianChunkSampler
from wam.core.execution import (
    check_execution,
    guidance_weight,
    guided_velocity,
    make_execution,
    prefix_weights,
)
from wam.core.policy_interface import Observation, sample_flow

E = math.e


def test_prefix_weights_against_hand_computed_values():
    # H=10, d=2, s=4: start 2, end 6 (the reference implementation's docstring example)
    lin = [1, 1, 4 / 5, 3 / 5, 2 / 5, 1 / 5, 0, 0, 0, 0]
    assert prefix_weights(10, 2, 4, "linear") == pytest.approx(lin)
    assert prefix_weights(10, 2, 4, "exp") == pytest.approx([w * (E**w - 1) / (E - 1) for w in lin])
    assert prefix_weights(10, 2, 4, "exp")[2] == pytest.approx(0.8 * (E**0.8 - 1) / (E - 1))  # 0.5706
    assert prefix_weights(10, 2, 4, "ones") == pytest.approx([1] * 6 + [0] * 4)
    assert prefix_weights(10, 2, 4, "zeros") == pytest.approx([1, 1] + [0] * 8)
    # d beyond the tail: start is pushed down to end
    assert prefix_weights(8, 5, 4, "linear") == pytest.approx([1, 1, 1, 1, 0, 0, 0, 0])
    # nothing left of the previous chunk (s = H): no guidance at all; d = 0 with zeros: none either
    assert prefix_weights(6, 2, 6, "ones") == pytest.approx([0] * 6)
    assert prefix_weights(6, 0, 2, "zeros") == pytest.approx([0] * 6)
    assert prefix_weights(6, 0, 2, "linear") == pytest.approx([4 / 5, 3 / 5, 2 / 5, 1 / 5, 0, 0])
    assert prefix_weights(10, 2, 4, "exp").dtype == np.float32


def test_prefix_weights_bad_input():
    with pytest.raises(ValueError, match="schedule 'cubic'"):
        prefix_weights(8, 2, 2, "cubic")
    with pytest.raises(ValueError, match="0 <= s <= H"):
        prefix_weights(8, 2, 9, "exp")


def test_guidance_weight_against_hand_computed_values():
    assert guidance_weight(0.5, 5.0) == pytest.approx(2.0)  # (1/4 + 1/4) / (1/4)
    assert guidance_weight(0.25, 5.0) == pytest.approx((0.0625 + 0.5625) / 0.1875)  # 3.333
    assert guidance_weight(0.75, 5.0) == pytest.approx(10 / 3)  # symmetric
    assert guidance_weight(0.1, 5.0) == 5.0  # 9.11 clipped at beta
    assert guidance_weight(0.1, 100.0) == pytest.approx((0.01 + 0.81) / 0.09)
    assert guidance_weight(0.0, 5.0) == 5.0 and guidance_weight(1.0, 7.0) == 7.0


def linear_field(seed=0, h=4, d=3):
    g = torch.Generator().manual_seed(seed)
    a = 0.3 * torch.randn(h * d, h * d, generator=g, dtype=torch.float64)
    b = torch.randn(h * d, generator=g, dtype=torch.float64)

    def velocity(x, tau):
        return (a @ x.reshape(-1) * (1 + tau) + b).reshape(h, d)

    return a, b, velocity


def test_guided_step_equals_an_explicit_vector_jacobian_product():
    h, d, tau, beta = 4, 3, 0.3, 5.0
    a, b, velocity = linear_field(h=h, d=d)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(h, d, generator=g, dtype=torch.float64)
    target = torch.randn(h, d, generator=g, dtype=torch.float64)
    weights = np.array([1.0, 1.0, 0.5, 0.0])
    got = guided_velocity(velocity, x, tau, target, weights, beta)
    # reference: x1_hat = x + (1 - tau) v = (I + (1 - tau)(1 + tau) A) x + (1 - tau) b, J = d x1_hat / d x
    jac = torch.eye(h * d, dtype=torch.float64) + (1 - tau) * (1 + tau) * a
    v = velocity(x, tau)
    x1_hat = x + (1 - tau) * v
    err = ((target - x1_hat) * torch.as_tensor(weights)[:, None]).reshape(-1)
    want = v + guidance_weight(tau, beta) * (jac.T @ err).reshape(h, d)
    torch.testing.assert_close(got, want)
    # the sign: a small step along the correction brings x1_hat toward the target (tau = 0 noise convention)
    step = 1e-3 * (got - v)
    x1_after = (x + step) + (1 - tau) * velocity(x + step, tau)
    w = torch.as_tensor(weights)[:, None]
    assert ((target - x1_after) * w).norm() < ((target - x1_hat) * w).norm()


def test_zero_weights_leave_the_velocity_unchanged():
    _, _, velocity = linear_field()
    x = torch.randn(4, 3, dtype=torch.float64)
    got = guided_velocity(velocity, x, 0.4, torch.ones(4, 3), np.zeros(4), 5.0)
    torch.testing.assert_close(got, velocity(x, 0.4))


def test_guided_sampling_pulls_the_prefix_onto_the_previous_tail():
    mean = np.zeros((8, 7), np.float32)
    tail = np.full((6, 7), 0.5, np.float32)  # previous chunk from offset 2 on (6 positions)
    rtc = make_execution("rtc:execute=2,schedule=ones")

    def sampler(seed):
        return GaussianChunkSampler(mean, sigma=0.5, steps=10, generator=torch.Generator().manual_seed(seed))

    errs_free, errs_guided = [], []
    for seed in range(5):
        free = sample_flow(sampler(seed))
        guided = rtc.guided_sample(sampler(seed), tail, delay=2, offset=2)
        errs_free.append(np.abs(free[:6] - tail).mean())
        errs_guided.append(np.abs(guided[:6] - tail).mean())
        # the unconstrained future (positions 6, 7: weight 0; the toy's positions are independent)
        np.testing.assert_allclose(guided[6:], free[6:], atol=1e-5)
    assert np.mean(errs_guided) < 0.2 * np.mean(errs_free)


def test_release_samples_the_overlap_freely():
    """schedule=zeros with d = 0 (nothing committed) is exactly unguided sampling, same noise."""
    mean = np.zeros((6, 7), np.float32)
    rtc = make_execution("rtc:execute=2,schedule=zeros")
    s1 = GaussianChunkSampler(mean, 0.5, 8, torch.Generator().manual_seed(3))
    s2 = GaussianChunkSampler(mean, 0.5, 8, torch.Generator().manual_seed(3))
    np.testing.assert_allclose(rtc.guided_sample(s1, np.ones((4, 7)), 0, 2), sample_flow(s2), atol=1e-6)


def plan_discontinuity(spec: str, d: int = 2, s: int = 2, steps: int = 40) -> float:
    """Mean |new - previous| over each switch's editable overlap [d, H - s), toy policy with spread 0.5."""

    def mean(obs):
        return np.full((8, 7), 0.2 * np.sin(obs.step / 5), np.float32)

    policy = ChunkFlowPolicy(mean, 8, sigma=0.5, steps=10)
    ex = make_execution(f"{spec}{',' if ':' in spec else ':'}execute={s}")
    check_execution(ex, policy, d)
    loop = LatencyLoop(ex, policy, Latency(delay=d))
    policy.reset("t")
    for t in range(steps):
        loop.step(t, Observation({}, np.zeros(8, np.float32), "t", t))
    pairs = zip(loop.chunks[:-1], loop.chunks[1:], strict=True)
    gaps = [np.abs(new[d : 8 - s] - old[s + d :]).mean() for old, new in pairs]
    return float(np.mean(gaps))


def test_rtc_keeps_consecutive_chunks_consistent_where_naive_async_does_not():
    naive = plan_discontinuity("naive_async")
    assert plan_discontinuity("rtc:schedule=ones") < 0.3 * naive  # the whole overlap retained
    assert plan_discontinuity("rtc:schedule=exp") < 0.85 * naive  # retained with decaying weights
    # released: only the committed prefix guides; the toy's positions are independent, so the
    # overlap is sampled exactly as without guidance
    assert plan_discontinuity("rtc:schedule=zeros") == pytest.approx(naive)


def test_rtc_guides_the_privileged_state_flow_policy():
    """Guidance through a real FlowPolicy's velocity network (a small untrained StateFlowModel)."""
    from _state_flow_helpers import TASK, observation, small_config, stats

    from wam.policies.state_flow_policy.model import StateFlowModel
    from wam.policies.state_flow_policy.policy import StateFlowPolicy

    torch.manual_seed(0)
    policy = StateFlowPolicy(StateFlowModel(small_config(inference_steps=8)), stats(), seed=3)
    obs = observation(np.random.default_rng(0))
    policy.reset(TASK)
    free = policy.infer(obs)
    tail = np.clip(free[2:] + 0.3, -1, 1)  # a previous chunk's tail, offset 2, that differs from this one
    rtc = make_execution("rtc:execute=2,schedule=ones")
    policy.reset(TASK)  # same noise again
    guided = rtc.guided_sample(policy.flow_sampler(obs), tail, delay=2, offset=2)
    assert guided.shape == (8, 7) and np.abs(guided).max() <= 1
    assert np.abs(guided[:6] - tail).mean() < 0.5 * np.abs(free[:6] - tail).mean()
