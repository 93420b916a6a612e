"""The [LIBERO-LQ] and [Staleness] studies as resumable sweeps: one ``wam-eval`` run folder per cell.

``wam-eval study NAME --policy SPEC --out DIR`` builds the study's cells, runs each as an ordinary
evaluation into ``DIR/<cell key>/`` (so a rerun skips finished cells and, inside a cell, finished
episodes; a cell whose settings changed is refused by that folder's own resume check) and writes the
figures and tables of :mod:`eval.study_plots` into ``DIR``. ``--dry-run`` lists the cells and the cost
estimate without running anything; ``--plot-only`` redraws from the finished cells.

Studies (``H`` = the policy's declared ``horizon``; a cell that violates the execution policy's rules
at this ``H`` or for this policy, e.g. ``rtc`` on a policy without a velocity function, is left out and
listed in ``study.json``):

* ``latency`` ([LIBERO-LQ] Fig. 2): suite x execution policy x ``d`` in {0, 1, 2, 4, 8}. Policies: the
  rows every registered execution policy declares (``ExecutionPolicy.latency_study``; ``rtc`` gives two,
  retain ``schedule=exp`` and release ``rtc_zero``, ``decoupled`` none — at ``d > 0`` it equals ``sync`` /
  ``sync_discard`` and is the staleness studies' subject; ``rtc_trained`` runs only for a checkpoint trained
  with committed prefixes and is listed as left out otherwise); every chunked one runs
  ``s = min(max(d, s0), H - d)`` actions per query (``s0 = --execute``, default ``H / 4``), the same
  ``s`` for all at a given ``d``. Figure: success vs ``d`` per suite, jerk / EE-osc / energy vs
  ``d`` on the first suite below.
* ``continuation`` ([LIBERO-LQ] Fig. 1 / 3): RTC with the editable overlap retained (``exp``) and
  released (``zeros``) at ``d = 4`` with an editable overlap of 6 (``s = H - d - 6``), naive async as
  the reference. Figure: success against jerk.
* ``staleness`` ([Staleness] Fig. 3): the ``(S, k)`` grid at ``e = 1`` (``decoupled:offset=k,
  count=1``, ``d = 0``) on libero_spatial and libero_object, ``S`` in 0..8, ``k`` in 0..min(7, H-1).
  Figure: success heat maps.
* ``matched_budget`` ([Staleness] Table 2): at its ``(e, S)`` rows, the chunk-forced
  ``k = H - e`` (OFT-style) against the decoupled ``k = min(S, 4)``, same ``e``, same compute, on
  libero_spatial; for ``H`` > its ``K = 8`` also ``chunk_paper``, ``k = 8 - e``: the offset the
  chunk-forced protocol of [Staleness] runs (the chunk's last ``e`` of its first 8 positions), which is
  what its numbers measure. Table: the success rates and the gap (decoupled - chunk-forced).

The plan on this machine (2 shared cores). A cell costs ``episodes x seconds per episode``. Seconds per
episode (:data:`SECONDS_PER_EPISODE`) are CPU seconds of one worker through the runner without rendering
(env builds, resets, tracker, latency loop and quality recording included), measured by
``benchmarks/study_cost.py`` with a cheap toy policy whose episodes all ran to the step cap (an upper
bound: successful episodes stop early; a learned privileged-state policy adds ~2-20 ms per query, see
``benchmarks/execution_overhead.py``). Two workers give ~1.8x; on the shared machine wall time is longer
by the load. To fit about an hour per figure with 2 workers (~6 500 worker-seconds):

=================  =========================================  ==============  ========  ===========
study              cells                                      episodes/cell   episodes  estimate
=================  =========================================  ==============  ========  ===========
latency            4 suites x 7 policies x 5 d = 140 (+20)     3 tasks x 2     840       <= 51 min
continuation       libero_10 x 3 = 3                          10 tasks x 10   300       <= 27 min
staleness          2 suites x 9 S x 8 k = 144                 3 tasks x 2     864       <= 45 min
matched_budget     libero_spatial x 8 rows x 2 = 16           10 tasks x 3    480       <= 28 min
=================  =========================================  ==============  ========  ===========

Cut against [LIBERO-LQ] and [Staleness]: 3 of 10 tasks and 2 trials per cell in the two grids (both run
50 trials per task; [Staleness] alone ~132K episodes), hence binomial standard errors of ~20
points per grid cell: read trends across neighbouring cells, not single cells; the continuation and
matched-budget comparisons keep all 10 tasks (100 and 30 episodes per cell). ``--tasks`` /
``--trials`` / ``--suites`` change the plan; ``--dry-run`` prints its cost.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

from wam.core.execution import ExecutionConfigError, check_execution, latency_study_rows, make_execution

DELAYS = (0, 1, 2, 4, 8)
#: label -> spec template ({s} = actions per query), generated from the execution registry
LATENCY_POLICIES = latency_study_rows()
STALENESS_SUITES = ("libero_spatial", "libero_object")
#: [Staleness] Table 2: its rows (e, S) and its numbers on LIBERO-Spatial (chunk-forced k = 8 - e,
#: decoupled k = min(S, 4), % success), for the comparison in benchmarks/results/latency.md.
TABLE2 = {
    (2, 1): (0.8, 97.2),
    (3, 0): (3.0, 97.2),
    (3, 1): (10.6, 98.0),
    (4, 1): (31.6, 98.8),
    (3, 3): (46.6, 98.2),
    (4, 2): (66.6, 98.6),
    (2, 7): (85.4, 90.8),
    (3, 5): (90.4, 97.4),
}
#: [Staleness]'s chunk length K (OpenVLA-OFT's, [OpenVLA-OFT]): its chunk-forced offset is ``k = K - e``.
PAPER_CHUNK = 8
#: CPU seconds per episode at the step cap (no rendering, runner included, one worker;
#: benchmarks/study_cost.py, benchmarks/results/latency.md).
SECONDS_PER_EPISODE = {"libero_spatial": 6.2, "libero_object": 4.8, "libero_goal": 5.3, "libero_10": 9.7}
DEFAULT_PLAN = {  # study -> (suites, tasks, trials)
    "latency": (("libero_spatial", "libero_object", "libero_goal", "libero_10"), (0, 1, 2), 2),
    "continuation": (("libero_10",), tuple(range(10)), 10),
    "staleness": (STALENESS_SUITES, (0, 1, 2), 2),
    "matched_budget": (("libero_spatial",), tuple(range(10)), 3),
}
#: The success criterion each study's paper uses: the goal predicate held for N consecutive steps
#: ([Staleness] Section 3.4: 10; [LIBERO-LQ] reports LIBERO's own check, N = 1). ``--success-hold`` overrides.
SUCCESS_HOLD = {"latency": 1, "continuation": 1, "staleness": 10, "matched_budget": 10}


@dataclass(frozen=True)
class Cell:
    """One evaluation run of a study: its folder ``key`` and settings; ``labels`` place it in a figure."""

    key: str
    suite: str
    execution: str
    delay: int = 0
    staleness: int = 0
    labels: dict = field(default_factory=dict, compare=False)


def _key(*parts) -> str:
    return "__".join(re.sub(r"[^A-Za-z0-9_.=-]+", "-", str(p)) for p in parts)


def actions_per_query(delay: int, horizon: int, base: int) -> int:
    """``s = min(max(d, s0), H - d)``, at least 1 (it falls below ``d`` when ``H < 2 d``: such cells are
    invalid for the asynchronous policies, and ``d >= H`` for all)."""
    return max(1, min(max(delay, base, 1), horizon - delay))


def latency_cells(suites, horizon: int, base: int | None = None, delays=DELAYS) -> list[Cell]:
    base = max(1, horizon // 4) if base is None else base
    cells = []
    for suite in suites:
        for label, template in LATENCY_POLICIES.items():
            for d in delays:
                s = actions_per_query(d, horizon, base)
                spec = template.format(s=s)
                cells.append(
                    Cell(_key(suite, label, f"d{d}"), suite, spec, d, 0, {"policy": label, "d": d, "s": s})
                )
    return cells


def continuation_cells(suites, horizon: int, delay: int = 4, overlap: int = 6) -> list[Cell]:
    s = horizon - delay - overlap
    cells = []
    for suite in suites:
        for label, spec in (
            ("rtc_retain", f"rtc:execute={s},schedule=exp"),
            ("rtc_release", f"rtc:execute={s},schedule=zeros"),
            ("naive_async", f"naive_async:execute={s}"),
        ):
            cells.append(
                Cell(_key(suite, label, f"d{delay}"), suite, spec, delay, 0, {"policy": label, "s": s})
            )
    return cells


def staleness_cells(suites, horizon: int, stalenesses=range(9), offsets=range(8)) -> list[Cell]:
    return [
        Cell(_key(suite, f"S{S}", f"k{k}"), suite, f"decoupled:offset={k},count=1", 0, S, {"S": S, "k": k})
        for suite in suites
        for S in stalenesses
        for k in offsets
        if k < horizon
    ]


def matched_budget_cells(suites, horizon: int, rows=tuple(TABLE2)) -> list[Cell]:
    cells = []
    for suite in suites:
        for e, S in rows:
            protocols = [("chunk", horizon - e), ("decoupled", min(S, 4))]
            if horizon > PAPER_CHUNK:  # [Staleness]'s chunk-forced offset, from the first K positions
                protocols.insert(1, ("chunk_paper", PAPER_CHUNK - e))
            for label, k in protocols:
                spec = f"decoupled:offset={k},count={e}"
                cells.append(
                    Cell(
                        _key(suite, f"e{e}", f"S{S}", label),
                        suite,
                        spec,
                        0,
                        S,
                        {"e": e, "S": S, "k": k, "protocol": label},
                    )
                )
    return cells


STUDIES = {
    "latency": latency_cells,
    "continuation": continuation_cells,
    "staleness": staleness_cells,
    "matched_budget": matched_budget_cells,
}


class _Declared:
    """Stands for a policy of horizon ``H`` with a velocity function, when only ``H`` is known."""

    def __init__(self, horizon: int):
        self.horizon = horizon

    def flow_sampler(self, obs):  # pragma: no cover - never called, only looked up
        raise NotImplementedError


def build_cells(
    name: str, suites, horizon: int, execute: int | None = None, policy=None
) -> tuple[list[Cell], list[str]]:
    """The study's valid cells and, for the left-out ones, why: each cell's execution validated against
    ``policy`` (or, without one, a policy of horizon ``H`` with a velocity function) and its delay."""
    if name not in STUDIES:
        raise ValueError(f"unknown study {name!r}; known: {', '.join(STUDIES)}")
    cells = latency_cells(suites, horizon, execute) if name == "latency" else STUDIES[name](suites, horizon)
    target = policy if policy is not None else _Declared(horizon)
    valid, dropped = [], []
    live = callable(getattr(policy, "attach", None))
    for c in cells:
        if c.staleness and live:
            dropped.append(
                f"{c.key}: staleness S={c.staleness} cannot apply to a policy reading the live simulator"
            )
            continue
        try:
            execution = make_execution(c.execution)
            check_execution(execution, target, c.delay, staleness=c.staleness)
        except ExecutionConfigError as e:
            dropped.append(f"{c.key}: {e}")
            continue
        valid.append(dataclasses.replace(c, execution=execution.spec()))
    return valid, dropped


def estimate_seconds(cells: list[Cell], n_tasks: int, trials: int, workers: int) -> float:
    """Wall-clock estimate: episodes x :data:`SECONDS_PER_EPISODE` / (workers x 0.9)."""
    total = sum(SECONDS_PER_EPISODE.get(c.suite, 6.0) * n_tasks * trials for c in cells)
    return total / (max(workers, 1) * (0.9 if workers > 1 else 1.0))


def load_for_study(policy_spec: str, horizon: int | None) -> tuple[int, object]:
    """``(H, policy)``: the policy loaded once, ``H`` from ``--horizon`` or its declared ``horizon``."""
    from eval.policy_specs import load_policy

    policy = load_policy(policy_spec)
    declared = getattr(policy, "horizon", None)
    if horizon is None and declared is None:
        raise ValueError(f"policy {policy_spec!r} declares no horizon: pass --horizon H")
    if horizon is not None and declared is not None and int(horizon) != int(declared):
        raise ValueError(f"--horizon {horizon} contradicts the policy's declared horizon {declared}")
    return int(horizon if horizon is not None else declared), policy


def run_study(
    name: str,
    policy: str,
    out: str | Path,
    suites=None,
    tasks=None,
    trials: int | None = None,
    workers: int = 1,
    horizon: int | None = None,
    execute: int | None = None,
    show_progress: bool = True,
    only: str | None = None,
    max_steps: int | None = None,
    success_hold: int | None = None,
) -> dict[str, dict]:
    """Run (or resume) every cell of study ``name``; returns ``{cell key: metrics document}``.

    ``only``: a regular expression; only the cells whose key it finds run (the manifest lists all).
    ``max_steps``: override the suites' step caps (smoke tests). ``success_hold``: N of the success
    criterion (default: the study's paper's, :data:`SUCCESS_HOLD`).
    """
    from eval.runner import EvalConfig, evaluate
    from wam.core.fileio import write_json_atomic

    plan_suites, plan_tasks, plan_trials = DEFAULT_PLAN[name]
    suites = tuple(suites or plan_suites)
    tasks = tuple(plan_tasks if tasks is None else tasks)
    trials = plan_trials if trials is None else trials
    success_hold = SUCCESS_HOLD[name] if success_hold is None else success_hold
    h, loaded = load_for_study(policy, horizon)
    cells, dropped = build_cells(name, suites, h, execute, loaded)
    del loaded  # each cell's run loads its own
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = {
        "study": name,
        "policy": policy,
        "horizon": h,
        "suites": list(suites),
        "tasks": list(tasks),
        "trials": trials,
        "success_hold": success_hold,
        "cells": [asdict(c) for c in cells],
        "dropped": dropped,
    }
    write_json_atomic(out / "study.json", manifest)
    docs = {}
    chosen = [c for c in cells if only is None or re.search(only, c.key)]
    for i, c in enumerate(chosen):
        cfg = EvalConfig(
            policy=policy,
            suites=(c.suite,),
            tasks=tasks,
            trials=trials,
            workers=workers,
            out=str(out / c.key),
            execution=c.execution,
            delay=c.delay,
            staleness=c.staleness,
            max_steps=max_steps,
            success_hold=success_hold,
        )
        if show_progress:
            print(f"[{i + 1}/{len(chosen)}] {c.key}: {c.execution} d={c.delay} S={c.staleness}", flush=True)
        docs[c.key] = evaluate(cfg, show_progress=show_progress)
    return docs


def load_study(out: str | Path) -> tuple[dict, dict[str, dict]]:
    """``(manifest, {cell key: metrics document})`` of the finished (or partly finished) cells in ``out``."""
    import json

    out = Path(out)
    manifest_path = out / "study.json"
    if not manifest_path.is_file():
        raise FileNotFoundError(f"no study.json in {out}: not a study folder")
    manifest = json.loads(manifest_path.read_text())
    docs = {}
    for c in manifest["cells"]:
        path = out / c["key"] / "metrics.json"
        if path.is_file():
            docs[c["key"]] = json.loads(path.read_text())
    return manifest, docs


# ---------------------------------------------------------------- wam-eval study
def setup(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=sorted(STUDIES), help="which study")
    p.add_argument("--policy", required=True, help="policy spec (as wam-eval run)")
    p.add_argument("--out", required=True, help="study folder: one run folder per cell, figures, study.md")
    p.add_argument("--suites", nargs="+", default=None, help="default: the study's (module docstring)")
    p.add_argument(
        "--tasks", nargs="+", type=int, default=None, help="task ids per suite (default: the plan's)"
    )
    p.add_argument("--trials", type=int, default=None, help="trials per task (default: the plan's)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--horizon", type=int, default=None, help="H, when the policy declares none")
    p.add_argument("--execute", type=int, default=None, help="latency study: s0 (default H/4)")
    p.add_argument(
        "--only", default=None, help="run only the cells whose key matches this regular expression"
    )
    p.add_argument("--max-steps", type=int, default=None, help="override the suites' step caps (smoke tests)")
    p.add_argument(
        "--success-hold",
        type=int,
        default=None,
        metavar="N",
        help="success = the goal held for N consecutive steps (default: the study's paper's: staleness and "
        "matched_budget 10, latency and continuation 1)",
    )
    p.add_argument("--dry-run", action="store_true", help="list the cells and the cost estimate, run nothing")
    p.add_argument("--plot-only", action="store_true", help="draw the figures from the finished cells")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=study_command)


def study_command(args: argparse.Namespace) -> int:
    from eval.study_plots import write_study_outputs

    plan_suites, plan_tasks, plan_trials = DEFAULT_PLAN[args.name]
    if args.dry_run:
        suites = tuple(args.suites or plan_suites)
        tasks = tuple(plan_tasks if args.tasks is None else args.tasks)
        trials = plan_trials if args.trials is None else args.trials
        h, loaded = load_for_study(args.policy, args.horizon)
        cells, dropped = build_cells(args.name, suites, h, args.execute, loaded)
        cells = [c for c in cells if args.only is None or re.search(args.only, c.key)]
        for c in cells:
            print(f"{c.key}: {c.execution} d={c.delay} S={c.staleness}")
        for line in dropped:
            print(f"left out: {line}")
        secs = estimate_seconds(cells, len(tasks), trials, args.workers)
        n = len(cells) * len(tasks) * trials
        print(
            f"{len(cells)} cells x {len(tasks)} tasks x {trials} trials = {n} episodes, ~{secs / 3600:.1f} h"
        )
        return 0
    if not args.plot_only:
        run_study(
            args.name,
            args.policy,
            args.out,
            args.suites,
            args.tasks,
            args.trials,
            args.workers,
            args.horizon,
            args.execute,
            show_progress=not args.quiet,
            only=args.only,
            max_steps=args.max_steps,
            success_hold=args.success_hold,
        )
    for path in write_study_outputs(args.out):
        print(f"wrote {path}")
    return 0
