"""eval.metrics aggregation and eval.report tables / charts, on synthetic episodes (no simulator)."""

import json

import numpy as np
import pytest
from _plot_helpers import assert_plot, read_png

from eval.efficiency_reference import EfficiencyReference
from eval.metrics import aggregate, load_episodes
from eval.quality import UA_POST_UNITS
from eval.report import format_tables, load_runs, reach_distribution, stage_reach, write_plots
from wam.core.fileio import write_json_atomic


def ep(trial, stages, progress, success=False, error=None):
    return dict(
        trial=trial,
        seed=7,
        success=success,
        episode_progress=progress,
        max_stages=stages,
        steps=10,
        n_queries=1,
        seconds=0.1,
        error=error,
        suite="",
        task_id=0,
        extras={},
    )


@pytest.fixture
def doc():
    # spatial task 0: on(bowl, plate), K = 4; LONG task 8: on, on, turnon, K = (4, 4, 2)
    episodes = {
        ("libero_spatial", 0, 0): ep(0, [4], 1.0, success=True),
        ("libero_spatial", 0, 1): ep(1, [1], 0.25),
        ("libero_spatial", 0, 2): ep(2, [2], 0.5),
        ("libero_10", 8, 0): ep(0, [0, 0, 2], 1 / 3),
        ("libero_10", 8, 1): ep(1, [3, 0, 2], 7 / 12),
        ("libero_10", 8, 2): ep(2, [0, 0, 0], 0.0, error="bad policy output: step 0: ..."),
    }
    return aggregate({"policy": "x", "out": "runs/x"}, episodes)


def test_aggregate_uses_appendix_b_names_and_values(doc):
    spatial = doc["suites"]["libero_spatial"]
    assert spatial["overall_mean_progress"] == pytest.approx((1.0 + 0.25 + 0.5) / 3)
    assert spatial["success_rate"] == pytest.approx(1 / 3)
    task = spatial["tasks"]["0"]
    assert task["mean_episode_progress"] == pytest.approx(1.75 / 3)
    sub = task["subgoals"][0]
    assert sub["predicate"] == ["on", "akita_black_bowl_1", "plate_1"] and sub["family"] == "pick_and_place"
    assert sub["reach_fractions"] == pytest.approx([1.0, 2 / 3, 1 / 3, 1 / 3])
    assert sub["success_rate"] == sub["reach_fractions"][-1]
    long8 = doc["suites"]["libero_10"]["tasks"]["8"]
    assert [s["family"] for s in long8["subgoals"]] == ["pick_and_place", "pick_and_place", "articulation"]
    assert long8["n_errors"] == 1 and doc["n_errors"] == 1
    # macro average over the suites present, std over trial indices (ddof=1) as in [WAM-AC] Table 1
    assert doc["macro_average"]["success_rate"] == pytest.approx((1 / 3 + 0.0) / 2)
    per_trial_sr = [(1.0 + 0.0) / 2, 0.0, 0.0]
    mean = sum(per_trial_sr) / 3
    std = (sum((v - mean) ** 2 for v in per_trial_sr) / 2) ** 0.5
    assert doc["macro_average"]["success_rate_std"] == pytest.approx(std)
    assert spatial["success_rate_std"] == pytest.approx((((1 - 1 / 3) ** 2 + 2 * (1 / 3) ** 2) / 2) ** 0.5)


def test_metrics_round_trip(doc, tmp_path):
    path = tmp_path / "metrics.json"
    write_json_atomic(path, doc)
    config, episodes = load_episodes(path)
    assert config == {"policy": "x", "out": "runs/x"}
    assert episodes[("libero_10", 8, 1)]["max_stages"] == [3, 0, 2]
    path.write_text("{broken")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_episodes(path)


def test_table_2_and_3_values(doc):
    n, pct = reach_distribution(doc)
    # progress values: 1, .25, .5, 1/3, 7/12, 0
    assert n == 6
    assert pct == pytest.approx([500 / 6, 500 / 6, 300 / 6, 100 / 6, 100 / 6])
    n, pct = stage_reach(doc)
    # pick-and-place instances: spatial 4, 1, 2; long 0, 0 | 3, 0 | 0, 0
    assert n == 9
    assert pct == pytest.approx([400 / 9, 300 / 9, 200 / 9, 100 / 9])


def test_format_and_plots(doc, tmp_path):
    text = format_tables([("a", doc), ("b", doc)], per_task=True)
    assert "| a | 33.3 ± 57.7 | 58.3 ± " in text  # spatial SR: per-trial (1, 0, 0)
    assert text.count("| b |") >= 3 and "put both moka pots on the stove" in text
    paths = write_plots([("a", doc)], tmp_path)
    assert [p.name for p in paths] == ["table1.png", "table2.png", "table3.png", "quality.png"]
    sizes = [(396, 1100), (396, 660), (396, 660), (704, 1870)]  # inches x 110 dpi
    images = [assert_plot(p, size) for p, size in zip(paths, sizes, strict=True)]
    # the bars follow the data: a run with every episode successful draws another Table 1 and quality plot
    solved = json.loads(json.dumps(doc))
    for suite in solved["suites"].values():
        suite["success_rate"] = 1.0
    other = write_plots([("a", solved)], tmp_path / "solved")
    assert not np.array_equal(read_png(other[0]), images[0])
    assert not np.array_equal(read_png(other[3]), images[3])


def qep(trial, success, path, rot, jerk, error=None):
    e = ep(trial, [4 if success else 1], 1.0 if success else 0.25, success=success, error=error)
    e["quality"] = dict(
        jerk=jerk,
        ee_osc=0.002,
        path_length=path,
        joint_rotation=rot,
        energy=10.0 * trial,
        accel_uniformity=None if trial == 0 else 1e-6,
        completion_steps=100 + trial if success else None,
    )
    e["latency"] = {"delay_mean": 2.0, "delay_max": 2, "infer_ms_p50": 1.0, "infer_ms_p95": 2.0}
    return e


#: libero_spatial task 0's oracle: init state 0 (1.0 m, 2.0 rad), 1 (1.5 m, 4.0 rad); task 1 has no entry.
REFERENCE = EfficiencyReference({
    "provenance": {"policy": "oracle", "command": "wam-eval run --policy oracle ...", "commit": "abc1234"},
    "tasks": {"libero_spatial": {"0": {
        "name": "t0", "n_episodes": 3, "n_success": 2,
        "median": {"path_length": 0.8, "joint_rotation": 3.0},
        "init_states": {"0": {"path_length": 1.0, "joint_rotation": 2.0},
                        "1": {"path_length": 1.5, "joint_rotation": 4.0}},
    }}},
})


def test_quality_is_stored_per_episode_and_aggregated_per_task_and_suite():
    episodes = {
        ("libero_spatial", 0, 0): qep(0, True, 2.0, 4.0, jerk=1.0),
        ("libero_spatial", 0, 1): qep(1, True, 1.0, 8.0, jerk=3.0),
        ("libero_spatial", 0, 2): qep(2, False, 0.5, 1.0, jerk=5.0),
        ("libero_spatial", 0, 3): qep(3, True, 0.1, 0.1, jerk=100.0, error="bad policy output: ..."),
        ("libero_spatial", 1, 0): qep(0, True, 3.0, 3.0, jerk=7.0),
    }
    cfg = {"policy": "x", "execution": "rtc:execute=4", "delay": 2, "staleness": 0, "latency": "fixed"}
    doc = aggregate(cfg, episodes, REFERENCE)
    task = doc["suites"]["libero_spatial"]["tasks"]["0"]
    eps = {e["trial"]: e for e in task["episodes"]}
    # efficiencies: the oracle's path on the same init state over the episode's (above 1: shorter than it)
    assert eps[0]["quality"]["path_efficiency"] == pytest.approx(0.5)
    assert eps[0]["quality"]["joint_efficiency"] == pytest.approx(0.5)
    assert eps[1]["quality"]["path_efficiency"] == pytest.approx(1.5)
    assert eps[1]["quality"]["joint_efficiency"] == pytest.approx(0.5)
    assert eps[2]["quality"]["path_efficiency"] is None  # a failure
    assert eps[3]["quality"]["path_efficiency"] is None  # an error is not a success
    assert eps[1]["quality"]["accel_uniformity_deg"] == pytest.approx(1e-6 * UA_POST_UNITS)
    assert eps[0]["latency"]["delay_max"] == 2
    q = task["quality"]
    assert q["n"] == 3  # the errored episode is left out
    assert q["jerk"] == pytest.approx(3.0)  # all three error-free episodes
    assert q["completion_steps"] == pytest.approx(100.5)  # successes only
    assert q["path_efficiency"] == pytest.approx(1.0) and q["accel_uniformity"] == pytest.approx(1e-6)
    assert task["efficiency_basis"] == {"init_state": 2}
    suite = doc["suites"]["libero_spatial"]
    assert suite["quality"]["n"] == 4 and suite["quality"]["jerk"] == pytest.approx((1 + 3 + 5 + 7) / 4)
    assert suite["tasks"]["1"]["episodes"][0]["quality"]["path_efficiency"] is None  # no reference for task 1
    assert suite["quality"]["path_efficiency"] == pytest.approx(1.0)
    record = doc["efficiency_reference"]
    assert record["commit"] == "abc1234" and record["sha256"] == REFERENCE.sha256
    assert record["basis"] == {"init_state": 2, "none": 1}
    assert record["tasks_without_reference"] == ["libero_spatial/1"]
    assert doc["macro_average"]["quality"]["jerk"] == pytest.approx(suite["quality"]["jerk"])
    text = format_tables([("rtc", doc)])
    assert "Table 4: trajectory quality" in text
    row = next(
        line for line in text.splitlines() if line.startswith("| rtc | rtc:execute=4 | 2 | 0 | SPATIAL")
    )
    assert "| 4.00 |" in row and "| 2.00 |" in row  # jerk 4.00 m/s^3; EE-osc 2.00 mm


def test_efficiency_compares_across_runs():
    """An episode's efficiency does not depend on the other episodes of its run: a run whose only success
    is trial 0 scores what trial 0 scores in a run with more successes (not 1.00)."""
    cfg = {"policy": "x", "execution": "sync"}
    alone = aggregate(cfg, {("libero_spatial", 0, 0): qep(0, True, 2.0, 4.0, jerk=1.0)}, REFERENCE)
    crowd = aggregate(cfg, {("libero_spatial", 0, 0): qep(0, True, 2.0, 4.0, jerk=1.0),
                            ("libero_spatial", 0, 1): qep(1, True, 0.5, 1.0, jerk=1.0)}, REFERENCE)
    solo = alone["suites"]["libero_spatial"]["tasks"]["0"]["episodes"][0]["quality"]["path_efficiency"]
    first = crowd["suites"]["libero_spatial"]["tasks"]["0"]["episodes"][0]["quality"]["path_efficiency"]
    assert solo == first == pytest.approx(0.5)
    # sampled scenes have no init state of their own: the task's median (0.8 m) is the reference
    one = {("libero_spatial", 0, 0): qep(0, True, 2.0, 4.0, jerk=1.0)}
    sampled = aggregate({**cfg, "init": "sampled"}, one, REFERENCE)
    task = sampled["suites"]["libero_spatial"]["tasks"]["0"]
    assert task["episodes"][0]["quality"]["path_efficiency"] == pytest.approx(0.4)
    assert task["efficiency_basis"] == {"task_median": 1}
    # a fixed init state the oracle failed (none stored for trial 5): the median as well, counted as such
    other = aggregate(cfg, {("libero_spatial", 0, 5): qep(5, True, 1.6, 6.0, jerk=1.0)}, REFERENCE)
    task = other["suites"]["libero_spatial"]["tasks"]["0"]
    assert task["episodes"][0]["quality"]["joint_efficiency"] == pytest.approx(0.5)
    assert task["efficiency_basis"] == {"task_median": 1}


def test_old_metrics_without_quality_still_aggregate(doc):
    """Episodes recorded before quality existed (no "quality" key): counted nowhere, shown as '–'."""
    q = doc["suites"]["libero_spatial"]["quality"]
    assert q["n"] == 0 and q["jerk"] is None and q["path_efficiency"] is None
    assert "| – |" in format_tables(doc)


def test_retries_are_aggregated_per_task_suite_and_run():
    """Re-grasps per episode (eval.progress): mean and share of episodes with one, errors left out; runs
    written before the field aggregate to nulls."""
    with_retries = {
        ("libero_spatial", 0, 0): ep(0, [4], 1.0, success=True) | {"retries": [0]},
        ("libero_spatial", 0, 1): ep(1, [2], 0.5) | {"retries": [3]},
        ("libero_spatial", 0, 2): ep(2, [4], 1.0, success=True) | {"retries": [1]},
        ("libero_spatial", 0, 3): ep(3, [1], 0.25, error="env.step raised ...") | {"retries": [5]},
        ("libero_10", 8, 0): ep(0, [4, 4, 2], 1.0, success=True) | {"retries": [1, 1, 0]},
    }
    doc = aggregate({"policy": "x"}, with_retries)
    task = doc["suites"]["libero_spatial"]["tasks"]["0"]
    assert task["retries"] == {"n": 3, "mean": pytest.approx(4 / 3), "episode_rate": pytest.approx(2 / 3)}
    assert [e["retries"] for e in task["episodes"]] == [[0], [3], [1], [5]]
    assert doc["suites"]["libero_10"]["retries"] == {"n": 1, "mean": 2.0, "episode_rate": 1.0}
    assert doc["macro_average"]["retries"]["mean"] == pytest.approx((4 / 3 + 2) / 2)
    lines = format_tables(doc).splitlines()
    row = next(line for line in lines if line.startswith("| run | sync | 0 | 0 | SPATIAL"))
    assert row.endswith("| 1.33 | 66.7 | 4 |")
    old = aggregate({"policy": "x"}, {("libero_spatial", 0, 0): ep(0, [4], 1.0, success=True)})
    assert old["suites"]["libero_spatial"]["retries"] == {"n": 0, "mean": None, "episode_rate": None}


def test_load_runs_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no metrics.json"):
        load_runs([str(tmp_path)])
    (tmp_path / "metrics.json").write_text(json.dumps({"x": 1}))
    with pytest.raises(ValueError, match="not a wam-eval metrics.json"):
        load_runs([str(tmp_path)])
