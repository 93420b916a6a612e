"""``wam-merge`` end to end on the stand-in model (wam/merge/cli.py, wam/merge/pipeline.py)."""

import json
import sys
from pathlib import Path

import pytest
import torch
from _merge_helpers import TinyFlowPolicy, cached_family, one_thread
from safetensors.torch import load_file

from data.normalize import load_stats
from wam.merge import cli

STANDIN = ["--model-class", "_merge_helpers:TinyFlowPolicy",
           "--batches", "_merge_helpers:build_batches"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    folders, held_out = cached_family(3)
    val = tmp_path_factory.mktemp("val")
    torch.save(held_out, val / "val.pt")
    return [str(f) for f in folders], val


def _run(argv):
    with one_thread():
        return cli.main(argv)


def test_cli_writes_a_loadable_checkpoint_and_the_report(setup, tmp_path, capsys):
    folders, val = setup
    out = tmp_path / "merged"
    rc = _run(["--checkpoints", *folders, "--method", "greedy", "--val-data", str(val), "--out", str(out),
               "--batch-size", "64", *STANDIN])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json", "merge_report.json", "model.safetensors", "model_config.json", "norm_stats.json"]
    report = json.loads((out / "merge_report.json").read_text())
    assert report["method"] == "greedy"
    assert report["merged_loss"] <= min(report["candidate_losses"])
    assert len(report["weights"]) == 3 and report["trace"]
    assert report["validation"]["batches"] == 3 and report["validation"]["samples"] == 192
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["weights"] == report["weights"]
    # the folder loads like any checkpoint and holds exactly the weighted sum
    merged = TinyFlowPolicy.from_pretrained(out)
    src = [load_file(f"{f}/model.safetensors") for f in folders]
    w = report["weights"]
    want = sum(wi * s["net.0.weight"].double() for wi, s in zip(w, src, strict=True)).float()
    torch.testing.assert_close(merged.state_dict()["net.0.weight"], want, rtol=0, atol=0)
    stats = load_stats(out / "norm_stats.json")
    assert set(stats) == {"observation.state", "action"}
    top = folders[max(range(3), key=lambda i: w[i])]
    assert (out / "config.json").read_text() == (Path(top) / "config.json").read_text()  # verbatim


def test_manual_weights_without_validation(setup, tmp_path):
    folders, _ = setup
    out = tmp_path / "manual"
    assert _run(["--checkpoints", *folders, "--weights", "0.5", "0.3", "0.2", "--no-validation",
                 "--out", str(out)]) == 0
    report = json.loads((out / "merge_report.json").read_text())
    assert report["method"] == "manual" and report["weights"] == [0.5, 0.3, 0.2]
    assert report["merged_loss"] is None and report["candidate_losses"] is None


def test_bad_input_fails_before_anything_is_written(setup, tmp_path, capsys):
    folders, val = setup
    out = tmp_path / "never"
    base = ["--out", str(out), "--val-data", str(val), *STANDIN]
    cases = [
        (["--checkpoints", folders[0], "--method", "average"], "at least two"),
        (["--checkpoints", *folders, "--weights", "0.5", "nan", "0.5"], "finite"),
        (["--checkpoints", *folders, "--weights", "0.5", "0.5"], "got 2 weights for 3"),
        (["--checkpoints", *folders, "--method", "greedy", "--val-batches", "0"], "validation set is empty"),
    ]
    for argv, msg in cases:
        assert _run(argv + base) == 2, argv
        assert msg in capsys.readouterr().err
        assert not out.exists()
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]


def test_existing_output_is_never_overwritten_silently(setup, tmp_path, capsys):
    folders, _ = setup
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    argv = ["--checkpoints", *folders, "--method", "average", "--no-validation", "--out", str(out)]
    assert _run(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"
    assert _run([*argv, "--overwrite"]) == 0
    assert not (out / "keep.txt").exists() and (out / "model.safetensors").is_file()
    assert _run(["--checkpoints", *folders, "--method", "average", "--no-validation", "--out", folders[0],
                 "--overwrite"]) == 2
    assert "one of the input checkpoints" in capsys.readouterr().err


def test_eval_flag_runs_wam_eval_on_the_merged_folder(setup, tmp_path, monkeypatch):
    folders, _ = setup
    calls = []

    def fake_run(cmd, check):
        calls.append(cmd)
        out = tmp_path / "ev_eval"
        out.mkdir(parents=True)
        (out / "metrics.json").write_text(json.dumps({"success_rate": 0.5}))
        return type("P", (), {"returncode": 0})()

    monkeypatch.setattr(cli.subprocess, "run", fake_run)
    out = tmp_path / "ev"
    assert _run(["--checkpoints", *folders, "--method", "average", "--no-validation", "--out", str(out),
                 "--eval-suites", "libero_spatial", "--eval-trials", "2"]) == 0
    assert calls == [[sys.executable, "-m", "eval.cli", "run", "--policy", str(out),
                      "--suites", "libero_spatial", "--out", str(tmp_path / "ev_eval"), "--trials", "2"]]
    report = json.loads((out / "merge_report.json").read_text())
    assert report["eval"]["metrics"] == {"success_rate": 0.5}
    assert report["eval"]["command"][:4] == ["wam-eval", "run", "--policy", str(out)]
    assert sorted(p.name for p in out.iterdir()) == [  # the checkpoint folder stays a checkpoint folder
        "config.json", "merge_report.json", "model.safetensors", "model_config.json", "norm_stats.json"]


def test_a_failing_wam_eval_fails_the_merge_command(setup, tmp_path, capsys):
    """The real wam-eval subprocess, refusing an unknown suite: the merge is kept, the report records the
    failed evaluation, and wam-merge exits 1 (not 0)."""
    folders, _ = setup
    out = tmp_path / "ev"
    rc = _run(["--checkpoints", *folders, "--method", "average", "--no-validation", "--out", str(out),
               "--eval-suites", "libero_nope", "--eval-trials", "1"])
    report = json.loads((out / "merge_report.json").read_text())
    assert report["eval"]["returncode"] == 2 and report["eval"]["metrics"] is None
    assert rc == 1 and "evaluation failed (exit 2)" in capsys.readouterr().err
    assert (out / "model.safetensors").is_file()


def test_non_finite_candidates_and_losses_are_named_errors_with_status_2(setup, tmp_path, capsys):
    from safetensors.torch import save_file

    folders, val = setup
    bad = tmp_path / "bad"
    import shutil

    shutil.copytree(folders[0], bad)
    state = load_file(bad / "model.safetensors")
    state["net.0.weight"][0, 0] = float("nan")
    save_file(state, str(bad / "model.safetensors"), metadata={"format": "pt"})
    out = tmp_path / "merged"
    assert _run(["--checkpoints", folders[1], str(bad), "--weights", "0.5", "0.5", "--no-validation",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"candidate {bad}: tensor 'net.0.weight' holds 1 non-finite" in err and not out.exists()
    # finite candidates, validation data with a NaN: the loss is not finite -> a named error, status 2
    held = torch.load(val / "val.pt")
    held["state"][0, 0] = float("nan")
    nan_val = tmp_path / "nan_val"
    nan_val.mkdir()
    torch.save(held, nan_val / "val.pt")
    assert _run(["--checkpoints", *folders, "--method", "greedy", "--val-data", str(nan_val), "--out",
                 str(out), "--batch-size", "64", *STANDIN]) == 2
    err = capsys.readouterr().err
    assert "validation loss is not finite (nan) for candidate" in err and not out.exists()
