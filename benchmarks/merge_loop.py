"""Model arithmetic against its alternatives ([Chi0] Fig. 2b, in kind) with the privileged-state flow policy.

Candidates are trained on disjoint subsets of the demonstrations and merged with every ``wam-merge`` method,
the weights chosen on the held-out DAgger recovery split or on held-out clean demonstrations (the in-domain
split); each merge is compared with the single best candidate and with one model trained on all the data.

Data, all on sampled scenes (never LIBERO's fixed init states, the test set):

- ``part{k}``: ``--demos`` clean oracle demonstrations per task split into ``--parts`` disjoint parts by scene
  seed (from ``1000``: the same episodes as ``benchmarks/dagger_loop.py``'s ``demos``), one candidate each;
- ``all``: every part (one dataset), trained once per seed (``--all-checkpoint`` reuses a model trained on
  the same episodes, e.g. ``dagger_loop.py``'s ``base``);
- ``recovery_split``: ``--held-recoveries`` heuristic-DAgger recoveries per task (seeds ``4000..``);
- ``in_domain``: ``--held-demos`` clean demonstrations per task (seeds ``1500..``).

Every model (candidates, merges, ``all``) is validated on the same sampled scenes (``--val-trials`` per task
from 5000): success and progress. Resumable; ``ROOT/<suite>/<tag>/summary.json`` after each piece.

    python benchmarks/merge_loop.py libero_spatial --demos 10 --parts 2 --seed 0
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from state_policy_suite import (  # noqa: E402
    VALIDATION_FIRST_TRIAL,
    evaluate,
    loop_parser,
    open_summary,
    train,
    train_command,
)

from data.features import FAILURE_TYPES  # noqa: E402

DEMO_SEED, IN_DOMAIN_SEED, HELD_SEED = 1000, 1500, 4000
METHODS = ("average", "inverse-loss", "greedy", "gradient")
SPLITS = ("recovery_split", "in_domain")


def gather(out: Path, suite: str, tasks, trials: range, workers: int, max_steps: int | None,
           failures: tuple[str, ...] = ("none",)) -> dict:
    """Oracle-labelled episodes on sampled scenes ``trials`` of every task (heuristic-DAgger recoveries with
    ``failures``, the failure types in turn)."""
    from data.collect import collect, expand_items
    from data.dagger import DaggerCollector
    from eval.suites import n_tasks

    items = []
    for t in tasks if tasks is not None else range(n_tasks(suite)):
        if failures == ("none",):
            items += expand_items([suite], [t], trials, init="sampled")
        else:
            per = range(trials.start, trials.start + math.ceil(len(trials) / len(failures)))
            items += expand_items([suite], [t], per, failures=failures, init="sampled")[: len(trials)]
    kwargs = {"collector": DaggerCollector} if failures != ("none",) else {}
    return collect(items, out, workers=workers, cameras=(), progress=False, only_success=True,
                   max_steps=max_steps, **kwargs)


def merge(checkpoints: list[str], out: Path, method: str, val_data: Path) -> dict:
    """One ``wam-merge`` run (its own process); returns its report."""
    if not (out / "merge_report.json").is_file():
        cmd = [sys.executable, "-m", "wam.merge.cli", "--checkpoints", *checkpoints, "--out", str(out),
               "--method", method, "--val-data", str(val_data), "--overwrite"]
        if rc := subprocess.run(cmd).returncode:
            raise SystemExit(f"wam-merge {method} on {val_data.name} failed with status {rc}")
    return json.loads((out / "merge_report.json").read_text())


def main(argv: list[str] | None = None) -> int:
    p = loop_parser(__doc__, "runs/merge_loop")
    p.add_argument("--demos", type=int, default=10, help="clean demonstrations per task, all parts together")
    p.add_argument("--parts", type=int, default=2, help="disjoint parts: one candidate each")
    p.add_argument("--held-recoveries", type=int, default=3, help="recoveries per task in the recovery split")
    p.add_argument("--held-demos", type=int, default=3, help="clean demonstrations per task, in-domain split")
    p.add_argument("--seed", type=int, default=0, help="training seed of every model")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--all-checkpoint", default=None, help="a model trained on every part's episodes")
    args = p.parse_intermixed_args(argv)
    if args.parts < 2 or args.demos < args.parts:
        raise SystemExit(f"--parts must be >= 2 and <= --demos, got {args.parts} parts of {args.demos}")
    root, summary, save = open_summary(args)

    per = args.demos // args.parts
    plan = {f"part{k}": (range(DEMO_SEED + k * per, DEMO_SEED + (k + 1) * per), ("none",))
            for k in range(args.parts)}
    plan["all"] = (range(DEMO_SEED, DEMO_SEED + per * args.parts), ("none",))
    plan["recovery_split"] = (range(HELD_SEED, HELD_SEED + args.held_recoveries), tuple(FAILURE_TYPES[1:]))
    plan["in_domain"] = (range(IN_DOMAIN_SEED, IN_DOMAIN_SEED + args.held_demos), ("none",))
    collected = summary.setdefault("collect", {})
    for name, (trials, failures) in plan.items():
        if name == "all" and args.all_checkpoint:
            continue
        if name not in collected:
            collected[name] = gather(root / name, args.suite, args.tasks, trials, args.workers,
                                     args.max_steps, failures)
            save()

    trained = summary.setdefault("train", {})
    models = [f"part{k}" for k in range(args.parts)] + ([] if args.all_checkpoint else ["all"])
    todo = {i: (root / "train" / m, train_command(args.suite, root / m, root / "train" / m, args.seed,
                                                  args.overrides))
            for i, m in enumerate(models) if m not in trained}
    for i, r in train(todo, args.train_jobs):
        trained[models[i]] = r
        save()
    if args.all_checkpoint:
        trained["all"] = {"checkpoint": args.all_checkpoint}
    candidates = [trained[f"part{k}"]["checkpoint"] for k in range(args.parts)]

    merged = summary.setdefault("merge", {})
    for split in SPLITS:
        for method in args.methods:
            key = f"{method}/{split}"
            if key not in merged and not (method == "average" and split != SPLITS[0]):  # average: no choice
                report = merge(candidates, root / "merged" / f"{method}_{split}", method, root / split)
                merged[key] = {"checkpoint": str(root / "merged" / f"{method}_{split}"),
                               "weights": report["weights"], "merged_loss": report.get("merged_loss"),
                               "candidate_losses": report.get("candidate_losses")}
                save()

    scores = summary.setdefault("validate", {})
    models = {**{m: trained[m]["checkpoint"] for m in [*(f"part{k}" for k in range(args.parts)), "all"]},
              **{k: v["checkpoint"] for k, v in merged.items()}}
    for name, ckpt in models.items():
        if name not in scores:
            scores[name] = evaluate(args.suite, args.tasks, ckpt, root / "eval" / name.replace("/", "_"),
                                    args.execution, args.val_trials, VALIDATION_FIRST_TRIAL, "sampled",
                                    args.workers)
            save()
    best = max((f"part{k}" for k in range(args.parts)), key=lambda m: scores[m]["success"])
    summary["best_candidate"] = best
    save()
    print(f"| model | weights | held-out loss | validation success | progress | (seed {args.seed}) |")
    print("|---|---|---|---|---|")
    for name, s in scores.items():
        info = merged.get(name, {})
        weights = " / ".join(f"{w:.2f}" for w in info.get("weights", [])) or "–"
        loss = f"{info['merged_loss']:.4f}" if info.get("merged_loss") is not None else "–"
        label = f"{name} (best candidate)" if name == best else name
        print(f"| {label} | {weights} | {loss} | {100 * s['success']:.1f} % | {100 * s['progress']:.1f} % |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
