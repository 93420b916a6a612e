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

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from state_policy_suite import (  # noqa: E402
    arm_row,
    dataset_episodes,
    loop_parser,
    open_summary,
    print_arm_table,
    train_arm,
    validate_arms,
)

ARMS = ("base", "mirror", "timescale", "both")
PARTS = {"base": (), "mirror": ("mirror",), "timescale": ("timescale",), "both": ("mirror", "timescale")}


def main(argv: list[str] | None = None) -> int:
    p = loop_parser(__doc__, "runs/augment_loop")
    p.add_argument("--data", default=None, help="the clean demonstrations (default: collect)")
    p.add_argument("--demos", type=int, default=10, help="clean demonstrations per task when collecting")
    p.add_argument("--time-scale", type=int, default=2, help="K of the time-scaled copy")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    p.add_argument("--base-checkpoints", nargs="+", default=None, help="base models, one per seed")
    args = p.parse_intermixed_args(argv)
    from data.augment import augment_dataset

    if args.base_checkpoints and len(args.base_checkpoints) != len(args.seeds):
        raise SystemExit(f"--base-checkpoints: one per seed ({len(args.seeds)}), "
                         f"got {len(args.base_checkpoints)}")
    root, summary, save = open_summary(args)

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
    parts = {arm: [demos, *(root / q for q in PARTS[arm])] for arm in args.arms}
    count = {q: dataset_episodes(q) for arm in args.arms for q in parts[arm]}
    for arm in args.arms:
        spec = ", ".join(f"{{path: {q}, weight: {count[q]}}}" for q in parts[arm])
        data_args = ["data.path=", f"data.mix=[{spec}]"] if PARTS[arm] else []
        train_arm(trained, save, args, root, arm, demos, {s: data_args for s in args.seeds})
    scores = summary.setdefault("validate", {})
    validate_arms(scores, save, args, root, trained)
    table = summary["table"] = {}
    for arm in args.arms:
        runs = [scores[f"{arm}/seed{s}"] for s in args.seeds]
        table[arm] = {"episodes": sum(count[q] for q in parts[arm]), **arm_row(runs)}
    save()
    print_arm_table(table, args.seeds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
