"""Mirroring and time scaling as augmentations ([Chi0] Section III-A) with the privileged-state flow policy.

One set of clean demonstrations (``--data``, e.g. ``benchmarks/dagger_loop.py``'s ``demos``, or ``--demos``
per task collected on sampled scenes from seed 1000) and its augmented copies (``wam-data augment``):
``mirror`` (the scene reflected through the robot's x–z plane, instruction words swapped) and ``timescale``
(``--time-scale`` K, partial frame skipping outside the contact phases). Arms, each trained per ``--seeds``
with the suite's recipe (plus any overrides) on a mixture weighted by episode count, validated on sampled
scenes (``--val-trials`` per task from 5000): ``base`` (the demonstrations), ``mirror`` (+ mirrored),
``timescale`` (+ time-scaled), ``both`` (+ both). ``--base-checkpoints`` reuses base models trained on the
same data (one per seed). Per arm: success, progress and completion steps. Resumable;
``ROOT/<suite>/<tag>/summary.json`` after each piece.

    python benchmarks/augment_loop.py libero_spatial --data runs/dagger_loop/libero_spatial/d10/demos \\
        --seeds 0 1 --base-checkpoints runs/dagger_loop/libero_spatial/d10/base/seed{0,1}/checkpoint-6000
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from state_policy_suite import (  # noqa: E402
    VALIDATION_FIRST_TRIAL,
    arm_row,
    episode_quality,
    evaluate,
    print_arm_table,
    train,
    train_command,
)

ARMS = ("base", "mirror", "timescale", "both")
PARTS = {"base": (), "mirror": ("mirror",), "timescale": ("timescale",), "both": ("mirror", "timescale")}


def episodes(path: Path) -> int:
    return int(json.loads((path / "meta" / "info.json").read_text())["total_episodes"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("suite")
    p.add_argument("--tasks", type=int, nargs="+", default=None, help="task ids (default: all)")
    p.add_argument("--root", default="runs/augment_loop")
    p.add_argument("--tag", default="loop")
    p.add_argument("--data", default=None, help="the clean demonstrations (default: collect)")
    p.add_argument("--demos", type=int, default=10, help="clean demonstrations per task when collecting")
    p.add_argument("--time-scale", type=int, default=2, help="K of the time-scaled copy")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    p.add_argument("--base-checkpoints", nargs="+", default=None, help="base models, one per seed")
    p.add_argument("--execution", default="sync:4")
    p.add_argument("--val-trials", type=int, default=10)
    p.add_argument("--max-steps", type=int, default=None, help="episode cap of every rollout (smoke runs)")
    p.add_argument("--train-jobs", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("overrides", nargs="*", help="recipe overrides key=value")
    args = p.parse_intermixed_args(argv)
    from data.augment import augment_dataset
    from wam.core.fileio import write_json_atomic

    if args.base_checkpoints and len(args.base_checkpoints) != len(args.seeds):
        raise SystemExit(f"--base-checkpoints: one per seed ({len(args.seeds)}), "
                         f"got {len(args.base_checkpoints)}")
    root = Path(args.root) / args.suite / args.tag
    root.mkdir(parents=True, exist_ok=True)
    path = root / "summary.json"
    summary = json.loads(path.read_text()) if path.is_file() else {}
    summary.setdefault("args", {k: v for k, v in vars(args).items() if k != "overrides"})
    summary.setdefault("overrides", args.overrides)

    def save() -> None:
        write_json_atomic(path, summary)

    made = summary.setdefault("data", {})
    demos = Path(args.data) if args.data else root / "demos"
    if not args.data and "demos" not in made:
        from data.collect import collect, expand_items

        items = expand_items([args.suite], args.tasks, range(1000, 1000 + args.demos), init="sampled")
        made["demos"] = collect(items, demos, workers=args.workers, cameras=(), progress=False,
                                only_success=True, max_steps=args.max_steps)
        save()
    copies = {"mirror": {"mirror": True}, "timescale": {"time_scale": args.time_scale}}
    for name, how in copies.items():
        if name not in made and any(name in PARTS[a] for a in args.arms):
            report = augment_dataset(demos, root / name, progress=False, **how)
            made[name] = {**{k: v for k, v in report.items() if k != "episodes"},
                          "episodes": len(report["episodes"])}
            save()

    trained = summary.setdefault("train", {})
    if args.base_checkpoints:
        for s, ckpt in zip(args.seeds, args.base_checkpoints, strict=True):
            trained.setdefault(f"base/seed{s}", {"checkpoint": ckpt, "reused": True})
    for arm in args.arms:
        parts = [demos, *(root / q for q in PARTS[arm])]
        spec = ", ".join(f"{{path: {q}, weight: {episodes(q)}}}" for q in parts)
        data_args = ["data.path=", f"data.mix=[{spec}]"] if PARTS[arm] else []
        todo = {s: (root / arm / f"seed{s}",
                    train_command(args.suite, demos, root / arm / f"seed{s}", s,
                                  [*data_args, *args.overrides]))
                for s in args.seeds if f"{arm}/seed{s}" not in trained}
        for s, r in train(todo, args.train_jobs):
            trained[f"{arm}/seed{s}"] = r
            save()

    scores = summary.setdefault("validate", {})
    for arm in args.arms:
        for s in args.seeds:
            key = f"{arm}/seed{s}"
            if key not in scores:
                out = root / "eval" / f"{arm}_seed{s}"
                scores[key] = evaluate(args.suite, args.tasks, trained[key]["checkpoint"], out,
                                       args.execution, args.val_trials, VALIDATION_FIRST_TRIAL, "sampled",
                                       args.workers)
                scores[key] |= episode_quality(out, args.suite)
                save()
    table = summary["table"] = {}
    for arm in args.arms:
        runs = [scores[f"{arm}/seed{s}"] for s in args.seeds]
        table[arm] = {"episodes": sum(episodes(q) for q in [demos, *(root / q for q in PARTS[arm])]),
                      **arm_row(runs)}
    save()
    print_arm_table(table, args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
