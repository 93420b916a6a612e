"""Interim demo: evaluate the scripted oracle and the zero policy on a couple of LIBERO episodes.

One function per stage so that later stages (collect -> train -> evaluate) slot in:
``evaluate_policies`` runs ``wam-eval`` for each policy, ``report`` prints Tables 1-3 side by side.
Outputs go to ``demo_out/`` (git-ignored). Takes ~1-2 minutes on 2 CPU cores.
"""

from __future__ import annotations

import sys
from pathlib import Path

OUT = Path("demo_out")
SUITES = ("libero_spatial", "libero_object")
TASKS = (0,)
TRIALS = 2


def evaluate_policies(policies: tuple[str, ...] = ("oracle", "zero")) -> list[Path]:
    """Run each policy on SUITES x TASKS x TRIALS episodes; returns the run folders (resumable)."""
    from eval.runner import EvalConfig, evaluate

    runs = []
    for policy in policies:
        out = OUT / "eval" / policy
        print(f"== evaluating {policy} -> {out}", flush=True)
        evaluate(EvalConfig(policy=policy, suites=SUITES, tasks=TASKS, trials=TRIALS, out=str(out)))
        runs.append(out)
    return runs


def report(runs: list[Path]) -> None:
    """Print Tables 1-3 with one row per run and write the bar charts next to the first run."""
    from eval.report import format_tables, load_runs, write_plots

    loaded = load_runs([str(r) for r in runs])
    print(format_tables(loaded, per_task=True))
    for path in write_plots(loaded, out_dir=OUT / "eval"):
        print(f"wrote {path}")


def main() -> int:
    runs = evaluate_policies()
    report(runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
