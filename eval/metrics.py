"""metrics.json: per-episode results aggregated with the names of [WAM-AC] Appendix B, written atomically.

Layout (all rates and progress in [0, 1])::

    {
      "config": {...},                       # the run's resolved EvalConfig (a resume must match it)
      "suites": {
        "libero_spatial": {
          "overall_mean_progress": float,    # prog_ep pooled over all episodes of all its tasks
          "success_rate": float,             # pooled the same way
          "progress_std", "success_rate_std": float,   # over trial indices (ddof=1), as [WAM-AC] Table 1
          "n_episodes", "n_errors": int,
          "tasks": {
            "0": {
              "name", "language": str,
              "mean_episode_progress": float, "success_rate": float, "n_episodes", "n_errors": int,
              "subgoals": [{"predicate": [...], "family": str, "stages": [...],
                            "reach_fractions": [r_j[1], ..., r_j[K_j]],   # r_j[K_j] = its success rate
                            "success_rate": float}],
              "quality": {...},                # the task's trajectory quality (below)
              "retries": {"n", "mean", "episode_rate"},   # re-grasps (eval.progress), per episode
              "efficiency_basis": {"init_state" | "task_median" | "none": int},
              "episodes": [{"trial", "seed", "success", "episode_progress", "max_stages": [M_j],
                            "steps", "n_queries", "seconds", "error",
                            "quality": {"jerk", "ee_osc", "path_length", "joint_rotation", "energy",
                                        "accel_uniformity", "accel_uniformity_deg", "completion_steps",
                                        "path_efficiency", "joint_efficiency"},
                            "latency": {"delay_mean", "delay_max", "infer_ms_p50", "infer_ms_p95"},
                            "timing": {"infer_ms": [...], "roundtrip_ms": [...]},   # remote policies
                            "continuation": {"boundaries", "released": int},       # rtc, legato, acr
                            "retries": [per goal conjunct: re-grasps]}]
            }},
          "quality": {...}, "retries": {...}},   # pooled over the suite's episodes
      "macro_average": {"overall_mean_progress", "success_rate", "progress_std",
                        "success_rate_std": float, "suites": [...], "quality": {...}, "retries": {...}},
      "timing": {"n_calls", "infer_ms": {"p50", "p95", "mean", "max"}, "roundtrip_ms": {...}},  # remote
      "n_episodes": int, "n_errors": int,
      "efficiency_reference": {"file", "sha256", "command", "commit", "date", ...,   # its provenance
                               "basis": {...}, "tasks_without_reference": ["suite/task", ...]}
    }

``timing`` (per episode, one value per ``infer`` call, and pooled at the top) is present only for a
policy served over the network (:mod:`eval.serving.timing`).

An episode whose ``error`` is set (the policy raised or returned a bad chunk, the env raised)
counts as a failure with the progress it reached; a resumed run re-runs it.

Trajectory quality (:mod:`eval.quality`; units there): each episode carries its own metrics; the
efficiencies divide the scripted oracle's path length / joint rotation on the same init state (else its
median over the task) by the episode's, a fixed reference shared by every run
(:mod:`eval.efficiency_reference`); ``accel_uniformity_deg`` is U_a in [ACTSmooth]'s units (10^3 deg^2/s^4).
Both are derived when the document is aggregated, so older runs gain them on their next write. A
``quality`` aggregate holds, for each metric, the mean over the episodes that have a value and no error: every
such episode for ``jerk``, ``ee_osc``, ``path_length``, ``joint_rotation``, ``energy`` and
``accel_uniformity`` (and ``_deg``); the successful ones for ``completion_steps`` and the two efficiencies (a
failure has none); ``n`` is the number of episodes without an error. Null where no episode has a value. The
suite's aggregate pools its episodes; the macro average is the mean of the suites' aggregates.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np

from eval.efficiency_reference import EfficiencyReference, default_reference, efficiencies
from eval.progress import Subgoal, subgoal_family
from eval.quality import QUALITY_KEYS, UA_POST_UNITS
from eval.serving.timing import summarize as summarize_timing
from eval.suites import MAIN_SUITES, SUITES, task_spec

EPISODE_FIELDS = (
    "trial",
    "seed",
    "success",
    "episode_progress",
    "max_stages",
    "steps",
    "n_queries",
    "seconds",
    "error",
    "quality",
    "latency",
)
#: Aggregated per task / suite: the episode metrics, U_a in the post's units and the two efficiencies.
AGGREGATE_KEYS = (*QUALITY_KEYS, "accel_uniformity_deg", "path_efficiency", "joint_efficiency")
#: kept when present: a remote policy's per-call times; a routed scheme's boundaries and RELEASE count;
#: the re-grasps per goal conjunct (runs written before the field have none)
OPTIONAL_EPISODE_FIELDS = ("timing", "continuation", "retries")


@cache
def task_subgoals(suite: str, task_id: int) -> tuple[Subgoal, ...]:
    """The task's goal conjuncts with their stage templates, from its BDDL file (no simulator)."""
    from libero.libero.envs.bddl_utils import robosuite_parse_problem

    spec = task_spec(suite, task_id)
    problem = robosuite_parse_problem(spec.bddl_file)
    instruction = " ".join(problem["language_instruction"])
    return tuple(Subgoal(tuple(c), subgoal_family(c, instruction)) for c in problem["goal_state"])


def _std_over_trials(values_by_trial: dict[int, list[float]]) -> float:
    """Sample std (ddof=1) over trial indices of the per-trial mean; 0 with fewer than 2 trials."""
    means = [float(np.mean(v)) for _, v in sorted(values_by_trial.items()) if v]
    return float(np.std(means, ddof=1)) if len(means) > 1 else 0.0


def _with_efficiency(eps: list[dict], suite: str, task_id: int, init: str, reference: EfficiencyReference
                     ) -> tuple[list[dict], dict[str, int]]:
    """Each episode's quality with ``path_efficiency`` / ``joint_efficiency`` against the fixed reference
    (:mod:`eval.efficiency_reference`), and the count of each reference basis used."""
    effs, bases = efficiencies(eps, suite, task_id, init, reference)
    out = []
    for e, eff in zip(eps, effs, strict=True):
        q = e.get("quality")
        out.append({**e, "quality": None if q is None else {**q, **eff, **_post_units(q)}})
    return out, bases


def _post_units(q: dict) -> dict:
    """U_a in [ACTSmooth]'s units beside ours (:data:`eval.quality.UA_POST_UNITS`)."""
    ua = q.get("accel_uniformity")
    return {"accel_uniformity_deg": None if ua is None else ua * UA_POST_UNITS}


def aggregate_quality(episodes: list[dict]) -> dict:
    """Mean of each metric over the error-free episodes that have it (module docstring), plus ``n``."""
    clean = [e["quality"] for e in episodes if e.get("error") is None and e.get("quality") is not None]
    out: dict = {"n": len(clean)}
    for key in AGGREGATE_KEYS:
        vals = [q[key] for q in clean if q.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
    return out


def mean_of_aggregates(aggregates: list[dict], keys: tuple[str, ...] = AGGREGATE_KEYS) -> dict:
    """The macro average of several suites' aggregates (``quality`` by default, or ``retries`` with its
    keys), key by key, ignoring nulls; ``n`` summed."""
    out: dict = {"n": int(sum(a.get("n", 0) for a in aggregates))}
    for key in keys:
        vals = [a[key] for a in aggregates if a.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
    return out


def aggregate_retries(episodes: list[dict]) -> dict:
    """``{"n", "mean", "episode_rate"}``: over the error-free episodes that record ``retries``, the mean
    number of re-grasps per episode and the fraction with at least one (nulls when none has them)."""
    counts = [sum(e["retries"]) for e in episodes if e.get("error") is None and e.get("retries") is not None]
    if not counts:
        return {"n": 0, "mean": None, "episode_rate": None}
    rate = float(np.mean([c > 0 for c in counts]))
    return {"n": len(counts), "mean": float(np.mean(counts)), "episode_rate": rate}


def aggregate_task(suite: str, task_id: int, episodes: list[dict], init: str = "fixed",
                   reference: EfficiencyReference | None = None) -> dict:
    """One task's entry: mean progress, success rate, reach fractions per sub-goal, episodes; the
    efficiencies against ``reference`` (default: the stored one) for a run of init mode ``init``."""
    spec = task_spec(suite, task_id)
    subgoals = task_subgoals(suite, task_id)
    reference = reference if reference is not None else default_reference()
    eps, bases = _with_efficiency(sorted(episodes, key=lambda e: e["trial"]), suite, task_id, init, reference)
    n = len(eps)
    entries = []
    for j, sg in enumerate(subgoals):
        k_j = len(sg.stages)
        reach = [
            float(np.mean([e["max_stages"][j] >= k for e in eps])) if n else 0.0 for k in range(1, k_j + 1)
        ]
        entries.append({**sg.to_json(), "reach_fractions": reach, "success_rate": reach[-1]})
    return {
        "name": spec.name,
        "language": spec.language,
        "mean_episode_progress": float(np.mean([e["episode_progress"] for e in eps])) if n else 0.0,
        "success_rate": float(np.mean([e["success"] for e in eps])) if n else 0.0,
        "n_episodes": n,
        "n_errors": sum(e["error"] is not None for e in eps),
        "subgoals": entries,
        "quality": aggregate_quality(eps),
        "retries": aggregate_retries(eps),
        "efficiency_basis": bases,
        "episodes": [
            {k: e.get(k) for k in EPISODE_FIELDS} | {k: e[k] for k in OPTIONAL_EPISODE_FIELDS if k in e}
            for e in eps
        ],
    }


def aggregate(config: dict, episodes: dict[tuple[str, int, int], dict],
              reference: EfficiencyReference | None = None) -> dict:
    """The whole metrics.json document from ``{(suite, task_id, trial): episode dict}``; the efficiencies
    against ``reference`` (default: the stored one, :mod:`eval.efficiency_reference`)."""
    reference = reference if reference is not None else default_reference()
    init = config.get("init", "fixed")
    by_task: dict[tuple[str, int], list[dict]] = {}
    for (suite, task_id, _), ep in episodes.items():
        by_task.setdefault((suite, task_id), []).append(ep)
    suites: dict[str, dict] = {}
    present = {s for s, _ in by_task}
    for suite in [s for s in SUITES if s in present] + sorted(present - set(SUITES)):
        task_ids = sorted(t for s, t in by_task if s == suite)
        if not task_ids:
            continue
        tasks = {str(t): aggregate_task(suite, t, by_task[(suite, t)], init, reference) for t in task_ids}
        eps = [e for t in task_ids for e in tasks[str(t)]["episodes"]]
        prog_by_trial: dict[int, list[float]] = {}
        succ_by_trial: dict[int, list[float]] = {}
        for e in eps:
            prog_by_trial.setdefault(e["trial"], []).append(e["episode_progress"])
            succ_by_trial.setdefault(e["trial"], []).append(float(e["success"]))
        suites[suite] = {
            "overall_mean_progress": float(np.mean([e["episode_progress"] for e in eps])),
            "success_rate": float(np.mean([e["success"] for e in eps])),
            "progress_std": _std_over_trials(prog_by_trial),
            "success_rate_std": _std_over_trials(succ_by_trial),
            "n_episodes": len(eps),
            "n_errors": sum(e["error"] is not None for e in eps),
            "quality": aggregate_quality(eps),
            "retries": aggregate_retries(eps),
            "tasks": tasks,
        }
    names = list(suites)
    macro: dict = {"suites": names}
    if names:
        macro["overall_mean_progress"] = float(np.mean([suites[s]["overall_mean_progress"] for s in names]))
        macro["success_rate"] = float(np.mean([suites[s]["success_rate"] for s in names]))
        # per trial index: the macro average over suites of each suite's mean over its tasks; std over trials
        for key, field in (("progress_std", "episode_progress"), ("success_rate_std", "success")):
            cells: dict[tuple[int, str], list[float]] = {}
            for (su, _, tr), e in episodes.items():
                if su in suites:
                    cells.setdefault((tr, su), []).append(float(e[field]))
            per_trial: dict[int, list[float]] = {}
            for tr in sorted({tr for tr, _ in cells}):
                if all((tr, su) in cells for su in names):  # only trial indices every suite has
                    per_trial[tr] = [float(np.mean(cells[(tr, su)])) for su in names]
            macro[key] = _std_over_trials(per_trial)
        macro["main_suites_only"] = all(s in MAIN_SUITES for s in names)
        macro["quality"] = mean_of_aggregates([suites[s]["quality"] for s in names])
        macro["retries"] = mean_of_aggregates([suites[s]["retries"] for s in names], ("mean", "episode_rate"))
    doc = {
        "config": config,
        "suites": suites,
        "macro_average": macro,
        "n_episodes": len(episodes),
        "n_errors": sum(e["error"] is not None for e in episodes.values()),
        "efficiency_reference": _reference_record(reference, suites),
    }
    timing = summarize_timing(episodes.values())
    if timing is not None:
        doc["timing"] = timing
    return doc


def _reference_record(reference: EfficiencyReference, suites: dict) -> dict:
    """What metrics.json says about the efficiencies' reference: its provenance, the bases used over the
    successful episodes, and the tasks it has no entry for (their efficiencies are null)."""
    basis: dict[str, int] = {}
    missing = []
    for suite, s in suites.items():
        for task_id, t in s["tasks"].items():
            for k, n in t["efficiency_basis"].items():
                basis[k] = basis.get(k, 0) + n
            if reference.task(suite, int(task_id)) is None:
                missing.append(f"{suite}/{task_id}")
    return {**reference.provenance(), "basis": basis, "tasks_without_reference": missing}


def load_episodes(path: Path) -> tuple[dict, dict[tuple[str, int, int], dict]]:
    """Read a metrics.json back into ``(config, {(suite, task_id, trial): episode})``."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); move it away to start afresh") from None
    if "suites" not in doc or "config" not in doc:
        raise ValueError(f"{path}: not a wam-eval metrics.json (no 'suites' / 'config' key)")
    episodes = {}
    for suite, s in doc["suites"].items():
        for task_id, t in s["tasks"].items():
            for e in t["episodes"]:
                episodes[(suite, int(task_id), int(e["trial"]))] = e
    return doc["config"], episodes
