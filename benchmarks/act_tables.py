"""[ACTSmooth]'s comparison table in kind on LIBERO: ACT under four executions against ACTSmooth.

Cells (each one ``wam-eval`` run, resumable: a finished cell's ``metrics.json`` is read back, not re-run):
ACT under ``sync`` (whole chunks), ``sync_discard`` (latency matching), ``naive_async`` (async with latency
matching: the new chunk takes over at its arrival position) and ``temporal_ensemble``; ACTSmooth under
``prefix_async`` (threshold = D). Every cell runs the same suite, tasks and init states under the same fixed
delay ``--delay`` (control steps; the post's 0 / 100 / 200 ms injected delay are d = 0 / 2 / 4 at LIBERO's
20 Hz); at ``d = 0`` the async cells still re-plan from the chunk's tail (``naive_async`` every
``--execute`` steps, ACTSmooth when ``threshold`` actions are left).

Reported per cell: success, mean episode progress (the stage-latched score; the post's 0-2 pick + place
score is the two-stage case of it), U_a in the post's units (10^3 deg^2/s^4: rad^2/step^4 x (180/pi)^2 x
20^4 / 10^3) beside the project's rad^2/step^4, and jerk (m/s^3); the Markdown table goes to stdout and
``ROOT/table_d<d>.md``.

    python benchmarks/act_tables.py --act runs/act/libero_spatial/checkpoint-6000 \\
        --smooth runs/act/libero_spatial_smooth/checkpoint-6000 --suite libero_spatial --trials 20
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from eval.quality import UA_POST_UNITS


def cells(act: str, smooth: str, execute: int, delay: int) -> dict[str, tuple[str, str]]:
    """label -> (checkpoint, execution spec); at ``d = 0`` latency matching skips nothing, so ``sync_discard``
    is ``sync`` exactly (the same episodes) and is not run twice."""
    discard = {} if delay == 0 else {"ACT, sync discard": (act, "sync_discard")}
    return {
        "ACT, sync": (act, "sync"),
        **discard,
        "ACT, async discard": (act, f"naive_async:execute={execute}"),
        "ACT, temporal ensembling": (act, "temporal_ensemble"),
        "ACTSmooth, async prefix": (smooth, "prefix_async"),
    }


def run_cell(policy: str, execution: str, args, out: Path) -> dict:
    from eval.runner import EvalConfig, evaluate

    metrics = out / "metrics.json"
    if metrics.is_file():
        doc = json.loads(metrics.read_text())
        if doc.get("n_episodes") == len(args.tasks or range(10)) * args.trials:
            return doc
    config = EvalConfig(
        policy=policy,
        suites=(args.suite,),
        tasks=tuple(args.tasks) if args.tasks else None,
        trials=args.trials,
        workers=args.workers,
        out=str(out),
        execution=execution,
        delay=args.delay,
    )
    return evaluate(config, show_progress=False)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--act", required=True, help="vanilla ACT checkpoint")
    p.add_argument("--smooth", required=True, help="ACTSmooth checkpoint")
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--tasks", type=int, nargs="+", default=None)
    p.add_argument("--trials", type=int, default=20, help="fixed init states 0..N-1 per task")
    p.add_argument("--delay", type=int, default=0, help="fixed delay d (control steps)")
    p.add_argument("--execute", type=int, default=None, help="naive_async's s (default: C - D of the smooth)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--root", default="runs/act_tables")
    p.add_argument("--only", nargs="+", default=None, help="only the cells of these execution specs")
    args = p.parse_args()
    smooth_config = json.loads((Path(args.smooth) / "model_config.json").read_text())
    execute = args.execute or smooth_config["chunk"] - smooth_config["max_delay"]
    root = Path(args.root) / args.suite / f"d{args.delay}"
    rows = [
        "| method | success % | progress % | U_a (10³ deg²/s⁴) | U_a (1e-6 rad²/step⁴) | jerk (m/s³) | N |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, (policy, execution) in cells(args.act, args.smooth, execute, args.delay).items():
        if args.only and execution not in args.only:
            continue
        doc = run_cell(policy, execution, args, root / execution.replace(":", "_").replace("=", "-"))
        suite = doc["suites"][args.suite]
        q = suite["quality"]
        ua = q.get("accel_uniformity")
        ua_cells = ("–", "–") if ua is None else (f"{ua * UA_POST_UNITS:.1f}", f"{ua * 1e6:.2f}")
        jerk = "–" if q.get("jerk") is None else f"{q['jerk']:.1f}"
        rows.append(
            f"| {label} (`{execution}`) | {100 * suite['success_rate']:.1f} | "
            f"{100 * suite['overall_mean_progress']:.1f} | {ua_cells[0]} | {ua_cells[1]} | {jerk} | "
            f"{suite['n_episodes']} |"
        )
        print(rows[-1], flush=True)
    table = "\n".join(rows)
    (root / f"table_d{args.delay}.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
