"""wam.policies.world_action_model.offline: chunks replayed from a demonstration's own observations, scored
against its actions."""

import numpy as np
import pytest
from _wam_helpers import tiny_model

from data.clips import WAMClipDataset
from data.normalize import save_stats
from data.reader import LeRobotDataset
from wam.policies.world_action_model.offline import chunk_errors, heldout_losses, replay_chunks, summarize
from wam.policies.world_action_model.policy import WAMPolicy

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    from data.synthetic import write_synthetic_dataset

    root = tmp_path_factory.mktemp("offline") / "ds"
    write_synthetic_dataset(root, [50, 30], size=(64, 64))
    return LeRobotDataset(root)


class Replay:
    """Returns what the demonstration did next (from the dataset itself): a perfect policy."""

    image_size = (32, 32)

    def __init__(self, ds, episode, horizon=24, scale=1.0):
        self.actions = ds.column(ds.names.action, episode).astype(np.float32)
        self.horizon, self.scale, self.seen = horizon, scale, []

    def reset(self, task):
        self.seen.clear()

    def infer(self, obs):
        self.seen.append((obs.step, {k: v.shape for k, v in obs.images.items()}))
        chunk = self.actions[obs.step : obs.step + self.horizon]
        return self.scale * np.concatenate([chunk, np.repeat(chunk[-1:], self.horizon - len(chunk), 0)])


def test_a_perfect_policy_scores_zero_and_predicting_zero_scores_one(ds):
    perfect = Replay(ds, 0)
    rows = chunk_errors(perfect, ds, episodes=[0])
    assert [r.step for r in rows] == [0, 24, 48] and [r.steps for r in rows] == [24, 24, 2]
    assert perfect.seen[0] == (0, {"agentview": (32, 32, 3), "wrist": (32, 32, 3)})
    s = summarize(rows)
    assert (
        s["all_chunks"]["mse"] == 0
        and s["first_chunk"]["grip_agree"] == 1.0
        and s["first_chunk"]["chunks"] == 1
    )
    zero = summarize(chunk_errors(Replay(ds, 0, scale=0.0), ds, episodes=[0]))
    assert zero["all_chunks"]["rel_mse"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="no chunks"):
        summarize([])


def test_a_wam_checkpoint_replays_every_episode(ds, tmp_path):
    tiny_model("joint", n_blocks=4, action_horizon=24).save_pretrained(tmp_path)
    save_stats({k: ds.stats[k] for k in ("observation.state", "action")}, tmp_path / "norm_stats.json")
    policy = WAMPolicy.from_checkpoint(tmp_path, device="cpu", steps=2)
    chunks = replay_chunks(policy, ds, 1)
    assert [step for step, _, _ in chunks] == [0, 24] and chunks[0][1].shape == (24, 7)
    s = summarize(chunk_errors(policy, ds, max_chunks=1))
    assert s["first_chunk"]["chunks"] == 2 and np.isfinite(s["first_chunk"]["mse"])


def test_the_before_query_hook_runs_before_every_query_after_the_reset(ds):
    policy = Replay(ds, 0)
    calls = []

    def hook(episode, step):
        calls.append((episode, step, len(policy.seen)))

    chunk_errors(policy, ds, episodes=[0, 1], before_query=hook)
    # episode 0 queries at 0, 24, 48; episode 1 at 0, 24; each hook sees the queries made since the reset
    assert calls == [(0, 0, 0), (0, 24, 1), (0, 48, 2), (1, 0, 0), (1, 24, 1)]


def test_heldout_losses_are_paired_across_checkpoints_and_scored_under_the_asked_times(ds):
    """Same seed, same times and noise: a model scores the same twice; a different model scores otherwise;
    the time distribution asked for (not the trained one) sets the score; action-only has no video loss."""
    stats = {k: ds.stats[k] for k in ("observation.state", "action")}
    a, b = tiny_model("joint", seed=0, action_horizon=24), tiny_model("joint", seed=1, action_horizon=24)
    first = heldout_losses(a, ds, stats, start_stride=8, batch_size=4)
    assert first == heldout_losses(a, ds, stats, start_stride=8, batch_size=4)
    assert first["clips"] == len(WAMClipDataset(ds, a.config.clip_config(start_stride=8), stats)) > 0
    assert np.isfinite(first["loss_action"]) and first["loss_video"] > 0
    other = heldout_losses(b, ds, stats, start_stride=8, batch_size=4)
    assert other["loss_video"] != first["loss_video"] and other["clips"] == first["clips"]
    shifted = heldout_losses(a, ds, stats, start_stride=8, batch_size=4, time_sampling="shifted")
    assert shifted["loss_action"] != first["loss_action"]
    a.config = a.config.replace(time_sampling="shifted")  # the trained distribution does not matter
    assert heldout_losses(a, ds, stats, start_stride=8, batch_size=4) == first
    assert a.training  # the mode is restored
    solo_model = tiny_model("action_only", action_horizon=24)
    solo = heldout_losses(solo_model, ds, stats, start_stride=8, batch_size=4)
    assert solo["loss_video"] == 0.0 and solo["loss_action"] > 0
    with pytest.raises(ValueError, match="time sampling 'logit'"):
        heldout_losses(a, ds, stats, time_sampling="logit")
