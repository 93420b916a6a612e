"""The privileged-state flow policy on one LIBERO suite, measured with a validation split and several seeds.

Stages, each resumable (a rerun skips every finished piece; outputs under ``ROOT/<suite>/``, the summary in
``summary.json`` written after each piece):

1. ``collect``: scripted-oracle demonstrations on sampled scenes, ``--episodes`` per task clean (scene seeds
   ``1000..``) and ``--dart-episodes`` per task with DART noise ``--action-noise`` (seeds ``2000..``);
2. ``train``: ``wam-train recipes/state/<suite>.yaml seed=S`` for every ``--seeds`` S (wall and CPU time);
3. ``validate``: every seed's checkpoint under every ``--executions`` setting on sampled validation scenes
   (``--init sampled``, trials ``--val-first-trial..``, disjoint from every demonstration's seeds);
4. ``choose``: the execution setting with the best validation success averaged over seeds (ties: the
   first listed) -- the only selection made, and made on validation scenes;
5. ``test``: every seed's checkpoint, once, with the chosen setting, on the fixed init states
   ``0..trials-1`` (``--trials``, 50: all of them, the test set).

It prints, and writes to the summary, the per-task table (mean and standard deviation over seeds, validation
and test side by side), training time and episodes per hour.

    python benchmarks/state_policy_suite.py libero_10 --seeds 0 1 2 --executions sync:1 sync:4
    python benchmarks/state_policy_suite.py libero_10 --seeds 0 --executions sync:1 model.goal_progress=true
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLEAN_FIRST_SEED, DART_FIRST_SEED = 1000, 2000
VALIDATION_FIRST_TRIAL = 5000  # sampled-scene seeds far from the demonstrations' 1000.. and 2000..


def collect(
    suite: str, tasks: list[int] | None, out: Path, episodes: int, first_seed: int, noise: float, workers: int
) -> dict:
    from data.collect import collect as run
    from data.collect import expand_items

    t0 = time.perf_counter()
    summary = run(
        expand_items([suite], tasks, range(first_seed, first_seed + episodes), init="sampled"),
        out,
        workers=workers,
        cameras=(),
        only_success=True,
        action_noise=noise,
    )
    # requested / written / failed: the oracle's own success on these scenes is 1 - failed / attempted
    return {**summary, "wall_s": time.perf_counter() - t0, "noise": noise}


def train_command(suite: str, data: Path, run: Path, seed: int, overrides: list[str]) -> list[str]:
    """The ``wam-train`` command line of one seed's run (resumes a run already started)."""
    recipe = ROOT / "recipes" / "state" / f"{suite}.yaml"
    return [
        sys.executable,
        "-m",
        "wam.training.cli",
        str(recipe),
        f"data.path={data}",
        f"output_dir={run}",
        f"seed={seed}",
        "resume_from=auto",
        *overrides,
    ]


def train(runs: dict[int, tuple[Path, list[str]]], jobs: int) -> Iterator[tuple[int, dict]]:
    """Train each seed (its run folder and command), ``jobs`` at a time, each in its own process; yields per
    finished seed its wall and CPU time (that process's own, from ``wait4``) and its last checkpoint."""
    from wam.core.checkpoint_folder import latest_checkpoint

    pending, running = list(runs.items()), {}
    while pending or running:
        while pending and len(running) < jobs:
            seed, (run, cmd) = pending.pop(0)
            running[subprocess.Popen(cmd).pid] = (seed, run, time.perf_counter())
        pid, status, usage = os.wait4(-1, 0)
        if pid not in running:
            continue
        seed, run, t0 = running.pop(pid)
        if rc := os.waitstatus_to_exitcode(status):
            raise SystemExit(f"wam-train of seed {seed} failed with status {rc}")
        wall_s, cpu_s = time.perf_counter() - t0, usage.ru_utime + usage.ru_stime
        yield seed, {"wall_s": wall_s, "cpu_s": cpu_s, "checkpoint": str(latest_checkpoint(run))}


def evaluate(
    suite: str,
    tasks: list[int] | None,
    checkpoint: str,
    out: Path,
    execution: str,
    trials: int,
    first_trial: int,
    init: str,
    workers: int,
) -> dict:
    """One ``wam-eval`` run; returns the per-task success rates, the mean and the wall time."""
    from eval.runner import EvalConfig
    from eval.runner import evaluate as run

    t0 = time.perf_counter()
    doc = run(
        EvalConfig(
            policy=checkpoint,
            suites=(suite,),
            tasks=tuple(tasks) if tasks else None,
            trials=trials,
            first_trial=first_trial,
            init=init,
            workers=workers,
            out=str(out),
            execution=execution,
        )
    )
    s = doc["suites"][suite]
    return {
        "wall_s": time.perf_counter() - t0,
        "episodes": s["n_episodes"],
        "success": s["success_rate"],
        "progress": s.get("overall_mean_progress"),
        "per_task": {k: t["success_rate"] for k, t in s["tasks"].items()},
    }


def dataset_episodes(path: Path) -> int:
    """How many episodes the dataset at ``path`` holds (its ``meta/info.json``)."""
    return int(json.loads((path / "meta" / "info.json").read_text())["total_episodes"])


def loop_parser(doc: str, root: str) -> argparse.ArgumentParser:
    """The arguments every χ0 experiment loop takes: the suite and its tasks, the output folder
    (``--root``/<suite>/``--tag``), validation (``--execution``, ``--val-trials``), ``--max-steps``,
    ``--train-jobs``, ``--workers`` and trailing recipe overrides; each loop adds its own."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("suite")
    p.add_argument("--tasks", type=int, nargs="+", default=None, help="task ids (default: all)")
    p.add_argument("--root", default=root)
    p.add_argument("--tag", default="loop")
    p.add_argument("--execution", default="sync:4", help="the policies' execution when validated")
    p.add_argument("--val-trials", type=int, default=10, help="sampled validation scenes per task")
    p.add_argument("--max-steps", type=int, default=None, help="episode cap of every rollout (smoke runs)")
    p.add_argument("--train-jobs", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("overrides", nargs="*", help="recipe overrides key=value")
    return p


def open_summary(args: argparse.Namespace) -> tuple[Path, dict, Callable[[], None]]:
    """The loop's folder ``ROOT/<suite>/<tag>`` (made), its ``summary.json`` as left by an earlier run (or
    new, with the arguments and overrides recorded) and the function that writes it atomically."""
    from wam.core.fileio import write_json_atomic

    root = Path(args.root) / args.suite / args.tag
    root.mkdir(parents=True, exist_ok=True)
    path = root / "summary.json"
    summary = json.loads(path.read_text()) if path.is_file() else {}
    summary.setdefault("args", {k: v for k, v in vars(args).items() if k != "overrides"})
    summary.setdefault("overrides", args.overrides)
    return root, summary, lambda: write_json_atomic(path, summary)


def train_arm(
    trained: dict, save: Callable[[], None], args: argparse.Namespace, root: Path, arm: str, data: Path,
    extra: Mapping[int, list[str]],
) -> None:
    """Train ``arm`` for every ``args.seeds`` seed not yet in ``trained`` (run ``ROOT/<arm>/seed<s>``, the
    suite's recipe on ``data`` with ``extra[s]`` and the loop's overrides), recording each as it ends."""
    todo = {s: (root / arm / f"seed{s}",
                train_command(args.suite, data, root / arm / f"seed{s}", s, [*extra[s], *args.overrides]))
            for s in args.seeds if f"{arm}/seed{s}" not in trained}
    for s, r in train(todo, args.train_jobs):
        trained[f"{arm}/seed{s}"] = r
        save()


def validate_arms(
    scores: dict, save: Callable[[], None], args: argparse.Namespace, root: Path, trained: dict,
) -> None:
    """Validate every ``args.arms`` × ``args.seeds`` checkpoint not yet in ``scores`` on the sampled
    validation scenes (``ROOT/eval/<arm>_seed<s>``): success, progress, completion steps and retries."""
    for arm in args.arms:
        for s in args.seeds:
            key = f"{arm}/seed{s}"
            out = root / "eval" / f"{arm}_seed{s}"
            if key not in scores:
                scores[key] = evaluate(args.suite, args.tasks, trained[key]["checkpoint"], out,
                                       args.execution, args.val_trials, VALIDATION_FIRST_TRIAL, "sampled",
                                       args.workers)
            if "retries" not in scores[key]:  # also a summary written before these columns existed
                scores[key] |= episode_quality(out, args.suite)
                save()


def episode_quality(out: Path, suite: str) -> dict:
    """Completion steps (successful episodes), retries per episode and the share of episodes with a retry
    of one evaluation run, from its ``metrics.json``."""
    s = json.loads((out / "metrics.json").read_text())["suites"][suite]
    return {"completion_steps": s["quality"]["completion_steps"], "retries": s["retries"]["mean"],
            "retry_rate": s["retries"]["episode_rate"]}


ARM_COLUMNS = ("success", "progress", "completion_steps", "retries", "retry_rate")


def arm_row(runs: list[dict], keys: tuple[str, ...] = ARM_COLUMNS) -> dict:
    """Mean and sample standard deviation over seeds (``k`` and ``k_sd``) of each key of the runs (``None``
    values left out; the mean ``None`` when none is left), and ``per_seed_success``."""
    row: dict = {}
    for k in keys:
        vals = [r[k] for r in runs if r.get(k) is not None]
        row[k] = float(np.mean(vals)) if vals else None
        row[f"{k}_sd"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
    row["per_seed_success"] = [r["success"] for r in runs]
    return row


def arm_cell(row: dict, k: str, scale: float = 1.0, fmt: str = "{:.1f}", unit: str = "") -> str:
    """``mean ± sd`` of one column of :func:`arm_row`, scaled, with its unit (``–`` where it has no value)."""
    if row[k] is None:
        return "–"
    return f"{fmt.format(scale * row[k])} ± {fmt.format(scale * row[k + '_sd'])}{unit}"


def print_arm_table(table: dict[str, dict], seeds: list[int], columns: tuple[str, ...] = ARM_COLUMNS) -> None:
    """The arms' table in Markdown: training episodes, then each column as mean ± sd over ``seeds``."""
    heads = {"success": ("success", 100, "{:.1f}", " %"), "progress": ("progress", 100, "{:.1f}", " %"),
             "completion_steps": ("completion (steps)", 1, "{:.1f}", ""),
             "retries": ("retries / ep", 1, "{:.2f}", ""),
             "retry_rate": ("episodes with a retry", 100, "{:.1f}", " %")}
    print(f"mean ± sd over seeds {seeds}\n")
    print("| arm | training episodes | " + " | ".join(heads[c][0] for c in columns) + " |")
    print("|---" * (len(columns) + 2) + "|")
    for arm, r in table.items():
        cells = [arm_cell(r, c, *heads[c][1:]) for c in columns]
        print(f"| {arm} | {r['episodes']} | " + " | ".join(cells) + " |")


def mean_sd(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value)."""
    a = np.asarray(values, float)
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0


def table(runs: list[dict]) -> dict[str, tuple[float, float]]:
    """Per task and ``mean``: (mean, sd) over seeds of the success rate."""
    tasks = sorted(runs[0]["per_task"], key=int)
    out = {k: mean_sd([r["per_task"][k] for r in runs]) for k in tasks}
    out["mean"] = mean_sd([r["success"] for r in runs])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("suite")
    p.add_argument("--tasks", type=int, nargs="+", default=None, help="task ids (default: all)")
    p.add_argument("--root", default="runs/state_suite", help="output folder (resumable)")
    p.add_argument("--tag", default="", help="name of this configuration (default: from the overrides)")
    p.add_argument("--data", default=None, help="use this dataset instead of collecting one")
    p.add_argument("--episodes", type=int, default=50, help="clean demonstrations per task")
    p.add_argument("--dart-episodes", type=int, default=50, help="DART demonstrations per task")
    p.add_argument("--action-noise", type=float, default=0.3, help="DART noise sigma")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds")
    p.add_argument(
        "--executions", nargs="+", default=["sync:1", "sync:4"], help="candidates, chosen on validation"
    )
    p.add_argument("--val-trials", type=int, default=10, help="validation scenes per task")
    p.add_argument("--val-first-trial", type=int, default=VALIDATION_FIRST_TRIAL)
    p.add_argument("--trials", type=int, default=50, help="fixed init states per task (the test set)")
    p.add_argument("--skip-test", action="store_true", help="stop after the choice (lever studies)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--train-jobs", type=int, default=1, help="seeds trained at once, one process each")
    p.add_argument("overrides", nargs="*", help="recipe overrides key=value")
    args = p.parse_intermixed_args(argv)
    from wam.core.fileio import write_json_atomic

    suite_root = Path(args.root) / args.suite
    data = Path(args.data) if args.data else suite_root / "data"
    tag = args.tag or ("_".join(o.replace("=", "-").replace(".", "-") for o in args.overrides) or "recipe")
    root = suite_root / tag
    root.mkdir(parents=True, exist_ok=True)
    summary_path = root / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    summary.setdefault("overrides", args.overrides)

    def save() -> None:
        write_json_atomic(summary_path, summary)

    if not args.data:
        for name, n, first, noise in (
            ("clean", args.episodes, CLEAN_FIRST_SEED, 0.0),
            ("dart", args.dart_episodes, DART_FIRST_SEED, args.action_noise),
        ):
            key = f"collect_{name}"
            if n and key not in summary:
                summary[key] = collect(args.suite, args.tasks, data, n, first, noise, args.workers)
                save()
    trained = summary.setdefault("train", {})
    todo = {
        s: (root / f"seed{s}", train_command(args.suite, data, root / f"seed{s}", s, args.overrides))
        for s in args.seeds
        if str(s) not in trained
    }
    for s, r in train(todo, args.train_jobs):
        trained[str(s)] = r
        save()
    val, test = summary.setdefault("validate", {}), summary.setdefault("test", {})
    splits = {  # split -> (its results, init, first trial, trials)
        "val": (val, "sampled", args.val_first_trial, args.val_trials),
        "test": (test, "fixed", 0, args.trials),
    }

    def scored(split: str, ex: str, seed: int) -> None:
        """Evaluate seed ``seed``'s checkpoint under ``ex`` on ``split``'s scenes unless recorded already
        for the same scenes."""
        results, init, first, trials = splits[split]
        key, scenes = f"{ex}/seed{seed}", [init, first, trials]
        if results.get(key, {}).get("scenes") == scenes:
            return
        out = root / "eval" / f"{split}_{ex.replace(':', '-')}_seed{seed}"
        checkpoint = trained[str(seed)]["checkpoint"]
        r = evaluate(args.suite, args.tasks, checkpoint, out, ex, trials, first, init, args.workers)
        results[key] = {**r, "scenes": scenes}
        save()

    for ex in args.executions:
        for s in args.seeds:
            scored("val", ex, s)
    scores = {ex: mean_sd([val[f"{ex}/seed{s}"]["success"] for s in args.seeds])[0] for ex in args.executions}
    chosen = max(args.executions, key=lambda ex: (scores[ex], -args.executions.index(ex)))
    summary["choice"] = {"execution": chosen, "validation_success": scores}
    save()
    if not args.skip_test:
        for s in args.seeds:
            scored("test", chosen, s)
    val_table = table([val[f"{chosen}/seed{s}"] for s in args.seeds])
    summary["validation_table"] = val_table
    test_runs = [test[f"{chosen}/seed{s}"] for s in args.seeds if f"{chosen}/seed{s}" in test]
    if len(test_runs) == len(args.seeds):
        summary["test_table"] = test_table = table(test_runs)
    else:
        test_table = None
    save()

    def cell(t: dict, k: str) -> str:
        m, sd = t[k]
        return f"{100 * m:.0f} ± {100 * sd:.0f}"

    keys = list(val_table)
    print(
        f"{args.suite} [{tag}], {len(args.seeds)} seeds, execution {chosen} (validation: "
        + ", ".join(f"{ex} {100 * v:.1f} %" for ex, v in scores.items())
        + ")"
    )
    print("| | " + " | ".join(keys) + " |")
    print("|---" * (len(keys) + 1) + "|")
    print("| validation, success % | " + " | ".join(cell(val_table, k) for k in keys) + " |")
    if test_table:
        print("| test, success % | " + " | ".join(cell(test_table, k) for k in keys) + " |")
    walls = [t["wall_s"] for t in trained.values()]
    evals = list(val.values()) + list(test.values())
    eph = 3600 * sum(r["episodes"] for r in evals) / max(sum(r["wall_s"] for r in evals), 1e-9)
    print(
        f"training {np.median(walls) / 60:.1f} min wall (median of {len(walls)}); evaluation "
        f"{eph:.0f} episodes/h with {args.workers} workers; {os.cpu_count()} cores"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
