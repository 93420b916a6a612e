"""Stage k of S and progress per frame from stage annotations; bad annotations name the episode."""

from __future__ import annotations

import numpy as np
import pytest
from _advantage_helpers import annotated_episode, stage_rows, write_dataset

from data.lerobot_layout import DatasetError
from data.reader import LeRobotDataset
from wam.policies.stage_advantage_estimator.stage_targets import (
    load_episode_stages,
    merge_short_runs,
    scalar_stage,
    stage_progress,
)


def test_progress_formula_runs_and_terminal_stage():
    k = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 2, 3, 3])
    p = stage_progress(k, 3)
    # stage 0: 4 frames -> (0, 1/4, 2/4, 3/4) / 3; stage 1: 2 frames; stage 2: 5 frames; stage 3 = S: 1
    want = np.r_[np.arange(4) / 4 / 3, (1 + np.arange(2) / 2) / 3, (2 + np.arange(5) / 5) / 3, 1.0, 1.0]
    np.testing.assert_allclose(p, want, atol=1e-6)
    assert p.dtype == np.float32 and np.all(np.diff(p[:-1]) > 0)  # rising until the terminal stage


def test_progress_falls_back_with_the_annotation():
    p = stage_progress(np.array([0, 0, 1, 1, 0, 0, 1]), 2)
    np.testing.assert_allclose(p, [0, 0.25, 0.5, 0.75, 0, 0.25, 0.5], atol=1e-6)
    with pytest.raises(ValueError, match="0..2"):
        stage_progress(np.array([0, 3]), 2)


def test_scalar_stage_sums_conjuncts_in_completion_order():
    rows = stage_rows([0, 1, 2, 3, 4, 4, 4, 4, 4], [0, 0, 0, 0, 0, 1, 1, 2, 2])
    k = scalar_stage(rows, (4, 2), episode=3)
    assert k.tolist() == [0, 1, 2, 3, 4, 5, 5, 6, 6]  # S = 6; the articulation stages follow
    with pytest.raises(DatasetError, match="episode 3: frame 1 has stage 3 for conjunct 1, above .* K_1 = 2"):
        scalar_stage(stage_rows([0, 0], [0, 3]), (4, 2), episode=3)


def test_counts_from_metadata_from_success_and_explicit(tmp_path):
    rows = stage_rows([0, 0, 1, 2, 3, 4, 4], [0, 0, 0, 0, 0, 1, 2])
    eps = [
        annotated_episode(rows, meta={"stage_counts": [4, 2], "success": True}),
        annotated_episode(rows[:5], meta={"stage_counts": [4, 2], "success": False}, seed=1),
    ]
    ds = LeRobotDataset(write_dataset(tmp_path / "meta", eps))
    st = load_episode_stages(ds)
    assert st[0].counts == (4, 2) and st[0].n_stages == 6 and st[0].source == "episode metadata"
    assert st[0].stage.tolist() == [0, 0, 1, 2, 3, 5, 6]
    assert st[0].progress[-1] == 1.0 and st[1].progress.max() < 1.0
    np.testing.assert_allclose(st[0].label, np.minimum(st[0].stage, 5) / 6)  # g in {0, 1/S, ..., (S-1)/S}
    # no metadata: counts from the task's successful episode (the failed one stops at stage 3)
    eps = [
        annotated_episode(rows[:5], meta={"success": False}, seed=1),
        annotated_episode(rows, meta={"success": True}),
    ]
    ds = LeRobotDataset(write_dataset(tmp_path / "infer", eps))
    st = load_episode_stages(ds)
    assert st[0].counts == st[1].counts == (4, 2) and st[0].source == "successful episodes of the task"
    assert load_episode_stages(ds, stage_counts=(4, 3))[1].counts == (4, 3)


def test_missing_annotations_name_the_episode(tmp_path):
    ds = LeRobotDataset(
        write_dataset(tmp_path / "none", [annotated_episode(None, length=6)], with_stages=False)
    )
    with pytest.raises(DatasetError, match="no stage annotations .*'stage_index'.* episode 0"):
        load_episode_stages(ds)
    good = stage_rows([0, 1, 2, 3, 4])
    holes = stage_rows([0, 1, -1, -1, 4])
    eps = [
        annotated_episode(good, meta={"stage_counts": [4]}),
        annotated_episode(holes, meta={"stage_counts": [4]}, seed=1),
    ]
    ds = LeRobotDataset(write_dataset(tmp_path / "holes", eps))
    with pytest.raises(
        DatasetError, match=r"episode 1: 2 of 5 frames have no stage annotation .*frames \[2, 3\]"
    ) as e:
        load_episode_stages(ds)
    assert e.value.episode == 1


def test_inconsistent_stage_count_names_both_episodes(tmp_path):
    one = stage_rows([0, 1, 2, 3, 4])
    two = stage_rows([0, 1, 2, 3, 4], [0, 0, 0, 1, 2])
    eps = [
        annotated_episode(one, meta={"stage_counts": [4]}),
        annotated_episode(two, meta={"stage_counts": [4, 2]}, seed=1),
    ]
    ds = LeRobotDataset(write_dataset(tmp_path / "mixed", eps))
    with pytest.raises(
        DatasetError, match=r"episode 1 .*S = 6, but episode 0 of the same task has \(4,\), S = 4"
    ):
        load_episode_stages(ds)
    # the same counts on another task are fine: S is per task
    eps[1] = annotated_episode(two, task="turn on the stove", meta={"stage_counts": [4, 2]}, seed=1)
    ds = LeRobotDataset(write_dataset(tmp_path / "two_tasks", eps))
    assert [s.n_stages for s in load_episode_stages(ds).values()] == [4, 6]


def test_annotation_and_counts_disagree_or_are_unknowable(tmp_path):
    two = stage_rows([0, 1, 2, 3, 4], [0, 0, 0, 1, 2])
    ds = LeRobotDataset(write_dataset(tmp_path / "a", [annotated_episode(two, meta={"stage_counts": [4]})]))
    with pytest.raises(
        DatasetError, match="episode 0: stage_index annotates 2 conjuncts but its stage counts"
    ):
        load_episode_stages(ds)
    ds = LeRobotDataset(write_dataset(tmp_path / "b", [annotated_episode(two, meta={"success": False})]))
    with pytest.raises(DatasetError, match="episode 0 .*no successful episode .*--stage-counts"):
        load_episode_stages(ds)


def test_one_frame_flicker_merges_into_the_run_before(tmp_path):
    k = np.array([0, 0, 0, 1, 1, 1, 2, 1, 3, 3, 0, 2, 2, 2, 4])
    assert merge_short_runs(k, 1).tolist() == k.tolist()
    # the spike (2) and the dip (1, 0) go; the held stages and the final terminal frame stay
    assert merge_short_runs(k, 2).tolist() == [0, 0, 0, 1, 1, 1, 1, 1, 3, 3, 3, 2, 2, 2, 4]
    rows = stage_rows([0, 0, 1, 0, 1, 1, 2, 2, 3, 4])
    ds = LeRobotDataset(write_dataset(tmp_path / "f", [annotated_episode(rows, meta={"stage_counts": [4]})]))
    assert load_episode_stages(ds, min_run=2)[0].stage.tolist() == [0, 0, 0, 0, 1, 1, 2, 2, 2, 4]
    with pytest.raises(DatasetError, match="no 'stage_max' column"):
        load_episode_stages(ds, stage_key="stage_max")
