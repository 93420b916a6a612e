"""The Adaptive Continuation Router ([LIBERO-LQ] Section 4): the RETAIN / RELEASE hook of rtc and legato,
chunk replay, the label set, the router trained by the common trainer, and ``acr`` checked up front."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from eval.latency import Latency, LatencyLoop
from eval.toy_flow import GaussianChunkSampler
from wam.core.continuation_labels import (
    LabelSetError,
    load_label_set,
    open_for_writing,
    shard_name,
    write_shard,
)
from wam.core.execution import ExecutionConfigError, check_execution, make_execution
from wam.core.execution.routing import Boundary
from wam.policies.continuation_router.model import ContinuationRouter
from wam.policies.continuation_router.tiny import synthetic_rows, tiny_config, write_tiny_checkpoint

H = 8


def obs_at(t: int):
    from wam.core.policy_interface import Observation

    return Observation({}, np.zeros(8, np.float32), "task", step=t)


class Noisy:
    """A flow policy whose chunk depends on the query and whose sampler has spread (sigma 0.5), so guidance
    and its release change the chunk; noise seeded per query, so runs repeat exactly."""

    horizon = H
    fingerprint = "sha256:noisy"

    def __init__(self):
        self.n = 0

    def reset(self, task):
        self.n = 0

    def flow_sampler(self, obs):
        self.n += 1
        mean = np.tile(np.linspace(-0.5, 0.5, H)[:, None] * (1 + 0.1 * self.n), (1, 7)).astype(np.float32)
        mean[:, -1] = 0.0
        return GaussianChunkSampler(mean, sigma=0.5, steps=4, generator=torch.Generator().manual_seed(self.n))

    def infer(self, obs):
        from wam.core.policy_interface import sample_flow

        return sample_flow(self.flow_sampler(obs))


def run(spec_or_execution, steps: int = 40, d: int = 2, policy=None):
    ex = make_execution(spec_or_execution) if isinstance(spec_or_execution, str) else spec_or_execution
    policy = policy or Noisy()
    check_execution(ex, policy, d)
    loop = LatencyLoop(ex, policy, Latency(delay=d))
    actions = np.stack([loop.step(t, obs_at(t)) for t in range(steps)])
    return actions, ex, loop


# ---------------------------------------------------------------- the hook
def test_rtc_decisions_are_its_release_and_retain_schedules_exactly():
    retain, *_ = run("rtc:execute=4,schedule=exp")
    release, *_ = run("rtc:execute=4,schedule=zeros")
    assert not np.allclose(retain, release)  # the overlap's guidance matters for this policy
    seen: list[Boundary] = []
    for decision, expected in ((False, retain), (True, release)):
        ex = make_execution("rtc:execute=4,schedule=exp")
        ex.decider = lambda b, decision=decision: seen.append(b) or decision
        actions, ex, loop = run(ex)
        np.testing.assert_array_equal(actions, expected)
        # every query but the first continues a running chunk: one decision each, recorded
        assert [s for s, _ in ex.decisions] == loop.query_steps[1:]
        assert all(r is decision for _, r in ex.decisions)
    b = seen[0]
    ref, mask = b.reference()
    assert ref.shape == (H, 7) and mask.tolist() == [1.0] * len(b.tail) + [0.0] * (H - len(b.tail))
    np.testing.assert_array_equal(ref[: len(b.tail)], b.tail)
    assert b.features().shape == (7,)  # the toy sampler's stand-in for a pooled encoding


def test_legato_decisions_set_its_ramp_per_query():
    class Ramps(Noisy):
        """:class:`Noisy` trained (in name) for committed prefixes and ramps of up to 2."""

        trained_max_delay, trained_max_ramp = 2, 2

        def infer_prefixed(self, obs, committed, known=None, ramp=0, sampler=None):
            self.ramps = getattr(self, "ramps", []) + [(ramp, sampler is not None)]
            chunk = self.infer(obs)
            chunk[: len(committed)] = committed
            return chunk

    pattern = iter([True, False] * 20)
    ex = make_execution("legato:execute=4,ramp=2")
    ex.decider = lambda b: next(pattern)
    policy = Ramps()
    _, ex, _ = run(ex, policy=policy)
    assert policy.ramps[0] == (0, False)  # the first query continues nothing: no ramp, no encoding asked
    # then RELEASE -> r = 0 and RETAIN -> the configured r = 2, alternating as the decider said
    assert ex.decisions and [r for r, _ in policy.ramps[1:]] == [0 if rel else 2 for _, rel in ex.decisions]
    assert all(encoded for _, encoded in policy.ramps[1:])  # routed queries hand their encoding on


def test_replayed_chunks_answer_the_first_queries_then_the_policy_again():
    actions, ex, loop = run("rtc:execute=4")
    recorded = np.stack(loop.chunks)
    restored = []
    fresh = make_execution("rtc:execute=4")
    fresh.replay(recorded[:3], then=lambda: restored.append(True))
    policy = Noisy()
    again, fresh, loop2 = run(fresh, policy=policy)
    np.testing.assert_array_equal(again[: loop.query_steps[3]], actions[: loop.query_steps[3]])
    np.testing.assert_array_equal(np.stack(loop2.chunks)[:3], recorded[:3])
    assert restored == [True] and policy.n == len(loop2.query_steps) - 3  # the policy ran only after replay
    assert len(fresh.decisions) == len(loop2.query_steps) - 3  # replayed queries are not decided again


def test_a_label_is_decided_by_progress_then_success_then_jerk_beyond_the_margin():
    from eval.forks import ForkOutcome, release_wins

    retain = ForkOutcome(progress=0.5, success=False, steps=48, jerk=10.0)
    assert release_wins(retain, ForkOutcome(0.75, False, 48, 30.0))  # more progress wins whatever the jerk
    assert not release_wins(retain, ForkOutcome(0.25, False, 48, 1.0))
    done = ForkOutcome(1.0, True, 20, 30.0)
    assert release_wins(ForkOutcome(1.0, False, 48, 5.0), done)  # success breaks a progress tie
    assert release_wins(retain, ForkOutcome(0.5, False, 48, 9.9))  # then any lower jerk, by default
    assert not release_wins(retain, ForkOutcome(0.5, False, 48, 9.9), jerk_margin=0.05)  # not beyond 5 %
    assert release_wins(retain, ForkOutcome(0.5, False, 48, 9.4), jerk_margin=0.05)
    assert not release_wins(retain, ForkOutcome(0.5, False, 48, 10.0))  # a full tie is RETAIN
    with pytest.raises(ValueError, match="jerk_margin must be >= 0"):
        release_wins(retain, retain, jerk_margin=-0.1)


# ---------------------------------------------------------------- label set and router
def scenes(episodes: int) -> dict:
    from wam.core.scene_provenance import Scenes

    out = Scenes()
    for e in range(episodes):
        out.add("libero_spatial", 0, "sampled", 7000 + e, 7)
    return out.to_json()


def write_labels(folder, episodes: int = 6, rows: int = 40, **meta_overrides) -> dict:
    meta = {
        "format": 1, "fingerprint": "sha256:noisy", "execution": "rtc:execute=4", "delay": 2, "horizon": 12,
        "forks_per_episode": rows, "behaviour": "retain", "criterion": "test", "seed": 7, "success_hold": 1,
        "feature_dim": 32, "chunk_horizon": H, "scenes": scenes(episodes),
    }
    meta.update(meta_overrides)
    meta = open_for_writing(folder, meta)
    for e in range(episodes):
        write_shard(folder, shard_name("libero_spatial", 0, 7000 + e), synthetic_rows(rows, seed=e))
    return meta


def test_a_label_set_refuses_other_settings_and_malformed_shards(tmp_path):
    write_labels(tmp_path / "labels", episodes=2)
    labels = load_label_set(tmp_path / "labels")
    assert len(labels) == 80 and labels.episode.tolist() == [0] * 40 + [1] * 40
    with pytest.raises(LabelSetError, match=r"made with other settings \{'delay': \(2, 4\)\}"):
        write_labels(tmp_path / "labels", delay=4)
    bad = synthetic_rows(3)
    bad["features"] = bad["features"][:, :5]
    write_shard(tmp_path / "labels", shard_name("libero_spatial", 1, 7000), bad)
    with pytest.raises(LabelSetError, match=r"task01_trial7000.safetensors: features \(3, 5\)"):
        load_label_set(tmp_path / "labels")
    with pytest.raises(LabelSetError, match="no label set here"):
        load_label_set(tmp_path / "nowhere")


def test_the_router_learns_a_learnable_label_through_the_common_trainer(tmp_path):
    from wam.training.cli import main as wam_train

    write_labels(tmp_path / "labels", episodes=6, rows=200)
    run_dir = tmp_path / "run"
    args = ["recipes/router/_base.yaml", f"data.path={tmp_path / 'labels'}", f"output_dir={run_dir}",
            "data.val_episodes=2", "max_steps=300", "save_every=300", "eval_every=300", "log_every=50"]
    assert wam_train(args) == 0
    ckpt = run_dir / "checkpoint-300"
    router = ContinuationRouter.from_pretrained(ckpt)
    c = router.config
    assert (c.feature_dim, c.horizon, c.base_fingerprint, c.base_execution, c.base_delay) == (
        32, H, "sha256:noisy", "rtc:execute=4", 2
    )
    held_out = synthetic_rows(200, seed=99)
    with torch.no_grad():
        logit = router(*(torch.from_numpy(held_out[k]) for k in ("features", "reference", "mask")))
    accuracy = float(((logit > 0).numpy() == (held_out["label"] > 0)).mean())
    assert accuracy > 0.85, accuracy  # RELEASE iff feature 0 > 0, from 800 training rows
    provenance = json.loads((ckpt / "provenance.json").read_text())
    assert provenance["episodes"] == 6
    with pytest.raises(ValueError, match=r"trained for \(B, 32\) / \(B, 8, 7\)"):
        router(torch.zeros(1, 31), torch.zeros(1, H, 7), torch.zeros(1, H))


# ---------------------------------------------------------------- acr
def test_acr_routes_by_the_router_threshold_and_is_checked_before_any_episode(tmp_path):
    router = tmp_path / "router"
    write_tiny_checkpoint(router, feature_dim=7, base_delay=2, base_execution="rtc:execute=4",
                          base_fingerprint=Noisy.fingerprint)
    retain, *_ = run("rtc:execute=4")
    release, *_ = run("rtc:execute=4,schedule=zeros")
    always, ex, loop = run(f"acr:router={router},threshold=0")  # p > 0 always: RELEASE
    np.testing.assert_array_equal(always, release)
    never, ex, loop = run(f"acr:router={router},threshold=1")  # p > 1 never: RETAIN
    np.testing.assert_array_equal(never, retain)
    assert len(ex.decisions) == len(loop.query_steps) - 1 and len(ex.router_seconds) == len(ex.decisions)
    mixed, ex, _ = run(f"acr:router={router}")
    assert ex.describe()["base_execution"] == "rtc:execute=4"

    with pytest.raises(ExecutionConfigError, match="router=CKPT is required"):
        make_execution("acr")
    with pytest.raises(ExecutionConfigError, match="is not a checkpoint folder"):
        make_execution(f"acr:router={tmp_path / 'missing'}")
    from wam.policies.state_flow_policy.tiny import write_tiny_checkpoint as write_state

    write_state(tmp_path / "policy")
    with pytest.raises(ExecutionConfigError, match="'state_flow_policy' checkpoint, not continuation_router"):
        make_execution(f"acr:router={tmp_path / 'policy'}")
    other = Noisy()
    other.fingerprint = "sha256:another"
    with pytest.raises(ExecutionConfigError, match="trained for the checkpoint sha256:noisy, but the policy"):
        check_execution(make_execution(f"acr:router={router}"), other, 2)
    with pytest.raises(ExecutionConfigError, match="trained at the fixed delay d=2, the run has d=4"):
        check_execution(make_execution(f"acr:router={router}"), Noisy(), 4)
    write_tiny_checkpoint(tmp_path / "sync_router", feature_dim=7, base_execution="sync",
                          base_fingerprint=Noisy.fingerprint)
    with pytest.raises(ExecutionConfigError, match="has no RETAIN / RELEASE decision"):
        make_execution(f"acr:router={tmp_path / 'sync_router'}")


def test_a_run_with_acr_is_keyed_on_the_routers_content_not_its_path(tmp_path):
    from eval.runner import _resume_value

    router = tmp_path / "router"
    write_tiny_checkpoint(router, seed=0, feature_dim=7, base_fingerprint=Noisy.fingerprint)
    first = make_execution(f"acr:router={router}").identity()
    assert first == make_execution(f"acr:router={router}").identity() and "[router sha256:" in first
    write_tiny_checkpoint(router, seed=1, feature_dim=7, base_fingerprint=Noisy.fingerprint)  # retrained
    assert make_execution(f"acr:router={router}").identity() != first
    # a scheme naming no file: every parameter's value, defaults included (a changed default is another run)
    assert make_execution("rtc:execute=4").identity() == "rtc:beta=5.0,execute=4,schedule=exp"
    assert make_execution("sync").identity() == "sync:execute=None"
    assert make_execution("sync").spec() == "sync"
    # a run folder written before the identity existed, or before it held every value, reads as its spec
    # under today's defaults
    assert _resume_value({"execution": "sync:8"}, "execution_identity") == "sync:execute=8"
    old = {"execution": "rtc:execute=4", "execution_identity": "rtc:execute=4"}
    assert _resume_value(old, "execution_identity") == make_execution("rtc:execute=4").identity()


def test_the_router_config_names_an_incomplete_or_inconsistent_config():
    with pytest.raises(ValueError, match="come from the label set"):
        ContinuationRouter(tiny_config(feature_dim=0, feature_mean=(), feature_std=()))
    with pytest.raises(ValueError, match="feature_mean / feature_std need feature_dim=4"):
        tiny_config(feature_dim=4, feature_mean=(0.0,) * 3)
