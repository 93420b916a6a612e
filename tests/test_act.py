"""ACT / ACTSmooth (wam.policies.act) and the prefix_async execution, without the simulator.

The packed multi-delay forward is checked against a dense mask built token by token and against one forward
per delay; the execution is driven through the runner's LatencyLoop with a policy that records what it was
given, so the prefixes are compared with the actions that really ran.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _execution_helpers import Scripted, obs_at

from eval.latency import Latency, LatencyLoop
from wam.core.execution import ExecutionConfigError, check_execution, make_execution
from wam.core.policy_interface import ZeroPolicy
from wam.core.policy_types import load_checkpoint_policy
from wam.policies.act.config import ActConfig
from wam.policies.act.model import ActModel, packed_masks
from wam.policies.act.tiny import tiny_config, write_tiny_checkpoint
from wam.policies.privileged_state_tiny import TASK


def random_batch(config: ActConfig, b: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    lo, hi = config.window
    w = hi - lo
    mask = torch.ones(b, w, dtype=torch.bool)
    mask[0, : config.past_prefix] = False  # the first sample sits at its episode's start
    mask[1, -3:] = False  # the second near its end
    return {
        "words": torch.randint(0, len(config.words), (b, 5), generator=g),
        "word_mask": torch.ones(b, 5, dtype=torch.bool),
        "robot": torch.randn(b, 11, generator=g),
        "objects": torch.randn(b, 3, 15, generator=g),
        "object_ids": torch.randint(0, len(config.objects), (b, 3), generator=g),
        "object_mask": torch.tensor([[True, True, False]] * b),
        "actions": torch.randn(b, w, 7, generator=g),
        "action_mask": mask,
    }


# ---------------------------------------------------------------- the packed forward
def dense_masks(shared_valid: torch.Tensor, n: int, length: int, chunk: int):
    """The three masks of :func:`packed_masks`, written out one query and one key at a time."""
    b, s = shared_valid.shape
    groups = [-1] * s + [j for j in range(n) for _ in range(length)]
    size = len(groups)
    enc = torch.zeros(b, size, size, dtype=torch.bool)
    cross = torch.zeros(b, n * chunk, size, dtype=torch.bool)
    dec = torch.zeros(n * chunk, n * chunk, dtype=torch.bool)
    for i in range(b):
        for q in range(size):
            for k in range(size):
                exists = groups[k] >= 0 or bool(shared_valid[i, k])
                if groups[q] == -1:
                    enc[i, q, k] = groups[k] == -1 and exists
                else:
                    enc[i, q, k] = groups[k] in (-1, groups[q]) and exists
        for q in range(n * chunk):
            for k in range(size):
                exists = groups[k] >= 0 or bool(shared_valid[i, k])
                cross[i, q, k] = groups[k] in (-1, q // chunk) and exists
    for q in range(n * chunk):
        for k in range(n * chunk):
            dec[q, k] = q // chunk == k // chunk
    return enc, dec, cross


@pytest.mark.parametrize("n,length", [(3, 3), (1, 0), (2, 4)])
def test_the_block_sparse_masks_match_a_dense_reference(n, length):
    valid = torch.tensor([[True, True, False, True], [True, False, True, True]])
    for got, want in zip(packed_masks(valid, n, length, 5), dense_masks(valid, n, length, 5), strict=True):
        assert torch.equal(got, want)


@pytest.mark.parametrize("overrides", [{}, {"relative_actions": False}, {"past_prefix": 0, "max_delay": 3}])
def test_packed_branches_equal_one_forward_per_delay(overrides):
    torch.manual_seed(0)
    model = ActModel(tiny_config(**overrides)).eval()
    batch = random_batch(model.config)
    packed = model.predict(batch, model.training_delays(3))
    assert packed.shape == (3, model.config.max_delay, model.config.chunk, 7)
    for d in range(1, model.config.max_delay + 1):
        alone = model.predict(batch, torch.full((3, 1), d))[:, 0]
        torch.testing.assert_close(packed[:, d - 1], alone, rtol=0, atol=1e-5)
    # the losses agree too: the packed loss is the mean of the per-delay losses (equal real-step counts)
    per_delay = [
        model.compute_loss(batch, torch.full((3, 1), d))["l1"] for d in range(1, model.config.max_delay + 1)
    ]
    assert model.config.max_delay > 1
    packed_loss = model.compute_loss(batch)["l1"]
    assert torch.isfinite(packed_loss) and min(per_delay) <= packed_loss + 1e-6 <= max(per_delay) + 2e-6


def test_a_branch_reads_only_its_own_prefix():
    """Changing a committed action that delay d does not read leaves branch d untouched; it moves d = 3."""
    torch.manual_seed(1)
    model = ActModel(tiny_config(max_delay=3, relative_actions=False)).eval()
    batch = random_batch(model.config)
    before = model.predict(batch, model.training_delays(3))
    k = model.config.past_prefix
    changed = {**batch, "actions": batch["actions"].clone()}
    changed["actions"][:, k + 2] += 5.0  # a[t + 2]: in the prefix of d = 3 only (and a target of d = 1, 2)
    after = model.predict(changed, model.training_delays(3))
    torch.testing.assert_close(before[:, :2], after[:, :2], rtol=0, atol=1e-6)
    assert (before[:, 2] - after[:, 2]).abs().max() > 1e-3


def test_relative_actions_are_read_and_written_relative_to_the_anchor():
    """Shifting every action by a constant shifts every prediction by that constant (normalised space)."""
    torch.manual_seed(2)
    model = ActModel(tiny_config()).eval()
    model.anchor_proj.weight.data.zero_()  # without the anchor's own token the model is shift-equivariant
    model.anchor_proj.bias.data.zero_()
    batch = random_batch(model.config)
    shift = torch.tensor([0.3, -0.2, 0.1, 0.0, 0.5, -0.4, 1.0])
    moved = {**batch, "actions": batch["actions"] + shift}
    delays = model.training_delays(3)
    torch.testing.assert_close(
        model.predict(moved, delays), model.predict(batch, delays) + shift, atol=1e-5, rtol=0
    )


def test_training_reduces_the_loss_with_and_without_the_cvae():
    for use_vae in (False, True):
        torch.manual_seed(3)
        model = ActModel(tiny_config(use_vae=use_vae)).train()
        batch = random_batch(model.config, b=4)
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        first = None
        for _ in range(120):
            out = model.compute_loss(batch)
            assert ("kl" in out) == use_vae
            opt.zero_grad()
            out["loss"].backward()
            opt.step()
            first = first if first is not None else out["l1"].item()
        assert out["l1"].item() < 0.4 * first


def test_bad_configs_are_named():
    with pytest.raises(ValueError, match="D < C"):
        ActConfig(chunk=4, max_delay=4)
    with pytest.raises(ValueError, match="relative_actions needs max_delay >= 1"):
        ActConfig(relative_actions=True)
    with pytest.raises(ValueError, match="past_prefix"):
        ActConfig(past_prefix=-1)


# ---------------------------------------------------------------- the policy
def test_the_checkpoint_policy_continues_a_prefix(tmp_path):
    obs = write_tiny_checkpoint(tmp_path)
    policy = load_checkpoint_policy(tmp_path)
    policy.reset(TASK)
    chunk = policy.infer(obs)
    assert chunk.shape == (8, 7) and np.abs(chunk).max() <= 1 and not chunk[0, :6].any()  # the bootstrap hold
    cont = policy.infer_continuation(obs, np.zeros((5, 7)), np.full((2, 7), 0.1))
    assert cont.shape == (8, 7)
    np.testing.assert_array_equal(
        cont, policy.infer_continuation(obs, np.zeros((2, 7)), np.full((2, 7), 0.1))
    )
    with pytest.raises(ValueError, match=r"future prefix of 3 actions; this checkpoint reads 1..D=2"):
        policy.infer_continuation(obs, np.zeros((2, 7)), np.zeros((3, 7)))
    vanilla = tmp_path / "vanilla"
    write_tiny_checkpoint(vanilla, past_prefix=0, max_delay=0, relative_actions=False)
    plain = load_checkpoint_policy(vanilla)
    plain.reset(TASK)
    assert plain.infer(obs).shape == (8, 7) and plain.max_delay == 0


# ---------------------------------------------------------------- prefix_async
class RecordingPrefix(Scripted):
    """A scripted prefix policy (D, k) that records every (query step, past, future) it was given."""

    def __init__(self, horizon: int, max_delay: int, past_prefix: int):
        super().__init__(horizon)
        self.max_delay, self.past_prefix = max_delay, past_prefix
        self.calls: list[tuple[int, np.ndarray, np.ndarray]] = []

    def infer_continuation(self, obs, past, future):
        self.calls.append((obs.step, np.asarray(past).copy(), np.asarray(future).copy()))
        return self.infer(obs)


def drive(spec: str, policy, delay: int, steps: int):
    ex = make_execution(spec)
    check_execution(ex, policy, delay)
    loop = LatencyLoop(ex, policy, Latency(delay=delay))
    actions, sources = [], []
    for t in range(steps):
        actions.append(loop.step(t, obs_at(t)))
        sources.append(loop.source)
    return loop, np.array(actions), sources


@pytest.mark.parametrize("delay,threshold,max_delay", [(0, None, 2), (1, None, 2), (2, 3, 4), (2, None, 2)])
def test_the_prefix_is_exactly_the_committed_actions(delay, threshold, max_delay):
    policy = RecordingPrefix(horizon=8, max_delay=max_delay, past_prefix=3)
    spec = "prefix_async" + (f":threshold={threshold}" if threshold else "")
    loop, actions, sources = drive(spec, policy, delay, 60)
    d = min(threshold or max_delay, max_delay)
    assert len(policy.calls) >= 6
    for n, (q, past, future) in enumerate(policy.calls):
        if n == 0:  # the bootstrap: holds with the gripper open, nothing executed before
            assert q == 0 and len(past) == 0 and len(future) == max(1, delay)
            assert not future[:, :6].any() and (future[:, 6] == -1).all()
            continue
        assert len(future) == d
        np.testing.assert_array_equal(future, actions[q : q + d])  # what ran while the query was in flight
        np.testing.assert_array_equal(past, actions[max(0, q - 3) : q])  # the last k commanded actions
    # every chunk's position 0 runs right after its prefix, at q + d (q + 1 for the bootstrap at d <= 1)
    starts = {}
    for t, (chunk, index) in enumerate(sources):
        if chunk >= 0 and chunk not in starts:
            starts[chunk] = (t, index)
    for n, (q, _, future) in enumerate(policy.calls[: len(starts)]):
        assert starts[n] == (q + len(future), 0)
    assert sum(s == (-1, -1) for s in sources[max(1, delay) :]) == 0  # no stall after the first chunk


def test_prefix_async_is_validated_up_front():
    with pytest.raises(ExecutionConfigError, match="reads none"):
        check_execution(make_execution("prefix_async"), ZeroPolicy(8), 0)
    with pytest.raises(ExecutionConfigError, match="beyond the trained max delay D=2"):
        check_execution(make_execution("prefix_async"), RecordingPrefix(8, 2, 0), 3)
    with pytest.raises(ExecutionConfigError, match="threshold=1 is below the delay d=2"):
        check_execution(make_execution("prefix_async:threshold=1"), RecordingPrefix(8, 2, 0), 2)
    with pytest.raises(ExecutionConfigError, match=r"threshold=8 outside \[1, 7\]"):
        check_execution(make_execution("prefix_async:threshold=8"), RecordingPrefix(8, 4, 0), 0)
    with pytest.raises(ExecutionConfigError, match="max_delay D=0"):
        check_execution(make_execution("prefix_async"), RecordingPrefix(8, 0, 0), 0)
    check_execution(make_execution("prefix_async"), RecordingPrefix(8, 2, 0), 0, measured=True)
