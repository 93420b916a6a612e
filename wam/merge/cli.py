"""``wam-merge``: merge checkpoints by model arithmetic ([Chi0]), optionally evaluate the result on LIBERO.

    wam-merge --checkpoints A B C --method greedy --val-data DIR --out OUT
    wam-merge --checkpoints A B C --weights 0.5 0.3 0.2 --out OUT
    wam-merge --checkpoints A B --method gradient --val-data DIR --out OUT \\
        --eval-suites libero_spatial --eval-trials 10

Validation (the deterministic held-out loss every method is scored on) comes from the first
candidate's recipe (``config.json``, written by the trainer; :mod:`wam.merge.validation`): its task
builds the model, the loss and the batches, with ``--val-data`` pointing the task's dataset at a
held-out set (all of it is used) and ``--val-set KEY=VALUE`` setting any recipe key; without
either, the recipe's own val split. Checkpoints without a recipe name ``--model-class`` (with
``from_pretrained`` + ``compute_loss``) and ``--batches`` (``build(val_data, checkpoint,
batch_size, max_batches, seed) -> list of batches``). The LIBERO evaluation runs ``wam-eval`` in a
subprocess (``wam`` never imports ``eval``); its summary is added to the report.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from wam.core.checkpoint_folder import NORM_STATS
from wam.core.fileio import write_json_atomic
from wam.core.resolve import ResolveError, resolve
from wam.merge import validation
from wam.merge.candidates import GROUP_BYTES, MergeInputError
from wam.merge.pipeline import NEEDS_VALIDATION, REPORT, run_merge
from wam.merge.search import METHODS
from wam.merge.writer import check_output_folder


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wam-merge", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", nargs="+", required=True, help="candidate checkpoint folders (>= 2)")
    p.add_argument("--out", required=True, help="merged checkpoint folder to create")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--method", choices=METHODS, default="greedy", help="weight search (default: greedy)")
    how.add_argument("--weights", nargs="+", type=float, help="fixed weights, one per checkpoint, sum 1")
    p.add_argument("--val-data", help="held-out dataset for the recipe's task (default: the recovery split "
                   "its recipe names as data.recovery_split, else its val split)")
    p.add_argument("--val-set", action="append", default=[], metavar="KEY=VALUE",
                   help="recipe override for building the validation data (repeatable)")
    p.add_argument("--no-validation", action="store_true",
                   help="average / --weights only: skip scoring (no losses in the report)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--val-batches", type=int, default=16, help="number of fixed validation batches")
    p.add_argument("--seed", type=int, default=0, help="batch b is scored with draws seeded seed + b")
    p.add_argument("--device", default="cpu", help="device for scoring (cpu, cuda, cuda:1, ...)")
    p.add_argument("--iterations", type=int, default=50, help="gradient: Adam iterations")
    p.add_argument("--lr", type=float, default=0.05, help="gradient: initial step (cosine to 1%%)")
    p.add_argument("--group-mb", type=float, default=GROUP_BYTES / 2**20,
                   help="tensors mixed per group, MiB per candidate (peak memory ~5x this)")
    p.add_argument("--model-class", help="module:Class with from_pretrained + compute_loss (checkpoints "
                   "without a trainer recipe)")
    p.add_argument("--batches", help="module:function building the validation batches (with --model-class)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    p.add_argument("--eval-suites", nargs="+", help="after merging, evaluate OUT on these LIBERO suites")
    p.add_argument("--eval-trials", type=int, help="trials per task for --eval-suites")
    p.add_argument("--eval-out", help="wam-eval run folder (default: OUT_eval, next to OUT)")
    p.add_argument("--eval-args", default="", help="extra arguments passed to wam-eval (one string)")
    return p


def eval_command(policy: Path, suites: Sequence[str], trials: int | None, out: Path, extra: str) -> list[str]:
    """The ``wam-eval`` command line evaluating checkpoint ``policy`` into run folder ``out``."""
    cmd = [sys.executable, "-m", "eval.cli", "run", "--policy", str(policy), "--suites", *suites,
           "--out", str(out)]
    if trials is not None:
        cmd += ["--trials", str(trials)]
    return cmd + shlex.split(extra)


def run_eval(policy: Path, suites: Sequence[str], trials: int | None, out: Path, extra: str = "") -> dict:
    """Run ``wam-eval`` on ``policy``; return ``{command, returncode, out, metrics}`` for the report."""
    cmd = eval_command(policy, suites, trials, out, extra)
    proc = subprocess.run(cmd, check=False)
    metrics_file = out / "metrics.json"
    metrics = json.loads(metrics_file.read_text()) if metrics_file.is_file() else None
    return {"command": ["wam-eval", *cmd[3:]], "returncode": proc.returncode, "out": str(out),
            "metrics": metrics}


def validation_source(args: argparse.Namespace, scratch: Path) -> dict:
    """``run_merge`` keyword arguments for the validation set: model loader, batches, loss, info.

    ``scratch``: a temporary folder that must outlive the merge (validation statistics go there).
    """
    first = Path(args.checkpoints[0])
    val_data = None if args.val_data is None else Path(args.val_data)
    source = "--val-data"
    if val_data is None and not (args.model_class or args.batches):
        split = validation.recovery_split(args.checkpoints)
        if split is not None:  # [Chi0]: the recovery split is the validation set model arithmetic needs
            val_data, source = Path(split), "the DAgger recovery split the candidates' recipes name"
    if val_data is not None and not val_data.exists():
        raise MergeInputError(f"validation data not found: {val_data}")
    info = {"data": None if val_data is None else str(val_data), "batch_size": args.batch_size,
            "overrides": list(args.val_set),
            "source": source if val_data is not None else "the recipe's validation split"}
    if args.model_class or args.batches:
        if not (args.model_class and args.batches):
            raise MergeInputError("--model-class and --batches go together")
        cls = resolve(args.model_class, "--model-class")
        build = resolve(args.batches, "--batches")
        return {"load_model": cls.from_pretrained, "validation_info": info,
                "batches": lambda: build(val_data, first, args.batch_size, args.val_batches, args.seed)}
    if not validation.has_recipe(first):
        raise MergeInputError(f"{first / 'config.json'} is not a trainer recipe (no 'task'); name the "
                              "model and its validation data with --model-class and --batches, or pass "
                              "--no-validation")
    overrides = list(args.val_set)
    task = validation.load_task(first, overrides)
    if val_data is not None:
        overrides = [*validation.val_data_override(task, val_data), *args.val_set]
        task = validation.load_task(first, overrides)
    info["task"] = task.name
    kwargs = {"load_model": lambda folder: validation.load_model(task, folder),
              "loss_fn": validation.task_loss(task), "validation_info": info}
    build = validation.stats_batches(first, overrides, scratch, args.batch_size, args.val_batches, args.seed,
                                     use_all=val_data is not None)
    if build is not None:
        files = [Path(c) / NORM_STATS for c in args.checkpoints]
        if all(f.is_file() and f.read_bytes() == files[0].read_bytes() for f in files):
            info["stats"] = f"{files[0]} (identical in every candidate)"
        else:
            info["stats"] = ("each weight vector's own: the candidates' statistics mixed with its weights, "
                             "as its merged checkpoint carries them")
        return {**kwargs, "batches_for_stats": build}
    info["stats"] = "the dataset's own (the task has no statistics key)"
    return {**kwargs, "batches": lambda: validation.build_batches(
        task, args.batch_size, args.val_batches, args.seed, use_all=val_data is not None)}


def _log(message: str) -> None:
    print(f"wam-merge: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    method = "manual" if args.weights is not None else args.method
    if args.no_validation and method in NEEDS_VALIDATION:
        print(f"wam-merge: error: --no-validation cannot be used with --method {method}", file=sys.stderr)
        return 2
    if args.eval_trials is not None and not args.eval_suites:
        print("wam-merge: error: --eval-trials needs --eval-suites", file=sys.stderr)
        return 2
    try:
        check_output_folder(args.out, args.overwrite, args.checkpoints)
        with tempfile.TemporaryDirectory(prefix="wam-merge-") as scratch:
            validation = {} if args.no_validation else validation_source(args, Path(scratch))
            report = run_merge(
                args.checkpoints, args.out, method=args.method, weights=args.weights, seed=args.seed,
                device=args.device, iterations=args.iterations, lr=args.lr, overwrite=args.overwrite,
                group_bytes=int(args.group_mb * 2**20), log=_log, **validation,
            )
    except (MergeInputError, ResolveError, FileExistsError, FileNotFoundError, ValueError) as e:
        print(f"wam-merge: error: {e}", file=sys.stderr)
        return 2
    if args.eval_suites:
        out = Path(args.out)
        eval_out = Path(args.eval_out) if args.eval_out else out.with_name(f"{out.name}_eval")
        report["eval"] = run_eval(out, args.eval_suites, args.eval_trials, eval_out, args.eval_args)
        write_json_atomic(out / REPORT, report)
        if report["eval"]["returncode"] != 0:
            print(f"wam-merge: evaluation failed (exit {report['eval']['returncode']})", file=sys.stderr)
            return 1
    print(json.dumps({k: report[k] for k in ("method", "weights", "candidate_losses", "merged_loss")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
