"""eval.efficiency_reference: the oracle's stored paths that every run's efficiencies divide by."""

import json

import pytest

from eval.efficiency_reference import (
    REFERENCE_FILE,
    EfficiencyReference,
    build_reference,
    default_reference,
    main,
)
from eval.suites import MAIN_SUITES, resolve_tasks


def oracle_run(init="fixed", policy="oracle"):
    def episode(trial, success, path, rot, error=None):
        q = {"path_length": path, "joint_rotation": rot, "jerk": 1.0}
        return {"trial": trial, "success": success, "error": error, "quality": q}

    task = {
        "name": "pick_the_bowl",
        "n_episodes": 4,
        "episodes": [
            episode(0, True, 1.0, 3.0),
            episode(1, False, 9.0, 9.0),  # a failure is no reference
            episode(2, True, 2.0, 1.0),
            episode(3, True, 0.1, 0.1, error="env.step raised"),
        ],
    }
    config = {
        "policy": policy,
        "init": init,
        "execution": "sync:execute=1",
        "seed": 7,
        "versions": {"mujoco": "x"},
    }
    return {"config": config, "suites": {"libero_spatial": {"tasks": {"0": task}}}}


def test_build_keeps_each_successful_init_state_and_the_task_median():
    doc = build_reference(oracle_run(), command="wam-eval run --policy oracle", commit="abc1234")
    entry = doc["tasks"]["libero_spatial"]["0"]
    assert set(entry["init_states"]) == {"0", "2"} and entry["n_success"] == 2 and entry["n_episodes"] == 4
    assert entry["median"] == {"path_length": 1.5, "joint_rotation": 2.0}
    prov = doc["provenance"]
    assert prov["commit"] == "abc1234" and prov["command"] == "wam-eval run --policy oracle"
    assert prov["execution"] == "sync:execute=1" and prov["versions"] == {"mujoco": "x"}
    ref = EfficiencyReference(doc)
    assert ref.value("libero_spatial", 0, 2, "fixed", "path_length") == (2.0, "init_state")
    assert ref.value("libero_spatial", 0, 1, "fixed", "path_length") == (1.5, "task_median")  # oracle failed
    assert ref.value("libero_spatial", 0, 0, "sampled", "joint_rotation") == (2.0, "task_median")
    assert ref.value("libero_object", 0, 0, "fixed", "path_length") == (None, "none")


def test_build_refuses_what_is_not_the_oracle_on_fixed_init_states():
    with pytest.raises(ValueError, match="fixed init states"):
        build_reference(oracle_run(init="sampled"), command="x")
    with pytest.raises(ValueError, match="scripted oracle's; this run's policy is 'runs/x'"):
        build_reference(oracle_run(policy="runs/x"), command="x")


def test_cli_writes_the_reference_and_bad_files_are_named(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps(oracle_run()))
    out = tmp_path / "ref.json"
    assert main([str(run), "--command", "wam-eval run ...", "--commit", "abc1234", "--out", str(out)]) == 0
    ref = EfficiencyReference.load(out)
    assert ref.task("libero_spatial", 0)["n_success"] == 2
    assert ref.provenance()["file"] == str(out) and len(ref.provenance()["sha256"]) == 64
    out.write_text("{not json")
    with pytest.raises(ValueError, match=r"ref\.json: not valid JSON"):
        EfficiencyReference.load(out)
    out.write_text("{}")
    with pytest.raises(ValueError, match="needs 'tasks' and 'provenance'"):
        EfficiencyReference.load(out)
    with pytest.raises(FileNotFoundError, match="no efficiency reference at"):
        EfficiencyReference.load(tmp_path / "missing.json")


def test_the_stored_reference_covers_every_task_of_the_four_suites():
    """The shipped table: the oracle's paths on the fixed init states, every task with a median, and its
    provenance (the command and commit that made it)."""
    ref = default_reference()
    assert ref.path == REFERENCE_FILE
    prov = ref.provenance()
    assert prov["file"] == "eval/references/oracle_paths.json"
    assert prov["policy"] == "oracle" and prov["command"].startswith(
        "OMP_NUM_THREADS=1 wam-eval run --policy oracle"
    )
    assert prov["commit"]
    for suite in MAIN_SUITES:
        for task_id in resolve_tasks(suite, None):
            entry = ref.task(suite, task_id)
            assert entry is not None, f"{suite}/{task_id} has no reference"
            assert entry["n_episodes"] == 50 and entry["n_success"] >= 45
            assert 0 < entry["median"]["path_length"] < 10 and 0 < entry["median"]["joint_rotation"] < 100
