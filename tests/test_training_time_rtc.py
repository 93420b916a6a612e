"""Training-time real-time chunking: the core pieces, the state flow policy trained with committed prefixes,
and ``--execution rtc_trained``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _execution_helpers import obs_at, value
from _state_flow_helpers import TASK, model_batch, observation, small_config, stats

from eval.latency import Latency, LatencyLoop
from wam.core.execution import ExecutionConfigError, check_execution, make_execution
from wam.core.flow_matching import time_grid
from wam.core.training_time_rtc import prefix_mask, prefixed_euler, sample_delays, schedule_times, start_times
from wam.policies.state_flow_policy.model import StateFlowModel, time_features
from wam.policies.state_flow_policy.policy import StateFlowPolicy


def test_delays_prefixes_and_token_times():
    g = torch.Generator().manual_seed(0)
    d = sample_delays(20_000, 4, generator=g)
    counts = torch.bincount(d, minlength=5).float() / len(d)
    assert d.min() == 0 and d.max() == 4 and torch.allclose(counts, torch.full((5,), 0.2), atol=0.02)
    skewed = torch.bincount(sample_delays(20_000, 4, decay=1.0, generator=g), minlength=5).float()
    assert (skewed[:-1] > skewed[1:]).all()  # p(d) ∝ exp(-d)
    with pytest.raises(ValueError, match="max_delay must be >= 0"):
        sample_delays(3, -1)
    prefix = prefix_mask(torch.tensor([0, 3, 4]), 8)
    assert prefix.sum(1).tolist() == [0, 3, 4] and prefix[1, :3].all() and not prefix[1, 3:].any()
    tau = torch.tensor([0.2, 0.3, 0.4])
    times = schedule_times(start_times(torch.tensor([0, 3, 4]), torch.zeros(3, dtype=torch.int64), 8, 2), tau)
    # sample 1: steps 0-2 committed -> token 0 clean, token 1 (steps 2-3) half committed keeps tau
    assert torch.allclose(times, torch.tensor([[0.2] * 4, [1.0, 0.3, 0.3, 0.3], [1.0, 1.0, 0.4, 0.4]]))


def test_prefixed_euler_keeps_the_committed_actions_exactly():
    seen = []

    def velocity(x, token_tau):
        seen.append((x.clone(), token_tau.clone()))
        return torch.ones_like(x)

    committed = torch.tensor([[0.5] * 7, [-0.25] * 7])
    out = prefixed_euler(velocity, torch.zeros(8, 7), time_grid(4), committed, patch=2)
    assert torch.equal(out[:2], committed)
    assert torch.allclose(out[2:], torch.ones(6, 7))  # x0 = 0 integrated over v = 1 from tau 0 to 1
    for x, token_tau in seen:  # every velocity call sees the prefix clean with tau = 1 on its token
        assert torch.equal(x[:2], committed) and token_tau[0] == 1.0 and (token_tau[1:] < 1).all()
    with pytest.raises(ValueError, match="leaves nothing to sample"):
        prefixed_euler(velocity, torch.zeros(8, 7), time_grid(4), torch.zeros(8, 7), patch=2)


def _batch(cfg, n: int, rng: np.random.Generator, signs: np.ndarray | None = None) -> dict:
    """Observations of the tiny scene; chunk dimension 0 is a per-sample sign ±0.8 the observation does not
    show (only a committed prefix reveals it), the other dimensions a fixed command."""
    obs = [observation(rng) for _ in range(n)]
    signs = rng.choice([-1.0, 1.0], n) if signs is None else signs
    actions = np.zeros((n, cfg.horizon, 7), np.float32)
    actions[:, :, 0] = 0.8 * signs[:, None]
    actions[:, :, 1:] = 0.3
    return model_batch(cfg, obs, actions)


def test_per_token_times_equal_per_sample_times_when_they_agree():
    torch.manual_seed(0)
    model = StateFlowModel(small_config())
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    batch = _batch(model.config, 3, np.random.default_rng(0))
    ctx = model.encode(batch)
    x = torch.randn(3, 8, 7)
    tau = torch.tensor([0.1, 0.5, 0.9])
    per_token = tau[:, None].expand(3, model.config.n_action_tokens)
    assert torch.allclose(model.velocity(x, tau, ctx), model.velocity(x, per_token, ctx), atol=1e-6)
    mixed = per_token.clone()
    mixed[:, 0] = 1.0
    assert not torch.allclose(model.velocity(x, tau, ctx), model.velocity(x, mixed, ctx))


def test_the_prefix_enters_clean_with_tau_one_and_is_left_out_of_the_loss():
    torch.manual_seed(0)
    cfg = small_config(rtc_max_delay=5)
    model = StateFlowModel(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    batch = _batch(cfg, 256, np.random.default_rng(1))
    seen = {}
    model.action_in.register_forward_hook(lambda m, i, o: seen.update(x=i[0].detach()))
    model.time_mlp.register_forward_hook(lambda m, i, o: seen.update(t=i[0].detach()))

    def keep(m, i, o):
        o.retain_grad()
        seen["head"] = o

    model.head.register_forward_hook(keep)
    model.compute_loss(batch)["loss"].backward()
    x = seen["x"].reshape(256, 8, 7)
    clean = (x == batch["actions"]).all(-1)  # steps the model saw clean
    d = clean.int().cumprod(1).sum(1)  # the leading clean steps: the sample's delay
    assert set(d.tolist()) == set(range(6))  # every d in 0..D drawn
    assert torch.equal(clean, prefix_mask(d, 8))  # clean exactly on the prefix
    grad = seen["head"].grad.reshape(256, 8, 7)
    assert (grad[prefix_mask(d, 8)] == 0).all() and (grad[~prefix_mask(d, 8)] != 0).any(-1).all()
    times = seen["t"].reshape(256, 4, -1)
    one = time_features(torch.ones(1), cfg.dim)[0]
    full = prefix_mask(d, 8).reshape(256, 4, 2).all(-1)  # tokens whose two steps are committed
    assert torch.allclose(times[full], one.expand(int(full.sum()), -1))
    assert not torch.isclose(times[~full], one).all(-1).any()


def test_a_policy_trained_with_prefixes_continues_them(tmp_path):
    """The sign of dimension 0 is invisible in the observation: the policy can only continue a committed
    prefix if it learned to read it. Trained with D = 3, it does, for either sign."""
    torch.manual_seed(0)
    cfg = small_config(rtc_max_delay=3)
    model = StateFlowModel(cfg)
    opt = torch.optim.AdamW(model.parameters(), 3e-3)
    rng = np.random.default_rng(0)
    for _ in range(300):
        loss = model.compute_loss(_batch(cfg, 64, rng))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.save_pretrained(tmp_path)
    policy = StateFlowPolicy(StateFlowModel.from_pretrained(tmp_path), stats(), seed=0)
    assert policy.trained_max_delay == 3
    policy.reset(TASK)
    obs = observation(np.random.default_rng(5))
    for sign in (-1.0, 1.0):
        committed = np.full((2, 7), 0.3, np.float32)
        committed[:, 0] = 0.8 * sign
        chunk = policy.infer_prefixed(obs, committed)
        np.testing.assert_array_equal(chunk[:2], committed)  # the committed actions, exactly
        assert chunk.shape == (8, 7) and np.all(np.sign(chunk[2:, 0]) == sign)
        assert np.abs(chunk[2:, 0] - 0.8 * sign).max() < 0.3
    policy.reset(TASK)
    plain = policy.infer(obs)
    policy.reset(TASK)
    np.testing.assert_array_equal(policy.infer_prefixed(obs, np.zeros((0, 7), np.float32)), plain)
    with pytest.raises(ValueError, match="trained with prefixes of at most rtc_max_delay=3"):
        policy.infer_prefixed(obs, np.zeros((4, 7), np.float32))


class CommittedScripted:
    """Scripted chunks (:func:`value`) that record the committed prefix of every query."""

    horizon, trained_max_delay = 8, 3

    def __init__(self):
        self.n, self.prefixes = 0, []

    def reset(self, task):
        self.n, self.prefixes = 0, []

    def infer(self, obs):  # pragma: no cover - rtc_trained calls infer_prefixed only
        raise AssertionError

    def infer_prefixed(self, obs, committed):
        self.prefixes.append(np.asarray(committed)[:, 0].copy())
        c = np.zeros((8, 7), np.float32)
        c[:, 0] = [value(self.n, i) for i in range(8)]
        c[: len(committed)] = committed
        self.n += 1
        return c


def test_rtc_trained_hands_over_exactly_the_actions_that_run_during_the_query():
    ex, policy = make_execution("rtc_trained:execute=4"), CommittedScripted()
    check_execution(ex, policy, 2)
    loop = LatencyLoop(ex, policy, Latency(delay=2))
    ran = [loop.step(t, obs_at(t))[0] for t in range(20)]
    assert len(policy.prefixes[0]) == 0  # the first query has nothing committed (the robot holds)
    for q, prefix in enumerate(policy.prefixes[1:], start=1):
        issued = loop.query_steps[q]
        np.testing.assert_array_equal(prefix, ran[issued : issued + 2])  # what ran while it was in flight
    assert len(policy.prefixes) >= 4


def test_rtc_trained_is_validated_against_what_the_policy_was_trained_for():
    with pytest.raises(ExecutionConfigError, match="beyond the trained max delay D=3"):
        check_execution(make_execution("rtc_trained:execute=4"), CommittedScripted(), 4)
    untrained = CommittedScripted()
    untrained.trained_max_delay = 0
    with pytest.raises(ExecutionConfigError, match="not trained with committed prefixes"):
        check_execution(make_execution("rtc_trained"), untrained, 1)
    from wam.core.policy_interface import ZeroPolicy

    with pytest.raises(ExecutionConfigError, match="no infer_prefixed, trained_max_delay"):
        check_execution(make_execution("rtc_trained"), ZeroPolicy(), 1)
    with pytest.raises(ExecutionConfigError, match=r"execute=7 outside"):
        check_execution(make_execution("rtc_trained:execute=7"), CommittedScripted(), 2)
    with pytest.raises(ValueError, match=r"rtc_max_delay=8 must lie in \[0, horizon=8\)"):
        small_config(rtc_max_delay=8)


# ---------------------------------------------------------------- Legato-style continuation
def test_start_times_ramp_down_after_the_committed_tokens():
    from wam.core.training_time_rtc import start_times

    tau0 = start_times(torch.tensor([3, 0, 4, 2]), torch.tensor([2, 1, 0, 5]), horizon=8, patch=2)
    expected = [
        [1.0, 2 / 3, 1 / 3, 0.0],  # d = 3: token 0 full, token 1 (committed step 2 inside it) starts the ramp
        [0.5, 0.0, 0.0, 0.0],  # nothing committed, a ramp of one token
        [1.0, 1.0, 0.0, 0.0],  # r = 0: training-time RTC's times
        [1.0, 5 / 6, 4 / 6, 3 / 6],  # a ramp longer than the chunk is cut by it
    ]
    assert torch.allclose(tau0, torch.tensor(expected))


def test_continuation_euler_starts_from_the_schedule_and_follows_each_tokens_clock():
    from wam.core.training_time_rtc import continuation_euler

    noise, known = torch.randn(8, 7), torch.randn(8, 7)
    committed = known[:3]
    # zero velocity: the output is the start mixture itself (prefix clean, ramp tokens mixed, noise after)
    out = continuation_euler(
        lambda x, t: torch.zeros_like(x), noise, time_grid(4), committed, 2, known, ramp=2
    )
    w = torch.tensor([1, 1, 2 / 3, 2 / 3, 1 / 3, 1 / 3, 0, 0])[:, None]  # per-step start times (d = 3, r = 2)
    assert torch.allclose(out[3:], ((1 - w) * noise + w * known)[3:]) and torch.equal(out[:3], committed)
    # the straight-path velocity y - noise: every position reaches y exactly, whatever its start time
    out = continuation_euler(lambda x, t: known - noise, noise, time_grid(5), committed, 2, known, ramp=2)
    assert torch.allclose(out, known, atol=1e-6)

    # no ramp: training-time RTC's sampler, exactly
    def v(x, t):
        return 0.3 * x + t.repeat_interleave(2)[:, None]

    assert torch.equal(
        continuation_euler(v, noise, time_grid(4), committed, 2),
        prefixed_euler(v, noise, time_grid(4), committed, 2),
    )
    with pytest.raises(ValueError, match="needs the known continuation"):
        continuation_euler(v, noise, time_grid(4), committed, 2, None, ramp=1)


def test_legato_training_gives_every_token_its_schedules_time():
    from wam.core.training_time_rtc import start_times

    torch.manual_seed(0)
    cfg = small_config(rtc_max_delay=3, rtc_max_ramp=2)
    model = StateFlowModel(cfg)
    seen = {}
    velocity = model.velocity

    def record(x, tau, ctx):
        seen.update(x=x.detach(), tau=tau.detach())
        return velocity(x, tau, ctx)

    model.velocity = record
    batch = _batch(cfg, 128, np.random.default_rng(3))
    model.compute_loss(batch)["loss"].backward()
    tau, x = seen["tau"], seen["x"]
    assert tau.shape == (128, 4)
    ramps_seen = set()
    for b in range(128):
        d = int((x[b] == batch["actions"][b]).all(-1).int().cumprod(0).sum())  # leading clean steps
        s = tau[b, -1] if d // 2 + 2 < 4 else None
        matches = []
        for r in range(3):
            tau0 = start_times(torch.tensor([d]), torch.tensor([r]), 8, 2)[0]
            # s from a token with tau0 = 0 when there is one, else from the row itself
            s_b = s if s is not None else (tau[b, -1] - tau0[-1]) / (1 - tau0[-1])
            if torch.allclose(tau0 + s_b * (1 - tau0), tau[b], atol=1e-6):
                matches.append(r)
        assert matches, (b, d, tau[b])
        ramps_seen.update(matches)
    assert ramps_seen == {0, 1, 2}  # every ramp length drawn


def test_legato_hands_over_the_committed_actions_and_the_previous_plan_after_them():
    class Recording(CommittedScripted):
        trained_max_ramp = 2

        def infer_prefixed(self, obs, committed, known=None, ramp=0):
            self.calls = getattr(self, "calls", [])
            self.calls.append(
                (np.asarray(committed)[:, 0].copy(), None if known is None else known[:, 0], ramp)
            )
            return super().infer_prefixed(obs, committed)

    ex, policy = make_execution("legato:execute=4,ramp=2"), Recording()
    check_execution(ex, policy, 2)
    loop = LatencyLoop(ex, policy, Latency(delay=2))
    ran = [loop.step(t, obs_at(t))[0] for t in range(20)]
    assert policy.calls[0][2] == 0  # the first chunk continues nothing
    for q, (committed, known, ramp) in enumerate(policy.calls[1:], start=1):
        issued = loop.query_steps[q]
        np.testing.assert_array_equal(committed, ran[issued : issued + 2])
        # the previous chunk (q - 1) from the position after the committed ones: its plan for those steps
        np.testing.assert_array_equal(known, np.float32([value(q - 1, i) for i in range(4 + 2, 8)]))
        assert ramp == 2
    with pytest.raises(ExecutionConfigError, match="beyond the trained max ramp R=2"):
        check_execution(make_execution("legato:ramp=3"), Recording(), 1)
    with pytest.raises(ExecutionConfigError, match="ramp=-1 must be >= 0"):
        make_execution("legato:ramp=-1")
    with pytest.raises(ExecutionConfigError, match="no trained_max_ramp"):
        check_execution(make_execution("legato"), CommittedScripted(), 1)


def test_a_legato_checkpoint_keeps_the_prefix_and_refuses_a_longer_ramp(tmp_path):
    torch.manual_seed(0)
    model = StateFlowModel(small_config(rtc_max_delay=3, rtc_max_ramp=2))
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    model.save_pretrained(tmp_path)
    policy = StateFlowPolicy(StateFlowModel.from_pretrained(tmp_path), stats(), seed=0)
    assert policy.trained_max_ramp == 2
    policy.reset(TASK)
    obs = observation(np.random.default_rng(5))
    committed, known = np.full((3, 7), 0.2, np.float32), np.full((5, 7), -0.4, np.float32)
    chunk = policy.infer_prefixed(obs, committed, known, ramp=2)
    np.testing.assert_array_equal(chunk[:3], committed)
    policy.reset(TASK)
    released = policy.infer_prefixed(obs, committed, known, ramp=0)
    assert not np.allclose(chunk[3:], released[3:])  # the ramp starts from the known plan: another chunk
    policy.reset(TASK)
    np.testing.assert_array_equal(policy.infer_prefixed(obs, committed), released)  # ramp 0 = RTC
    with pytest.raises(ValueError, match="ramps of at most rtc_max_ramp=2"):
        policy.infer_prefixed(obs, committed, known, ramp=3)
    with pytest.raises(ValueError, match="a ramp needs rtc_max_delay > 0"):
        small_config(rtc_max_ramp=1)
