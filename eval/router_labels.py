"""``wam-eval router-labels``: the continuation router's labels from forked rollouts ([LIBERO-LQ] ACR).

Per episode (a sampled scene, never one of LIBERO's fixed init states: those stay the test set): run the
behaviour episode with the base scheme at the fixed delay d (RETAIN at every boundary by default), pick
``--forks-per-episode`` of its boundaries (uniformly, seeded by the episode), fork each both ways
(:mod:`eval.forks`) for ``--horizon`` steps and label it with :func:`eval.forks.release_wins`. Each episode is
one shard of the label folder (:mod:`wam.core.continuation_labels`), written atomically as it
finishes, so an interrupted collection resumes where it stopped; a folder made with other settings (another
checkpoint, scheme, delay, horizon, criterion) is refused.

Cost: a fork re-enacts its prefix from the recorded chunks (simulator steps only) and queries the policy live
for ``horizon`` steps, so an episode costs about ``1 + 2 K horizon / T`` episodes of policy time
(``K`` forks, ``T`` the episode's steps).

    wam-eval router-labels --policy runs/state/libero_spatial_base/checkpoint-6000 \\
        --execution rtc:execute=4,schedule=exp --delay 4 --suite libero_spatial --trials 6 \\
        --out runs/router/spatial_rtc_labels --workers 2
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from eval.libero_env import DEFAULT_SEED

ROUTER_FIRST_TRIAL = 7000  # sampled scenes apart from the demonstrations' (1000.., 2000..) and validation's
CRITERION = "progress, then success, then lower jerk over the fork; ties RETAIN (eval.forks)"  # + jerk_margin


@dataclass(frozen=True)
class LabelJob:
    policy: str
    execution: str
    suite: str
    delay: int
    horizon: int
    forks: int
    seed: int
    success_hold: int
    feature_dim: int
    out: str
    max_steps: int | None = None
    jerk_margin: float = 0.0


def _episode_rng(job: LabelJob, task_id: int, trial: int) -> np.random.Generator:
    return np.random.default_rng([job.seed, task_id, trial])


class _Labeller:
    """One worker: a policy, one env per task (built on first use), one shard per episode."""

    def __init__(self, job: LabelJob):
        from eval.policy_specs import load_policy

        self.job = job
        self.policy = load_policy(job.policy)
        self.envs: dict[int, object] = {}

    def env(self, task_id: int):
        from eval.libero_env import LiberoEnv

        if task_id not in self.envs:
            cams = getattr(self.policy, "cameras", None)
            self.envs[task_id] = LiberoEnv(
                self.job.suite, task_id, cameras=() if cams is None else tuple(cams),
                environment_state=bool(getattr(self.policy, "environment_state", False)),
            )
        return self.envs[task_id]

    def __call__(self, item: tuple[int, int]) -> dict:
        from eval.forks import EpisodeSpec, behaviour_episode, label_boundary
        from wam.core.continuation_labels import shard_name, write_shard

        task_id, trial = item
        job = self.job
        episode = EpisodeSpec(
            self.env(task_id), trial, job.seed, "sampled", job.delay, job.success_hold, job.max_steps
        )
        behaviour, points = behaviour_episode(episode, self.policy, job.execution)
        rng = _episode_rng(job, task_id, trial)
        chosen = sorted(rng.choice(len(points), size=min(job.forks, len(points)), replace=False).tolist())
        rows = []
        for i in chosen:
            p = points[i]
            won, retain, release = label_boundary(
                episode, self.policy, job.execution, behaviour, p, job.horizon, job.jerk_margin
            )
            rows.append((p, won, retain, release))
        h, dz = self.policy.horizon, job.feature_dim
        if points and len(points[0].features) != dz:
            raise ValueError(f"{job.policy}: {len(points[0].features)} feature dims, feature_dim says {dz}")
        arrays = {
            "features": np.array([p.features for p, *_ in rows], np.float32).reshape(len(rows), dz),
            "reference": np.array([p.reference for p, *_ in rows], np.float32).reshape(len(rows), h, 7),
            "mask": np.array([p.mask for p, *_ in rows], np.float32).reshape(len(rows), h),
            "label": np.array([w for _, w, *_ in rows], np.float32),
            "step": np.array([p.step for p, *_ in rows], np.int32),
            "retain_progress": np.array([r.progress for *_, r, _ in rows], np.float32),
            "release_progress": np.array([r.progress for *_, r in rows], np.float32),
            "retain_jerk": np.array([r.jerk for *_, r, _ in rows], np.float32),
            "release_jerk": np.array([r.jerk for *_, r in rows], np.float32),
        }
        write_shard(job.out, shard_name(job.suite, task_id, trial), arrays)
        return {"task": task_id, "trial": trial, "boundaries": len(points), "forks": len(rows),
                "released": int(arrays["label"].sum()), "success": bool(behaviour.success)}

    def close(self) -> None:
        for env in self.envs.values():
            env.close()


def _make_labeller(job: LabelJob) -> _Labeller:
    return _Labeller(job)


def collect_labels(
    policy: str,
    execution: str,
    suite: str,
    tasks: list[int],
    trials: int,
    out: str | Path,
    delay: int = 4,
    horizon: int = 48,
    forks_per_episode: int = 6,
    first_trial: int = ROUTER_FIRST_TRIAL,
    seed: int = DEFAULT_SEED,
    success_hold: int = 1,
    workers: int = 1,
    max_steps: int | None = None,
    jerk_margin: float = 0.0,
    log=print,
) -> Path:
    """Label ``trials`` sampled scenes per task (module docstring); returns the label folder. ``max_steps``
    caps every episode below the suite's cap (a quick look); ``jerk_margin`` is that of
    :func:`eval.forks.release_wins` (both are part of the label set's settings)."""
    from eval.policy_specs import load_policy
    from eval.pool import imap_unordered
    from wam.core.checkpoint_folder import model_fingerprint
    from wam.core.continuation_labels import FORMAT, SHARDS, open_for_writing, shard_episode, shard_name
    from wam.core.execution import canonical_spec
    from wam.core.scene_provenance import Scenes

    if horizon < 1 or forks_per_episode < 1 or trials < 1 or delay < 1:
        raise ValueError("need horizon, forks_per_episode, trials and delay >= 1 (a boundary needs d >= 1)")
    out = Path(out)
    probe = load_policy(policy)
    meta = {
        "format": FORMAT,
        "fingerprint": model_fingerprint(policy),
        "policy": str(policy),
        "execution": canonical_spec(execution),
        "delay": int(delay),
        "horizon": int(horizon),
        "forks_per_episode": int(forks_per_episode),
        "behaviour": "retain",
        "criterion": CRITERION,
        "seed": int(seed),
        "success_hold": int(success_hold),
        "max_steps": max_steps,
        "jerk_margin": float(jerk_margin),
        "feature_dim": _feature_dim(probe, policy),
        "chunk_horizon": int(probe.horizon),
        "scenes": Scenes().to_json(),
    }
    del probe
    meta = open_for_writing(out, meta)
    items = [(t, i) for t in tasks for i in range(first_trial, first_trial + trials)]
    todo = [(t, i) for t, i in items if not (out / SHARDS / shard_name(suite, t, i)).is_file()]
    log(f"router labels: {len(items) - len(todo)} of {len(items)} episodes already in {out}")
    job = LabelJob(policy, meta["execution"], suite, delay, horizon, forks_per_episode, seed, success_hold,
                   int(meta["feature_dim"]), str(out), max_steps, float(jerk_margin))
    from wam.core.continuation_labels import LABELS_JSON
    from wam.core.fileio import write_json_atomic

    def record_scenes() -> None:  # every shard on disk, whoever wrote it (an interrupted run included)
        scenes = Scenes.from_json(meta["scenes"])
        for name in sorted(p.name for p in (out / SHARDS).glob("*.safetensors")):
            suite_name, task_id, trial_id = shard_episode(name)
            scenes.add(suite_name, task_id, "sampled", trial_id, seed)
        meta["scenes"] = scenes.to_json()
        write_json_atomic(out / LABELS_JSON, meta)

    record_scenes()
    for _, done in imap_unordered(todo, partial(_make_labeller, job), workers=workers):
        record_scenes()
        outcome = "success" if done["success"] else "failure"
        log(f"  task {done['task']} trial {done['trial']}: {done['forks']} of {done['boundaries']} "
            f"boundaries forked, {done['released']} RELEASE won (behaviour: {outcome})")
    return out


def _feature_dim(policy, where: str) -> int:
    dim = getattr(policy, "feature_dim", None)
    if not isinstance(dim, int) or dim < 1:
        raise TypeError(f"{where}: the policy declares no feature_dim (the size of its pooled encoding z_k)")
    return dim


def setup(p: argparse.ArgumentParser) -> None:
    from eval.suites import MAIN_SUITES

    p.add_argument("--policy", required=True, help="the base checkpoint (a flow policy with rng_state)")
    p.add_argument(
        "--execution", required=True, help="the base scheme with RETAIN's setting: rtc:... or legato:..."
    )
    p.add_argument("--delay", type=int, default=4, help="the fixed inference delay d (control steps)")
    p.add_argument("--suite", required=True, choices=list(MAIN_SUITES))
    p.add_argument("--tasks", nargs="+", type=int, default=None, help="task ids (default: all ten)")
    p.add_argument("--trials", type=int, default=4, help="sampled scenes per task")
    p.add_argument("--first-trial", type=int, default=ROUTER_FIRST_TRIAL,
                   help=f"first sampled-scene trial (default {ROUTER_FIRST_TRIAL}: no demonstration's)")
    p.add_argument("--horizon", type=int, default=48, help="steps each fork runs after its boundary")
    p.add_argument("--forks-per-episode", type=int, default=6, help="boundaries forked per episode")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--success-hold", type=int, default=1)
    p.add_argument("--max-steps", type=int, default=None, help="cap every episode (default: the suite's cap)")
    p.add_argument(
        "--jerk-margin", type=float, default=0.0,
        help="RELEASE wins a progress tie only with jerk lower by more than this fraction (default 0)",
    )
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", required=True, help="the label folder (a rerun resumes)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    tasks = args.tasks if args.tasks is not None else list(range(10))
    collect_labels(
        args.policy, args.execution, args.suite, tasks, args.trials, args.out, args.delay, args.horizon,
        args.forks_per_episode, args.first_trial, args.seed, args.success_hold, args.workers,
        max_steps=args.max_steps, jerk_margin=args.jerk_margin,
    )
    return 0
