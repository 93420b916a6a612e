"""Seconds per episode of each suite through the runner without rendering: the unit that sizes the studies
of ``eval.studies`` (``SECONDS_PER_EPISODE`` there; the plan in its docstring).

    nice -n 10 .venv/bin/python benchmarks/study_cost.py --out benchmarks/study_cost.json

For each suite, ``evaluate()`` (one in-process worker: env builds, resets, settle steps, the tracker,
the latency loop and the quality recording included) runs ``--tasks`` x ``--trials`` (a study cell's
shape: one env build per task) with the oracle-chunk
toy policy (``eval.toy_flow:oracle_chunks``, renders nothing, a Gaussian flow query of negligible cost)
under ``naive_async`` at ``d = 2``. Reported: CPU seconds of this process per episode and per executed
step, mean steps per episode, success. CPU time is what one worker needs on an idle core; on the shared
machine wall time is longer by the load. A learned privileged-state policy adds its own query cost per
query (``benchmarks/execution_overhead.py`` times an MLP of that size).
"""

from __future__ import annotations

import argparse
import tempfile
import time

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suites", nargs="+", default=list(SUITES))
    ap.add_argument("--tasks", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--policy", default="eval.toy_flow:oracle_chunks?H=16")
    ap.add_argument("--execution", default="naive_async:execute=4")
    ap.add_argument("--delay", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from eval.runner import EvalConfig, evaluate

    rows = []
    print("| suite | episodes | CPU s / episode | CPU ms / step | steps / episode | success |")
    print("|---|---|---|---|---|---|")
    for suite in args.suites:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = EvalConfig(
                policy=args.policy,
                suites=(suite,),
                tasks=tuple(args.tasks),
                trials=args.trials,
                out=tmp,
                execution=args.execution,
                delay=args.delay,
            )
            t0 = time.process_time()
            doc = evaluate(cfg, show_progress=False)
            cpu = time.process_time() - t0
        eps = [e for t in doc["suites"][suite]["tasks"].values() for e in t["episodes"]]
        steps = sum(e["steps"] for e in eps)
        row = {
            "suite": suite,
            "episodes": len(eps),
            "cpu_s_per_episode": cpu / len(eps),
            "cpu_ms_per_step": 1e3 * cpu / steps,
            "steps_per_episode": steps / len(eps),
            "success": sum(e["success"] for e in eps) / len(eps),
        }
        rows.append(row)
        print(
            f"| {suite} | {len(eps)} | {row['cpu_s_per_episode']:.2f} | {row['cpu_ms_per_step']:.1f} | "
            f"{row['steps_per_episode']:.0f} | {100 * row['success']:.0f} % |",
            flush=True,
        )
    if args.out:
        from wam.core.fileio import write_json_atomic

        write_json_atomic(args.out, {"args": vars(args), "rows": rows})


if __name__ == "__main__":
    main()
