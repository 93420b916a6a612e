"""A world-action-model checkpoint in the real LIBERO simulator, through the runner's ``evaluate``.

The tiny random checkpoint of the type (:mod:`wam.policies.world_action_model.tiny`) runs two whole chunks
of one episode: the runner renders both cameras at the size the policy asks for, every query reaches the
model at a chunk boundary, and the episode lands in ``metrics.json`` with its actions inside the
controller's bounds. A second run of the same command resumes (nothing recomputed).
"""

from __future__ import annotations

import json

import pytest

from eval.runner import EvalConfig, evaluate
from wam.policies.world_action_model.policy import WAMPolicy
from wam.policies.world_action_model.tiny import write_tiny_checkpoint

pytestmark = [pytest.mark.sim, pytest.mark.usefixtures("one_thread")]


def test_a_tiny_checkpoint_runs_whole_chunks_in_libero(tmp_path, monkeypatch):
    ckpt = tmp_path / "ckpt"
    write_tiny_checkpoint(ckpt, variant="joint")
    seen = []
    infer = WAMPolicy.infer

    def recording(self, obs):
        seen.append((obs.step, {cam: img.shape for cam, img in obs.images.items()}))
        chunk = infer(self, obs)
        assert chunk.shape == (6, 7) and abs(chunk).max() <= 1.0
        return chunk

    monkeypatch.setattr(WAMPolicy, "infer", recording)
    out = tmp_path / "eval"
    cfg = EvalConfig(policy=str(ckpt), suites=("libero_spatial",), tasks=(0,), trials=1, out=str(out),
                     max_steps=12, execution="sync")
    doc = evaluate(cfg, show_progress=False)
    episode = doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"][0]
    assert episode["error"] is None and episode["steps"] == 12 and episode["n_queries"] == 2
    assert seen == [(0, {"agentview": (64, 64, 3), "wrist": (64, 64, 3)}),
                    (6, {"agentview": (64, 64, 3), "wrist": (64, 64, 3)})]
    assert json.loads((out / "metrics.json").read_text())["config"]["policy"] == str(ckpt.resolve())
    seen.clear()
    again = evaluate(cfg, show_progress=False)  # the same run: resumed, no query made
    assert seen == [] and again["suites"] == doc["suites"]
