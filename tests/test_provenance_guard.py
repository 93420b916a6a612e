"""The provenance guard and the recipe's execution setting through ``wam-eval`` (no episode needs to run for
the refusals; the accepted runs take two steps of one episode)."""

from __future__ import annotations

import json

import pytest

from eval.cli import main as wam_eval
from wam.core.scene_provenance import Scenes, provenance_doc
from wam.policies.world_action_model.tiny import write_tiny_checkpoint

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture
def ckpt(tmp_path):
    """A tiny checkpoint whose training data started from init state 0 and sampled scene 5000 (seed 7) of
    libero_spatial task 0, and whose recipe names the execution sync:3."""
    folder = tmp_path / "ckpt"
    write_tiny_checkpoint(folder)
    scenes = Scenes()
    scenes.add("libero_spatial", 0, "fixed", 0, 7)
    scenes.add("libero_spatial", 0, "sampled", 5000, 7)
    (folder / "provenance.json").write_text(json.dumps(provenance_doc(["datasets/x"], 2, scenes)))
    (folder / "config.json").write_text(json.dumps({"execution": "sync:3"}))
    return folder


def run(ckpt, out, *extra):
    return wam_eval(["--policy", str(ckpt), "--suites", "libero_spatial", "--tasks", "0", "--trials", "1",
                     "--max-steps", "2", "--out", str(out), "--quiet", *extra])


def test_scenes_of_the_training_data_are_refused_by_name(ckpt, tmp_path, capsys):
    assert run(ckpt, tmp_path / "a") == 2
    err = capsys.readouterr().err
    assert "1 of the 1 scenes to evaluate are scenes its own training data started from" in err
    assert "libero_spatial task 0 fixed trial 0" in err and "--allow-training-scenes" in err
    assert run(ckpt, tmp_path / "b", "--init", "sampled", "--first-trial", "5000") == 2
    assert "sampled trial 5000" in capsys.readouterr().err
    assert not (tmp_path / "a" / "metrics.json").exists() and not (tmp_path / "b" / "metrics.json").exists()


@pytest.mark.sim
def test_held_out_and_allowed_runs_record_the_check_and_the_execution_source(ckpt, tmp_path):
    assert run(ckpt, tmp_path / "val", "--init", "sampled", "--first-trial", "5001") == 0
    config = json.loads((tmp_path / "val" / "metrics.json").read_text())["config"]
    assert config["scene_check"] == {"status": "held out", "training_episodes": 2, "datasets": ["datasets/x"],
                                     "overlap": 0}
    assert config["init"] == "sampled" and config["execution"] == "sync:execute=3"
    assert config["execution_source"] == "the policy's recipe"
    assert run(ckpt, tmp_path / "own", "--allow-training-scenes", "--execution", "sync") == 0
    config = json.loads((tmp_path / "own" / "metrics.json").read_text())["config"]
    assert config["scene_check"]["status"] == "overlap allowed" and config["scene_check"]["overlap"] == 1
    assert config["execution"] == "sync" and config["execution_source"] == "given"
