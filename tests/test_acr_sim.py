"""Forked rollouts on the real simulator: a fork re-enacts its episode exactly, one decision twice gives the
same trajectory, the two decisions part after the committed prefix, ``wam-eval router-labels`` writes a
resumable shard per episode, and an evaluation with ``acr`` resumes only with the same router."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from eval.forks import EpisodeSpec, ForkError, behaviour_episode, fork
from eval.libero_env import LiberoEnv
from wam.core.execution.routing import RELEASE, RETAIN

pytestmark = pytest.mark.sim

SPEC, D = "rtc:execute=4", 2


@pytest.fixture(scope="module")
def env():
    e = LiberoEnv("libero_spatial", 0, cameras=(), environment_state=True)
    yield e
    e.close()


@pytest.fixture(scope="module")
def checkpoint(env, tmp_path_factory):
    """A random state flow policy for this scene (what it does is irrelevant: forks are about state)."""
    from data.normalize import save_stats
    from wam.core.checkpoint_folder import NORM_STATS
    from wam.policies.privileged_state_tiny import tiny_stats
    from wam.policies.state_flow_policy.model import StateFlowModel
    from wam.policies.state_flow_policy.tiny import tiny_config

    folder = tmp_path_factory.mktemp("policy")
    objects = sorted(env.reset(7000, init="sampled").environment_objects)
    language = env.language
    cfg = tiny_config(horizon=16).with_vocabulary(objects, [language], [("libero_spatial", 0, language)])
    torch.manual_seed(0)
    StateFlowModel(cfg).save_pretrained(folder)
    save_stats(tiny_stats(), folder / NORM_STATS)
    return folder


def test_a_fork_re_enacts_its_episode_and_one_decision_twice_is_the_same_rollout(env, checkpoint):
    from wam.policies.state_flow_policy.policy import StateFlowPolicy

    policy = StateFlowPolicy.from_checkpoint(checkpoint)
    episode = EpisodeSpec(env, 7000, delay=D)
    behaviour, points = behaviour_episode(episode, policy, SPEC)
    assert len(points) > 10 and all(p.features.shape == (policy.feature_dim,) for p in points)
    assert behaviour.extras["continuation"] == {"boundaries": len(points), "released": 0}  # RETAIN throughout
    p = points[4]
    steps = 20
    retain, _ = fork(episode, policy, SPEC, behaviour, p, RETAIN, steps)
    n = len(retain.trajectory["actions"])
    assert n == p.step + steps  # stopped at the horizon
    # RETAIN is what the behaviour episode did: the fork continues it bit for bit
    for key in ("actions", "eef_pos", "joint_pos"):
        ran = retain.trajectory[key]
        np.testing.assert_array_equal(ran, behaviour.trajectory[key][: len(ran)])
    first, out_a = fork(episode, policy, SPEC, behaviour, p, RELEASE, steps)
    again, out_b = fork(episode, policy, SPEC, behaviour, p, RELEASE, steps)
    for key in ("actions", "eef_pos", "joint_pos", "torques"):
        np.testing.assert_array_equal(first.trajectory[key], again.trajectory[key])
    assert out_a == out_b
    # the committed prefix runs under both decisions; the released chunk differs after it
    a, r = retain.trajectory["actions"], first.trajectory["actions"]
    np.testing.assert_array_equal(a[: p.step + D], r[: p.step + D])
    assert not np.array_equal(a[p.step + D :], r[p.step + D :])
    # a fork that cannot re-enact the episode (other chunks before the boundary) is refused
    behaviour.trajectory["chunks"][1] *= 0.5
    with pytest.raises(ForkError, match=f"the fork at step {p.step} did not re-enact"):
        fork(episode, policy, SPEC, behaviour, p, RETAIN, steps)


def test_router_labels_write_one_resumable_shard_per_episode(checkpoint, tmp_path):
    from eval.router_labels import collect_labels
    from wam.core.continuation_labels import LabelSetError, load_label_set

    out, logs = tmp_path / "labels", []
    args = dict(delay=D, horizon=8, forks_per_episode=2, workers=1, max_steps=48, log=logs.append)
    collect_labels(str(checkpoint), SPEC, "libero_spatial", [0], 1, out, **args)
    labels = load_label_set(out)
    assert len(labels) == 2 and set(labels.arrays["label"].tolist()) <= {0.0, 1.0}
    assert labels.arrays["reference"].shape == (2, 16, 7) and (labels.arrays["step"] > 0).all()
    meta = json.loads((out / "labels.json").read_text())
    assert meta["scenes"] == {"libero_spatial/0": {"fixed": [], "sampled": {"7": [7000]}}}
    assert meta["execution"] == SPEC and meta["delay"] == D and meta["feature_dim"] == 32
    collect_labels(str(checkpoint), SPEC, "libero_spatial", [0], 1, out, **args)
    assert "1 of 1 episodes already" in logs[-1]
    with pytest.raises(LabelSetError, match="made with other settings"):
        collect_labels(str(checkpoint), SPEC, "libero_spatial", [0], 1, out, **{**args, "horizon": 12})


def test_wam_eval_with_acr_refuses_to_resume_with_a_router_retrained_in_place(checkpoint, tmp_path):
    from eval.runner import EvalConfig, evaluate
    from wam.core.checkpoint_folder import model_fingerprint
    from wam.policies.continuation_router.tiny import write_tiny_checkpoint

    router = tmp_path / "router"
    made_for = dict(feature_dim=32, horizon=16, base_execution=SPEC, base_delay=D,
                    base_fingerprint=model_fingerprint(checkpoint))
    write_tiny_checkpoint(router, seed=0, **made_for)
    cfg = EvalConfig(
        policy=str(checkpoint), suites=("libero_spatial",), tasks=(0,), trials=1, init="sampled",
        first_trial=7000, execution=f"acr:router={router}", delay=D, max_steps=24, out=str(tmp_path / "run"),
    )
    doc = evaluate(cfg, show_progress=False)
    episode = doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"][0]
    assert episode["continuation"]["boundaries"] >= 3
    identity = doc["config"]["execution_identity"]  # every parameter, then the router's content
    assert identity.startswith(f"acr:router={router},threshold=0.5 [router sha256:")
    assert evaluate(cfg, show_progress=False)["n_episodes"] == 1  # the same router: resumes, nothing reruns
    write_tiny_checkpoint(router, seed=1, **made_for)  # retrained into the same folder
    with pytest.raises(ValueError, match="belongs to a different run.*execution_identity"):
        evaluate(cfg, show_progress=False)
