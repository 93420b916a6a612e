"""One table of continuation schemes on one suite: cells are checkpoints under an execution policy and delay.

Cells are ``LABEL=CHECKPOINT@EXECUTION`` (one ``wam-eval`` run each, in ``ROOT/<suite>/d<d>/<label>/``,
resumable: a rerun skips finished episodes), every one run at each ``--delays`` value on the same tasks and
LIBERO init states (the table goes to ``ROOT/<suite>/table_d<delays>.md``); a cell whose execution does not
fit a delay (e.g. ``rtc_trained`` beyond its trained D, ``s < d``) is reported as left out with the
validation error. Reported per cell and delay: success, mean
episode progress, jerk (m/s^3), U_a in [ACTSmooth]'s 10^3 deg^2/s^4, trajectory efficiency against the
oracle's path (:mod:`eval.efficiency_reference`) and the median inference time per call.

    python benchmarks/continuation_table.py --suite libero_spatial --trials 10 --delays 0 2 4 8 \\
        --cell "base, naive async=runs/state/libero_spatial_base/checkpoint-6000@naive_async:execute=8" \\
        --cell "trained RTC=runs/state/libero_spatial_rtc/checkpoint-6000@rtc_trained:execute=8"

``{s}`` in an execution spec is replaced by ``max(d, --execute)`` (the actions run per query at that delay).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from wam.core.execution import ExecutionConfigError


def parse_cell(text: str) -> tuple[str, str, str]:
    """``LABEL=CHECKPOINT@EXECUTION`` -> ``(label, checkpoint, execution)``."""
    label, eq, rest = text.partition("=")
    policy, at, execution = rest.rpartition("@")
    if not eq or not at or not label.strip() or not policy or not execution:
        raise SystemExit(f"--cell {text!r}: expected LABEL=CHECKPOINT@EXECUTION")
    return label.strip(), policy, execution


def run_cell(policy: str, execution: str, delay: int, args, out: Path) -> dict:
    from eval.runner import EvalConfig, evaluate

    config = EvalConfig(
        policy=policy,
        suites=(args.suite,),
        tasks=tuple(args.tasks) if args.tasks else None,
        trials=args.trials,
        workers=args.workers,
        out=str(out),
        execution=execution,
        delay=delay,
    )
    return evaluate(config, show_progress=False)


def row(label: str, execution: str, delay: int, doc: dict, suite: str) -> str:
    s = doc["suites"][suite]
    q = s["quality"]

    def fmt(key: str, pattern: str) -> str:
        return "–" if q.get(key) is None else pattern.format(q[key])

    infer = [
        e["latency"]["infer_ms_p50"] for t in s["tasks"].values() for e in t["episodes"] if e.get("latency")
    ]
    infer_ms = f"{sorted(infer)[len(infer) // 2]:.1f}" if infer else "–"
    return (
        f"| {label} | `{execution}` | {delay} | {100 * s['success_rate']:.1f} | "
        f"{100 * s['overall_mean_progress']:.1f} | {fmt('jerk', '{:.1f}')} | "
        f"{fmt('accel_uniformity_deg', '{:.1f}')} | {fmt('path_efficiency', '{:.3f}')} | {infer_ms} "
        f"| {s['n_episodes']} |"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cell", action="append", required=True, help="LABEL=CHECKPOINT@EXECUTION")
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--tasks", type=int, nargs="+", default=None)
    p.add_argument("--trials", type=int, default=10, help="fixed init states 0..N-1 per task")
    p.add_argument("--delays", type=int, nargs="+", default=[0, 2, 4])
    p.add_argument("--execute", type=int, default=4, help="s0: {s} = max(d, s0)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--root", default="runs/continuation_table")
    args = p.parse_args()
    cells = [parse_cell(c) for c in args.cell]
    rows = [
        "| scheme | execution | d | success % | progress % | jerk (m/s³) | U_a (10³ deg²/s⁴) | traj. eff "
        "(oracle 1) | infer ms (p50) | N |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    left_out = []
    for delay in args.delays:
        for label, policy, template in cells:
            execution = template.replace("{s}", str(max(delay, args.execute)))
            out = Path(args.root) / args.suite / f"d{delay}" / re.sub(r"[^A-Za-z0-9_.-]+", "_", label)
            try:
                doc = run_cell(policy, execution, delay, args, out)
            except ExecutionConfigError as e:
                left_out.append(f"- {label} at d = {delay}: {e}")
                print(left_out[-1], flush=True)
                continue
            rows.append(row(label, execution, delay, doc, args.suite))
            print(rows[-1], flush=True)
    table = "\n".join(rows + ([""] + left_out if left_out else []))
    root = Path(args.root) / args.suite
    root.mkdir(parents=True, exist_ok=True)
    name = "d" + "-".join(str(d) for d in args.delays)
    (root / f"table_{name}.md").write_text(table + "\n")
    (root / f"cells_{name}.json").write_text(json.dumps({"cells": cells, "delays": args.delays}, indent=1))
    print(table)


if __name__ == "__main__":
    main()
