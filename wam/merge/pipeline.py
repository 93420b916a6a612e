"""One merge from candidate folders to a merged checkpoint folder and its ``merge_report.json``.

Order of work: every input check first (output folder, candidate compatibility, weights, the
validation set), then the search, then all files into a staged folder that is renamed into place.
So a bad input raises before anything is written, and a failure mid-way leaves no partial output.

Output folder (the candidates' layout, no ``trainer_state/``): ``model.safetensors`` (or the same
shards + index as the first candidate), ``model_config.json`` (shared by all candidates),
``norm_stats.json`` (mixed with the same weights), ``config.json`` (the recipe of the
highest-weight candidate, verbatim) and ``merge_report.json`` (method, weights, losses, trace).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
from safetensors import safe_open
from torch import nn

from data.normalize import save_stats
from wam.core.checkpoint_folder import MODEL_CONFIG, NORM_STATS, PROVENANCE, RECIPE, WEIGHTS_INDEX
from wam.core.fileio import write_json_atomic
from wam.core.scene_provenance import Scenes, provenance_doc, read_provenance
from wam.merge import search
from wam.merge.candidates import GROUP_BYTES, Candidates, MergeInputError, check_weights
from wam.merge.objective import LossFn, StatsMatchedObjective, ValidationObjective, compute_loss
from wam.merge.writer import StreamingSafetensorsWriter, check_output_folder, staged_folder

REPORT = "merge_report.json"
NEEDS_VALIDATION = ("inverse-loss", "greedy", "gradient")


def write_merged(candidates: Candidates, weights: Sequence[float], out: Path,
                 group_bytes: int = GROUP_BYTES) -> None:
    """Write the merged tensors, configs and stats into the (empty, staged) folder ``out``."""
    wm = candidates.weight_maps[0]
    files = list(dict.fromkeys(wm[n] for n in candidates.names))
    for file in files:
        names = [n for n in candidates.names if wm[n] == file]
        with safe_open(candidates.folders[0] / file, framework="pt") as f:
            metadata = f.metadata()
        writer = StreamingSafetensorsWriter(out / file, [candidates.infos[n] for n in names], metadata)
        try:
            for name, t in candidates.iter_mixed(weights, names, group_bytes):
                writer.write(name, t)
        except BaseException:
            writer.abort()  # keep the original error (the staged folder is removed)
            raise
        writer.close()
    if candidates.sharded:
        index = {"metadata": {"total_size": candidates.total_bytes}, "weight_map": wm}
        write_json_atomic(out / WEIGHTS_INDEX, index)
    shutil.copyfile(candidates.folders[0] / MODEL_CONFIG, out / MODEL_CONFIG)
    stats = candidates.mixed_norm_stats(weights)
    if stats is not None:
        save_stats(stats, out / NORM_STATS)
    top = candidates.folders[int(np.argmax(weights))] / RECIPE
    if top.is_file():  # verbatim: a valid recipe that recipe readers accept; provenance is in the report
        shutil.copyfile(top, out / RECIPE)
    write_merged_provenance(candidates.folders, out)


def write_merged_provenance(folders: Sequence[Path], out: Path) -> None:
    """``provenance.json`` of a merge: every candidate's training scenes (all of them shaped the weights).
    Written only when every candidate carries one (otherwise the merge's scenes are unknown)."""
    files = [Path(f) / PROVENANCE for f in folders]
    if not all(f.is_file() for f in files):
        return
    docs = [read_provenance(f) for f in files]
    scenes = Scenes()
    for _, s in docs:
        scenes = scenes.union(s)
    datasets = list(dict.fromkeys(d for doc, _ in docs for d in doc["datasets"]))
    episodes = sum(doc["episodes"] for doc, _ in docs)
    write_json_atomic(out / PROVENANCE, provenance_doc(datasets, episodes, scenes))


def run_merge(
    checkpoints: Sequence[str | Path],
    out: str | Path,
    *,
    method: str = "greedy",
    weights: Sequence[float] | None = None,
    load_model: Callable[[Path], nn.Module] | None = None,
    batches: Sequence[Mapping] | Callable[[], Sequence[Mapping]] | None = None,
    batches_for_stats: Callable[[Mapping | None], Sequence[Mapping]] | None = None,
    loss_fn: LossFn = compute_loss,
    seed: int = 0,
    device: str = "cpu",
    iterations: int = 50,
    lr: float = 0.05,
    overwrite: bool = False,
    group_bytes: int = GROUP_BYTES,
    validation_info: dict | None = None,
    log: Callable[[str], None] = lambda s: None,
) -> dict:
    """Merge ``checkpoints`` into ``out`` and return the report (also saved as ``out/merge_report.json``).

    method: one of :data:`wam.merge.search.METHODS`; ignored when ``weights`` is given ("manual").
    load_model: candidate folder -> model (e.g. ``Class.from_pretrained``), called once on the
        first candidate; its weights are then overwritten by each scored merge. Needed whenever a
        validation set is given.
    batches: the held-out batches (or a callable returning them, called after the input checks);
        required by inverse-loss, greedy and gradient; optional for average / manual weights (then
        losses are reported too).
    batches_for_stats: instead of ``batches``, ``statistics -> held-out batches normalised with them``:
        each weight vector is then scored on batches normalised with the statistics its merged
        checkpoint carries (:class:`~wam.merge.objective.StatsMatchedObjective`), so the reported loss is
        the written checkpoint's.
    loss_fn: ``(model, batch, generator) -> loss`` (default ``model.compute_loss(...)["loss"]``).
    seed: batch ``b`` is scored with noise/time draws seeded ``seed + b``.
    """
    t0 = time.perf_counter()
    out = check_output_folder(out, overwrite, checkpoints)
    if weights is None and method not in search.METHODS:
        raise MergeInputError(f"unknown method {method!r}; choose from {search.METHODS} or give weights")
    cands = Candidates(checkpoints)
    if weights is not None:
        method = "manual"
        check_weights(weights, len(cands))
    if batches is not None and batches_for_stats is not None:
        raise MergeInputError("give batches or batches_for_stats, not both")
    if method in NEEDS_VALIDATION and batches is None and batches_for_stats is None:
        raise MergeInputError(f"method {method!r} needs a validation set")
    scorer = model = None
    if batches is not None or batches_for_stats is not None:
        if load_model is None:
            raise MergeInputError("scoring on a validation set needs a model loader")

        def objective_of(b: Sequence[Mapping]) -> ValidationObjective:
            return ValidationObjective(b, seed=seed, device=device, loss_fn=loss_fn)

        if batches_for_stats is not None:
            objective = StatsMatchedObjective(
                cands.mixed_norm_stats, lambda stats: objective_of(batches_for_stats(stats))
            )
        else:
            objective = objective_of(batches() if callable(batches) else batches)
        model = load_model(cands.folders[0]).to(device)
        scorer = search.MergeScorer(cands, model, objective, group_bytes)
        first = objective.for_weights(np.full(len(cands), 1.0 / len(cands)))
        log(f"validation: {len(first.batches)} batches, {first.n_samples} samples, seed {seed}")
    t_search = time.perf_counter()
    if method == "manual":
        result = search.manual(weights, scorer)
    elif method == "average":
        result = search.average(len(cands), scorer)
    elif method == "inverse-loss":
        result = search.inverse_loss(scorer)
    elif method == "greedy":
        result = search.greedy(scorer)
    else:
        result = search.gradient(scorer, iterations=iterations, lr=lr,
                                 progress=lambda it, loss: log(f"gradient iteration {it}: loss {loss:.6f}"))
    t_write = time.perf_counter()
    report = {
        "method": result.method,
        "checkpoints": [str(c) for c in cands.folders],
        "weights": result.weights,
        "candidate_losses": result.candidate_losses,
        "merged_loss": result.merged_loss,
        "validation": None if scorer is None else {
            **(validation_info or {}), "batches": len(scorer.objective.for_weights(result.weights).batches),
            "samples": scorer.objective.for_weights(result.weights).n_samples, "seed": seed,
            "evaluations": scorer.evaluations,
            "normalisations": getattr(scorer.objective, "normalisations", 1),
        },
        "search": {"iterations": iterations, "lr": lr} if result.method == "gradient" else {},
        "trace": result.trace,
    }
    scorer = model = None  # free the resident model before writing
    with staged_folder(out, overwrite) as stage:  # an error in here removes the stage; `out` is untouched
        write_merged(cands, result.weights, stage, group_bytes)  # checks every mixed tensor for NaN / inf
        cands.ensure_finite(group_bytes)  # and the candidates no mix covered (weight 0)
        report["seconds"] = {"setup": t_search - t0, "search": t_write - t_search,
                             "write": time.perf_counter() - t_write}
        write_json_atomic(stage / REPORT, report)
    log(f"wrote {out} (weights {np.round(result.weights, 4).tolist()}, merged loss {result.merged_loss})")
    return report
