"""Faults and bad input through the public commands: run folders and checkpoints that cannot be confused.

Each test drives ``wam-eval``, ``wam-serve``, ``wam-merge``, ``wam-data`` or ``wam-train`` the way a user
would (their ``main``), on small real checkpoints and datasets, and checks the exit status, that the
message names the file, field or process at fault, and that nothing already written is lost. The table
of what each fault gets is ``docs/bad_input.md``.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from _lock_helpers import hold

from data.cli import main as wam_data
from eval.cli import main as wam_eval
from eval.serving.cli import main as wam_serve
from wam.merge.cli import main as wam_merge
from wam.policies.state_flow_policy.tiny import write_tiny_checkpoint as write_state_checkpoint
from wam.policies.world_action_model.tiny import write_tiny_checkpoint as write_wam_checkpoint
from wam.training.cli import main as wam_train

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.usefixtures("one_thread")


def eval_args(policy, out, *extra):
    return ["--policy", str(policy), "--suites", "libero_spatial", "--tasks", "0", "--trials", "1",
            "--max-steps", "2", "--out", str(out), "--quiet", *extra]



# ---------------------------------------------------------------------------------------- broken
@pytest.mark.sim
def test_evaluation_resumes_on_the_policys_content_not_its_path(tmp_path, capsys):
    ckpt, out = tmp_path / "ckpt", tmp_path / "eval"
    write_wam_checkpoint(ckpt, seed=0)
    assert wam_eval(eval_args(ckpt, out)) == 0
    first = json.loads((out / "metrics.json").read_text())
    identity = first["config"]["policy_identity"]
    assert identity["kind"] == "checkpoint" and identity["sha256"].startswith("sha256:")
    moved = tmp_path / "moved"  # the same weights found at another path: the same run, resumed
    shutil.copytree(ckpt, moved)
    assert wam_eval(eval_args(moved, out)) == 0
    assert json.loads((out / "metrics.json").read_text())["suites"] == first["suites"]
    capsys.readouterr()
    write_wam_checkpoint(ckpt, seed=1)  # other weights at the same path: refused by name
    assert wam_eval(eval_args(ckpt, out)) == 2
    err = capsys.readouterr().err
    assert "holds episodes of another policy" in err and str(ckpt.resolve()) in err
    assert wam_eval(eval_args(f"{moved}?seed=3", out)) == 2  # other options are another policy
    assert "holds episodes of another policy" in capsys.readouterr().err
    assert json.loads((out / "metrics.json").read_text())["suites"] == first["suites"]  # nothing lost


def test_a_second_writer_of_a_run_folder_or_a_dataset_is_refused_naming_the_first(tmp_path, capsys):
    out = tmp_path / "eval"
    proc = hold(out, "wam-eval")
    try:
        assert wam_eval(eval_args("zero", out)) == 2
        err = capsys.readouterr().err
        assert "is being written by another process" in err and f"pid {proc.pid}" in err
        assert not (out / "metrics.json").exists()
        data = tmp_path / "data"
        proc2 = hold(data, "wam-eval")
        try:
            rc = wam_data(["collect", "--suites", "libero_spatial", "--tasks", "0", "--episodes", "1",
                           "--cameras", "none", "--out", str(data)])
            assert rc == 2 and f"pid {proc2.pid}" in capsys.readouterr().err
        finally:
            proc2.communicate("")
    finally:
        proc.communicate("")


@pytest.mark.parametrize("command", ["wam-eval", "wam-serve", "wam-merge"])
def test_a_checkpoint_config_is_read_through_the_schema_every_field_required(tmp_path, capsys, command):
    ckpt = tmp_path / "ckpt"
    write_wam_checkpoint(ckpt)
    path = ckpt / "model_config.json"
    raw = json.loads(path.read_text())

    def run() -> tuple[int, str]:
        if command == "wam-eval":
            rc = wam_eval(eval_args(ckpt, tmp_path / f"eval-{len(list(tmp_path.iterdir()))}"))
        elif command == "wam-serve":
            rc = wam_serve(["--policy", str(ckpt), "--port", "0"])
        else:
            rc = wam_merge(["--checkpoints", str(ckpt), str(ckpt2), "--weights", "0.5", "0.5",
                            "--no-validation", "--out", str(tmp_path / "merged")])
        return rc, capsys.readouterr().err

    ckpt2 = tmp_path / "ckpt2"
    write_wam_checkpoint(ckpt2, seed=1)
    for change, message in [
        ({k: v for k, v in raw.items() if k not in ("image_size", "inference_steps")},
         r"missing required keys 'image_size', 'inference_steps'"),
        ({**raw, "condition": "no"}, r"condition must be true or false, got 'no'"),
        ({**raw, "inference_steps": 5.5}, r"inference_steps must be an integer, got 5.5"),
        ({**raw, "backbone": {k: v for k, v in raw["backbone"].items() if k != "num_layers"}},
         r"missing required key 'backbone.num_layers'"),
    ]:
        path.write_text(json.dumps(change))
        rc, err = run()
        assert rc == 2 and "model_config.json" in err and re.search(message, err), err
    path.write_text(json.dumps(raw))
    weights = ckpt / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:4000])  # truncated
    rc, err = run()
    assert rc == 2 and "model.safetensors: not a readable safetensors file" in err, err


def test_non_finite_statistics_are_named_at_load_and_at_merge(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    write_state_checkpoint(a)
    write_state_checkpoint(b, seed=1)
    stats = json.loads((b / "norm_stats.json").read_text())
    stats["action"]["q99"][2] = float("nan")
    (b / "norm_stats.json").write_text(json.dumps(stats))
    assert wam_eval(eval_args(b, tmp_path / "eval")) == 2
    assert "norm_stats.json['action']: non-finite values in ['q99']" in capsys.readouterr().err
    rc = wam_merge(["--checkpoints", str(a), str(b), "--weights", "0.5", "0.5", "--no-validation",
                    "--out", str(tmp_path / "merged")])
    assert rc == 2 and "non-finite values in ['q99']" in capsys.readouterr().err
    assert not (tmp_path / "merged").exists()


@pytest.mark.sim
def test_collection_resume_keys_on_how_an_episode_was_made(tmp_path, capsys):
    data = tmp_path / "data"
    base = ["collect", "--suites", "libero_spatial", "--tasks", "0", "--episodes", "1", "--max-steps", "3",
            "--cameras", "none", "--out", str(data)]

    def collect(*extra) -> dict:
        assert wam_data([*base, *extra]) == 0
        return json.loads(capsys.readouterr().out)

    assert collect()["written"] == 1
    noisy = collect("--action-noise", "0.3")  # DART data of the same init state: another episode
    assert noisy["written"] == 1 and noisy["already_done"] == 0 and noisy["beside_other_makings"] == 1
    assert collect("--action-noise", "0.3")["already_done"] == 1
    from data.reader import LeRobotDataset

    ds = LeRobotDataset(data, names=None)  # a state-only dataset: no camera features
    assert sorted(ds.row(e)["action_noise"] for e in ds.episode_ids) == [0.0, 0.3]
    rc = wam_data([*base[:-4], "--cameras", "agentview", "--out", str(data)])  # another schema
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("wam-data: error:") and "features differ" in err
    assert "Traceback" not in err


def test_a_merge_never_deletes_its_inputs(tmp_path, capsys):
    run = tmp_path / "runs" / "a"
    for step in (1, 2):
        write_state_checkpoint(run / f"checkpoint-{step}", seed=step)
    before = sorted(str(p.relative_to(run)) for p in run.rglob("*"))
    for out in (run, run / "checkpoint-1" / "merged", tmp_path / "runs"):
        rc = wam_merge(["--checkpoints", str(run / "checkpoint-1"), str(run / "checkpoint-2"), "--weights",
                        "0.5", "0.5", "--no-validation", "--out", str(out), "--overwrite"])
        err = capsys.readouterr().err
        assert rc == 2 and ("contains the input checkpoint" in err or "lies inside the input" in err), err
    assert sorted(str(p.relative_to(run)) for p in run.rglob("*")) == before


# ---------------------------------------------------------------------------------------- weak
def test_a_failed_training_start_leaves_no_empty_run_folder_and_recipes_name_every_bad_key(tmp_path, capsys):
    out = tmp_path / "toy"
    empty = tmp_path / "no_toy_data"
    empty.mkdir()
    toy = str(ROOT / "recipes/tiny/toy.yaml")
    rc = wam_train([toy, f"output_dir={out}", f"data.path={empty}"])
    assert rc != 0 and not out.exists()
    capsys.readouterr()
    assert wam_train([toy, f"output_dir={out}", "optim.lr=nan"]) == 2
    assert "optim.lr must be a finite number, got 'nan'" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"base: {toy}\nmax_step: 3\nlog_evry: 2\n")
    assert wam_train([str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unknown keys 'max_step' (did you mean 'max_steps'?), 'log_evry' (did you mean" in err


def test_non_finite_values_in_a_dataset_statistic_file_are_named(tmp_path):
    from data.normalize import load_stats

    path = tmp_path / "stats.json"
    keys = ("mean", "std", "min", "max", "q01", "q99")
    path.write_text(json.dumps({"state": {**{k: [0.0, np.inf] for k in keys}, "count": 3}}))
    with pytest.raises(ValueError, match=r"stats.json\['state'\]: non-finite values in \['mean', 'std'"):
        load_stats(path)


def test_a_run_folder_without_a_policy_identity_is_not_resumed(tmp_path, capsys):
    out = tmp_path / "old"
    out.mkdir()
    doc = {"config": {"policy": "zero", "seed": 7, "execution": "sync"}, "suites": {}}
    (out / "metrics.json").write_text(json.dumps(doc))
    assert wam_eval(eval_args("zero", out)) == 2
    assert "written before evaluation runs were keyed on the policy's content" in capsys.readouterr().err
    assert json.loads((out / "metrics.json").read_text()) == doc


def test_watch_does_not_take_another_policys_evaluation_as_done(tmp_path):
    from eval.policy_specs import policy_identity
    from eval.watch import is_complete

    ckpt = tmp_path / "checkpoint-2"
    write_state_checkpoint(ckpt)
    metrics = tmp_path / "metrics.json"
    metrics.write_text(json.dumps({"config": {"policy_identity": policy_identity(str(ckpt))}, "n_episodes": 3,
                                   "n_errors": 0}))
    assert is_complete(metrics, 3, policy_identity(str(ckpt)))
    write_state_checkpoint(ckpt, seed=5)  # republished with other weights
    assert not is_complete(metrics, 3, policy_identity(str(ckpt))) and is_complete(metrics, 3)


def test_a_second_training_into_one_output_dir_is_refused(tmp_path, capsys):
    out = tmp_path / "toy"
    proc = hold(out, "wam-eval")
    try:
        assert wam_train([str(ROOT / "recipes/tiny/toy.yaml"), f"output_dir={out}", "max_steps=2"]) == 2
        assert f"pid {proc.pid}" in capsys.readouterr().err
        assert [p.name for p in out.iterdir()] == [".wam-lock"]
    finally:
        proc.communicate("")


def test_a_checkpoint_of_an_earlier_config_version_reads_what_that_version_meant(tmp_path):
    from wam.policies.world_action_model.model import WorldActionModel

    write_wam_checkpoint(tmp_path, variant="self_feedback")
    path = tmp_path / "model_config.json"
    raw = json.loads(path.read_text())
    old = {k: v for k, v in raw.items() if k not in ("config_version", "feedback_dropout", "feedback_noise")}
    path.write_text(json.dumps(old))  # as written before config_version 1
    cfg = WorldActionModel.read_config(tmp_path)
    assert cfg.feedback_dropout == 0.0 and cfg.feedback_noise == 0.0 and cfg.self_feedback
    version_1 = {k: v for k, v in raw.items() if k not in ("rtc_max_delay", "rtc_delay_decay")}
    path.write_text(json.dumps({**version_1, "config_version": 1}))  # before training-time RTC
    assert WorldActionModel.read_config(tmp_path).rtc_max_delay == 0
    current = WorldActionModel.config_version  # the current version must say everything
    path.write_text(json.dumps({**old, "config_version": current}))
    with pytest.raises(ValueError, match="missing required keys 'feedback_dropout', 'feedback_noise'"):
        WorldActionModel.read_config(tmp_path)
    path.write_text(json.dumps({**raw, "config_version": 9}))
    with pytest.raises(ValueError, match="config_version 9 is newer than this code reads"):
        WorldActionModel.read_config(tmp_path)
