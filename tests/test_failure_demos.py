"""data.failure_demos on the real simulator: a failure injected into the oracle's demonstration, recorded as
executed, labelled with the advantage indicator, and recovered from."""

import numpy as np
import pytest

from data.collect import CollectItem, collect
from data.failure_demos import FAIL_STEPS, LOOKAHEAD, STALL_STEPS, FailureDemoCollector, Injection
from data.features import ADVANTAGE, INTERVENTION
from data.reader import LeRobotDataset

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("failure_demos") / "ds"
    kinds = ("none", "partial_drop", "stall")
    items = [CollectItem("libero_spatial", 0, 1000, kind, "sampled") for kind in kinds]
    summary = collect(items, out, collector=FailureDemoCollector, cameras=(), progress=False)
    assert summary["written"] == 3
    ds = LeRobotDataset(out, names=None)
    return {ds.row(e)["failure_type"]: (ds, e) for e in range(3)}


def test_the_clean_episode_is_positive_everywhere(demos):
    ds, e = demos["none"]
    row = ds.row(e)
    assert row["success"] and row["failure_start"] == -1 and row["advantage_source"] == "injected"
    assert np.all(ds.column(ADVANTAGE, e) == 1.0) and not ds.column(INTERVENTION, e).any()


@pytest.mark.parametrize("kind,length", [("partial_drop", FAIL_STEPS), ("stall", STALL_STEPS)])
def test_the_injected_steps_are_recorded_as_executed_and_labelled_negative(demos, kind, length):
    ds, e = demos[kind]
    row = ds.row(e)
    start, end = row["failure_start"], row["failure_end"]
    assert row["success"], "the oracle recovers from the failure"
    assert end - start == length
    adv = ds.column(ADVANTAGE, e).ravel()
    # negative where the chunk starting at the frame reaches an injected step
    assert np.flatnonzero(adv == 0).tolist() == list(range(start - LOOKAHEAD + 1, end))
    actions = ds.column("action", e)
    if kind == "partial_drop":
        assert np.all(actions[start:end, 6] == -1.0)  # the gripper forced open, as executed
        assert actions[start - 1, 6] > 0  # the oracle was holding just before
    else:
        assert np.all(actions[start:end, :6] == 0.0)  # standing still
    iv = ds.column(INTERVENTION, e).ravel()
    assert not iv[:end].any() and iv[end:].all()  # the oracle's correction follows the failure
    clean_ds, c = demos["none"]
    assert ds.row(e)["length"] > clean_ds.row(c)["length"] + length // 2  # the failure costs time


def test_bad_injections_are_named():
    with pytest.raises(ValueError, match="unknown injected failure 'spill'"):
        Injection("spill", lambda: False, lambda: None, np.random.RandomState(0))
    collector = FailureDemoCollector(cameras=(), action_noise=0.1)
    item = CollectItem("libero_spatial", 0, 1000, "stall", "sampled")
    with pytest.raises(ValueError, match="oracle driving alone"):
        collector.prepare(item, collector.env("libero_spatial", 0))
    collector.close()
