"""VLASH: the roll-forward of the robot state, the packed multi-offset state policy, ``--execution vlash``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _execution_helpers import obs_at, value
from _state_flow_helpers import TASK, model_batch, observation, small_config, stats

from eval.latency import Latency, LatencyLoop
from wam.core.execution import ExecutionConfigError, check_execution, make_execution
from wam.core.osc_rollforward import OSC_POSITION_GAIN, OSC_POSITION_SCALE, roll_forward
from wam.policies.privileged_state import Featurizer
from wam.policies.state_flow_policy.model import StateFlowModel
from wam.policies.state_flow_policy.policy import StateFlowPolicy

D, H = 3, 8


def test_roll_forward_moves_the_position_by_the_scaled_committed_deltas():
    state = np.array([0.1, -0.2, 1.0, 3.0, 0.1, 0.0, 0.04, -0.04], np.float32)
    assert np.array_equal(roll_forward(state, np.zeros((0, 7))), state)
    actions = np.zeros((3, 7), np.float32)
    actions[:, 0], actions[:, 2], actions[:, 3], actions[:, 6] = [1.0, 0.5, -0.5], 0.2, 1.0, 1.0
    out = roll_forward(state, actions)
    step = OSC_POSITION_GAIN * OSC_POSITION_SCALE
    np.testing.assert_allclose(out[:3], state[:3] + step * np.array([1.0, 0.0, 0.6]), atol=1e-7)
    assert np.array_equal(out[3:], state[3:])  # orientation and fingers held
    with pytest.raises(ValueError, match=r"state must have shape \(8,\)"):
        roll_forward(np.zeros(7), actions)


def _batch(cfg, n: int, rng: np.random.Generator) -> dict:
    """A VLASH batch: observations of the tiny scene, the robot at ``t .. t + D`` (random states) and a
    ``(D + H)`` action window whose dimension 0 counts the step."""
    feat = Featurizer(stats())
    obs = [observation(rng) for _ in range(n)]
    ahead = np.stack([[feat.robot(observation(rng).state) for _ in range(D + 1)] for _ in range(n)])
    actions = np.zeros((n, D + H, 7), np.float32)
    actions[:, :, 0] = np.arange(D + H) / (D + H)
    batch = model_batch(cfg, obs, actions)
    batch["robot"], batch["robot_ahead"] = torch.from_numpy(ahead[:, 0]), torch.from_numpy(ahead)
    return batch


def _model(**overrides) -> StateFlowModel:
    torch.manual_seed(0)
    model = StateFlowModel(small_config(vlash_max_offset=D, **overrides))
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model.eval()


def test_packed_offsets_equal_one_forward_per_offset_and_the_shared_tokens_never_read_the_robot():
    model = _model()
    batch = _batch(model.config, 3, np.random.default_rng(0))
    packed = model.encode_offsets(batch)  # (3 * 4) contexts
    assert packed.tokens.shape[0] == 3 * (D + 1)
    for r in range(D + 1):
        alone = model.encode_offsets({**batch, "robot_ahead": batch["robot_ahead"][:, r : r + 1]})
        torch.testing.assert_close(
            packed.tokens.reshape(3, D + 1, *packed.tokens.shape[1:])[:, r], alone.tokens
        )
        assert torch.equal(packed.mask.reshape(3, D + 1, -1)[:, r], alone.mask)
    other = model.encode_offsets({**batch, "robot_ahead": torch.randn(3, 1, 11)})
    first = model.encode_offsets({**batch, "robot_ahead": batch["robot_ahead"][:, :1]})
    torch.testing.assert_close(other.tokens[:, :-1], first.tokens[:, :-1])  # shared tokens: unchanged
    assert not torch.allclose(other.tokens[:, -1], first.tokens[:, -1])  # the robot token: its own
    # a plain forward (inference) is the one-offset case with batch["robot"]
    plain = {k: v for k, v in batch.items() if k != "robot_ahead"}
    torch.testing.assert_close(model.encode(plain).tokens, first.tokens)


def test_offset_samples_pair_each_robot_state_with_the_chunk_that_starts_there():
    model = _model()
    batch = _batch(model.config, 4, np.random.default_rng(1))
    offsets = torch.tensor([[0, 3], [1, 2], [3, 3], [2, 0]])
    ctx, x1, mask = model.offset_samples(batch, offsets)
    for b in range(4):
        for j in range(2):
            o = int(offsets[b, j])
            assert torch.equal(x1[2 * b + j], batch["actions"][b, o : o + H])
            alone = model.encode_offsets(
                {
                    **batch,
                    "robot_ahead": batch["robot_ahead"][b : b + 1, o : o + 1],
                    **{k: v[b : b + 1] for k, v in batch.items() if k != "robot_ahead"},
                }
            )
            torch.testing.assert_close(ctx.tokens[2 * b + j], alone.tokens[0])
    assert mask.shape == (8, H) and mask.all()
    model.train()
    loss = model.compute_loss(batch)["loss"]
    loss.backward()
    assert torch.isfinite(loss) and model.robot_proj[0].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"needs robot_ahead \(B, D \+ 1, 11\)"):
        model.compute_loss({k: v for k, v in batch.items() if k != "robot_ahead"})


def test_infer_ahead_reads_the_rolled_forward_robot_state(tmp_path):
    model = _model()
    model.save_pretrained(tmp_path)
    policy = StateFlowPolicy(StateFlowModel.from_pretrained(tmp_path), stats(), seed=0)
    assert policy.vlash_max_offset == D
    seen = []
    policy.model.robot_proj.register_forward_hook(lambda m, i, o: seen.append(i[0].detach().clone()))
    policy.reset(TASK)
    obs = observation(np.random.default_rng(2))
    committed = np.zeros((2, 7), np.float32)
    committed[:, :3] = [1.0, -1.0, 0.5]
    chunk = policy.infer_ahead(obs, committed)
    assert chunk.shape == (H, 7) and np.abs(chunk).max() <= 1.0
    expected = Featurizer(stats()).robot(roll_forward(obs.state, committed))
    np.testing.assert_allclose(seen[-1].reshape(-1, 11)[-1].numpy(), expected, atol=1e-6)
    assert not np.allclose(expected, Featurizer(stats()).robot(obs.state))  # it did move
    policy.reset(TASK)
    plain = policy.infer(obs)
    policy.reset(TASK)
    np.testing.assert_array_equal(policy.infer_ahead(obs, np.zeros((0, 7), np.float32)), plain)
    with pytest.raises(ValueError, match="offsets of at most vlash_max_offset=3"):
        policy.infer_ahead(obs, np.zeros((4, 7), np.float32))


class AheadScripted:
    """Scripted chunks (:func:`value`) that record the committed actions of every query."""

    horizon, vlash_max_offset = 8, 3

    def __init__(self):
        self.n, self.committed = 0, []

    def reset(self, task):
        self.n, self.committed = 0, []

    def infer(self, obs):  # pragma: no cover - vlash calls infer_ahead only
        raise AssertionError

    def infer_ahead(self, obs, committed):
        self.committed.append(np.asarray(committed)[:, 0].copy())
        c = np.zeros((8, 7), np.float32)
        c[:, 0] = [value(self.n, i) for i in range(8)]
        self.n += 1
        return c


def test_vlash_runs_each_chunk_from_position_0_at_its_arrival_and_hands_over_what_runs_meanwhile():
    ex, policy = make_execution("vlash:execute=4"), AheadScripted()
    check_execution(ex, policy, 2)
    loop = LatencyLoop(ex, policy, Latency(delay=2))
    ran, sources = [], []
    for t in range(24):
        ran.append(loop.step(t, obs_at(t))[0])
        sources.append(loop.source)
    assert loop.query_steps[:4] == [0, 4, 8, 12]  # every s = 4 steps, as naive async
    assert np.array_equal(policy.committed[0], [0.0, 0.0])  # the first query: the robot holds
    for q, committed in enumerate(policy.committed[1:], start=1):
        issued = loop.query_steps[q]
        np.testing.assert_array_equal(committed, ran[issued : issued + 2])  # what ran while it was in flight
        assert sources[issued + 2] == (q, 0)  # the new chunk runs from its position 0 at its arrival
    with pytest.raises(ExecutionConfigError, match="beyond the trained max offset D=3"):
        check_execution(make_execution("vlash:execute=4"), AheadScripted(), 4)
    untrained = AheadScripted()
    untrained.vlash_max_offset = 0
    with pytest.raises(ExecutionConfigError, match="not trained with future robot states"):
        check_execution(make_execution("vlash"), untrained, 1)
    with pytest.raises(ExecutionConfigError, match="no infer_ahead, vlash_max_offset"):
        check_execution(make_execution("vlash"), object(), 1)
    with pytest.raises(ValueError, match="cannot both be set"):
        small_config(vlash_max_offset=2, rtc_max_delay=2)


@pytest.mark.sim
def test_the_roll_forward_beats_holding_against_the_simulator():
    """On LIBERO itself (the oracle's episode of libero_spatial task 0): the state rolled forward through the
    next d commands is closer to where the robot really is d steps later than the current state is."""
    from eval.episode import run_episode
    from eval.libero_env import LiberoEnv
    from eval.oracle import OraclePolicy
    from wam.core.execution import Sync

    env = LiberoEnv("libero_spatial", 0, cameras=())
    states, actions = [], []

    def record(step):
        states.append(np.asarray(step.obs.state, np.float32))
        actions.append(np.asarray(step.executed, np.float32))

    try:
        result = run_episode(env, OraclePolicy(), Sync(), 0, on_step=record, max_steps=80)
    finally:
        env.close()
    assert result.steps == 80
    states, actions = np.stack(states), np.stack(actions)
    for d in (2, 4, 8):
        rolled = np.stack([roll_forward(states[t], actions[t : t + d]) for t in range(len(states) - d)])
        truth = states[d:, :3]
        err_roll = np.linalg.norm(rolled[:, :3] - truth, axis=1).mean()
        err_hold = np.linalg.norm(states[:-d, :3] - truth, axis=1).mean()
        assert err_roll < 0.6 * err_hold, (d, err_roll, err_hold)
