"""``wam-eval watch RUN``: evaluate each checkpoint of a training run as soon as it is saved.

[WAM-AC]'s parallel validation GPU (Section 4): while seven GPUs train, the eighth polls ``RUN/`` for
new ``checkpoint-STEP/`` folders (complete by construction: the trainer renames a finished temp folder)
and runs the LIBERO evaluation on each, writing ``RUN/eval/checkpoint-STEP/metrics.json`` (the
runner's own resumable file). It stops once the checkpoint of the recipe's last step (``max_steps`` in
the checkpoint's ``config.json``) is evaluated, after ``--idle-timeout`` seconds without a new
checkpoint, or at once with ``--once``. Restarting it skips finished evaluations and resumes a
partial one. ``wam-eval curve RUN`` plots the results.

    CUDA_VISIBLE_DEVICES=7 wam-eval watch runs/libero/joint --every 10000 --trials 10 --workers 4
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

from eval.policy_specs import policy_identity
from wam.core import checkpoint_folder as checkpoint

EVAL_DIR = "eval"


def eval_dir(run: Path, step: int, ema: bool = False) -> Path:
    return run / EVAL_DIR / (checkpoint.checkpoint_name(step) + ("-ema" if ema else ""))


def is_complete(metrics_file: Path, expected: int, identity: dict | None = None) -> bool:
    """Whether ``metrics.json`` holds ``expected`` episodes without errors (of the policy ``identity``, when
    given: a checkpoint republished with other weights is not complete, and its evaluation is refused)."""
    if not metrics_file.is_file():
        return False
    try:
        doc = json.loads(metrics_file.read_text())
    except json.JSONDecodeError:
        return False
    same = identity is None or doc.get("config", {}).get("policy_identity") == identity
    return same and doc.get("n_episodes") == expected and not doc.get("n_errors")


def final_step(ckpt: Path) -> int | None:
    """``max_steps`` of the recipe a checkpoint was trained with (None if unreadable)."""
    try:
        return int(json.loads((ckpt / checkpoint.RECIPE).read_text())["max_steps"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def watch(
    run: str | Path,
    base,
    *,
    every: int = 0,
    ema: bool = False,
    once: bool = False,
    poll: float = 30.0,
    idle_timeout: float | None = None,
    evaluate: Callable | None = None,
    log: Callable[[str], None] = print,
) -> list[tuple[int, Path]]:
    """Evaluate every (``every``-th) checkpoint of ``run`` with ``base`` (an :class:`EvalConfig` whose
    ``policy`` and ``out`` are replaced per checkpoint). Returns ``(step, metrics.json)`` evaluated."""
    if evaluate is None:
        from eval.runner import evaluate
    run = Path(run)
    if not run.is_dir():
        raise FileNotFoundError(f"run folder not found: {run}")
    expected = len(dataclasses.replace(base, policy="zero").validated().episodes())
    done: list[tuple[int, Path]] = []
    last_new = time.monotonic()
    while True:
        finished = False
        for step, ckpt in checkpoint.list_checkpoints(run):
            if every and step % every:
                continue
            target = ckpt / checkpoint.EMA if ema else ckpt
            out = eval_dir(run, step, ema)
            metrics = out / "metrics.json"
            if final_step(ckpt) == step:
                finished = True
            if (step, metrics) in done:
                continue
            if not (target / checkpoint.MODEL_CONFIG).is_file():
                if not is_complete(metrics, expected):
                    missing = checkpoint.MODEL_CONFIG
                    log(f"wam-eval watch: {target} has no {missing} (pruned or no EMA), skipped")
                continue
            try:
                identity = policy_identity(str(target))
            except FileNotFoundError:  # rotated away while it was read
                continue
            if is_complete(metrics, expected, identity):
                continue
            log(f"wam-eval watch: evaluating {target} -> {out}")
            try:
                evaluate(dataclasses.replace(base, policy=str(target), out=str(out)))
            except FileNotFoundError as e:  # rotated away between listing and loading
                log(f"wam-eval watch: {target} vanished before it was loaded ({e}), skipped")
                continue
            done.append((step, metrics))
            last_new = time.monotonic()
        if once or finished:
            return done
        if idle_timeout is not None and time.monotonic() - last_new > idle_timeout:
            log(f"wam-eval watch: no new checkpoint in {idle_timeout:.0f} s, stopping")
            return done
        time.sleep(poll)


def setup(p: argparse.ArgumentParser) -> None:
    """``wam-eval watch`` arguments (the ``wam-eval`` plug-in protocol: see :data:`eval.cli.COMMANDS`)."""
    from eval.libero_env import DEFAULT_SEED
    from eval.progress import APPROACH_DIST, PLACE_DIST
    from eval.suites import MAIN_SUITES

    p.add_argument("run", help="training output_dir holding checkpoint-STEP/ folders")
    p.add_argument("--every", type=int, default=0, help="only steps divisible by this (0: every checkpoint)")
    p.add_argument("--ema", action="store_true", help="evaluate checkpoint-STEP/ema instead")
    p.add_argument("--once", action="store_true", help="evaluate what is there now, then exit")
    p.add_argument("--poll", type=float, default=30.0, help="seconds between looks for new checkpoints")
    p.add_argument("--idle-timeout", type=float, default=None, help="stop after this long without one (s)")
    p.add_argument("--suites", nargs="+", default=list(MAIN_SUITES), help="default: the four main suites")
    p.add_argument("--tasks", nargs="+", type=int, default=None, help="task ids (default: all)")
    p.add_argument("--trials", type=int, default=10, help="trials per task; trial i uses init state i")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--workers", type=int, default=1, help="episode worker processes")
    p.add_argument("--video", action="store_true", help="one MP4 per episode (videos/)")
    p.add_argument("--execution", default=None,
                   help="execution policy (default: the checkpoint recipe's execution, else sync)")
    p.add_argument("--approach-dist", type=float, default=APPROACH_DIST, help="d_app of the progress metric")
    p.add_argument("--place-dist", type=float, default=PLACE_DIST, help="d_tgt of the progress metric")
    p.add_argument("--image-size", nargs=2, type=int, default=None, metavar=("H", "W"), help="per camera")
    p.add_argument("--max-steps", type=int, default=None, help="override the suites' step caps (smoke tests)")
    from eval.cli import add_backend_args

    add_backend_args(p)
    p.set_defaults(func=watch_command)


def watch_command(args: argparse.Namespace) -> int:
    from eval.runner import EvalConfig

    base = EvalConfig(
        policy="zero", suites=tuple(args.suites), tasks=tuple(args.tasks) if args.tasks is not None else None,
        trials=args.trials, seed=args.seed, workers=args.workers, video=args.video, execution=args.execution,
        approach_dist=args.approach_dist, place_dist=args.place_dist,
        image_size=tuple(args.image_size) if args.image_size else None, max_steps=args.max_steps,
        backend=args.backend, address=args.address, worker_gpus=args.worker_gpus,
    )
    done = watch(args.run, base, every=args.every, ema=args.ema, once=args.once, poll=args.poll,
                 idle_timeout=args.idle_timeout)
    print(f"wam-eval watch: evaluated {len(done)} checkpoint(s); plot them with: wam-eval curve {args.run}")
    return 0
