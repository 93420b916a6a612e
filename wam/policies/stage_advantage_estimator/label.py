"""Stage-advantage labels of a dataset: per-frame A_t and indicator I_t (``wam-advantage label``).

``A_t = f(s_t, s_{min(t + Δ, T - 1)} | g_t)`` from a trained estimator checkpoint (direct or value-difference;
Δ defaults to one 24-step action chunk), then

* ``epsilon=E``: ``I_t = 1[A_t > E]`` ([Chi0]'s fixed threshold ε, Section III-C), or
* ``percentile=P``: ``I_t = 1[A_t >= q_P(task, k)]`` where ``q_P`` is the P-th percentile of A over all frames
  of the same task at the same scalar stage k ([kai0]'s per-stage rule; k = S counts as S - 1).

**Where the labels go.** Two new per-frame columns, added to the dataset *in place*: ``advantage``
(``float32`` in {0, 1}, :func:`data.features.advantage_feature`; what the WAM clip loader reads with
``data.advantage_key=advantage``) and ``advantage_value`` (``float32`` A in [-1, 1]). Each data parquet
is rewritten atomically (temp file + rename) with the columns appended, then ``meta/stats.json`` and,
last, ``meta/info.json`` (features + an ``"advantage"`` provenance entry: checkpoint, Δ, rule,
thresholds, counts). ``info.json`` is the commit point: until it is replaced, readers do not see the
new columns (they read only declared features), so an interrupted run leaves a readable dataset and is
simply run again. Existing label columns are replaced only with ``overwrite=True``. With ``out=DIR`` the
dataset is first copied to a temporary folder beside ``DIR``, labelled there and renamed to ``DIR``.
"""

from __future__ import annotations

import datetime
import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from data import lerobot_layout as layout
from data.features import ADVANTAGE, ADVANTAGE_VALUE, STAGE_INDEX, STATE, advantage_feature
from data.lerobot_layout import DatasetError
from data.normalize import compute_stats, load_stats
from data.reader import LeRobotDataset
from wam.core.fileio import publish_dir
from wam.core.writer_lock import WriterLock

DEFAULT_DELTA = 24  # frames: one action chunk at 20 Hz
INDICATOR = ADVANTAGE  # the per-frame columns written (names from data.features)
VALUE = ADVANTAGE_VALUE


@dataclass
class LabelReport:
    """What :func:`label_dataset` wrote (also stored as ``info.json["advantage"]``)."""

    dataset: str
    checkpoint: str
    objective: str
    delta: int
    rule: str  # "epsilon" or "percentile"
    epsilon: float | None
    percentile: float | None
    episodes: int
    frames: int
    positive_fraction: float
    thresholds: dict[str, float] = field(default_factory=dict)  # "task | stage k" -> threshold
    stage_key: str = STAGE_INDEX
    min_stage_frames: int = 1
    columns: tuple[str, str] = (INDICATOR, VALUE)
    time: str = ""

    def to_json(self) -> dict:
        return asdict(self)


def indicators(
    values: dict[int, np.ndarray], stages: dict, epsilon: float | None, percentile: float | None
) -> tuple[dict[int, np.ndarray], dict[str, float]]:
    """Per-episode ``(T,)`` float32 indicators in {0, 1} and the thresholds used (module docstring)."""
    if (epsilon is None) == (percentile is None):
        raise ValueError("give exactly one of epsilon and percentile")
    if epsilon is not None:
        return {e: (a > epsilon).astype(np.float32) for e, a in values.items()}, {"all": float(epsilon)}
    if not 0 <= percentile <= 100:
        raise ValueError(f"percentile must lie in [0, 100], got {percentile}")
    groups: dict[tuple[str, int], list[np.ndarray]] = {}
    keys = {}
    for e, a in values.items():
        st = stages[e]
        k = np.minimum(st.stage, st.n_stages - 1)
        keys[e] = k
        for s in np.unique(k):
            groups.setdefault((st.task, int(s)), []).append(a[k == s])
    thr = {g: float(np.percentile(np.concatenate(v), percentile)) for g, v in groups.items()}
    out = {}
    for e, a in values.items():
        t = np.array([thr[(stages[e].task, int(s))] for s in keys[e]], np.float64)
        out[e] = (a >= t).astype(np.float32)
    return out, {f"{task} | stage {k}": v for (task, k), v in sorted(thr.items())}


def predict_dataset(
    checkpoint: str | Path,
    ds: LeRobotDataset,
    stages: dict,
    delta: int,
    batch_size: int = 256,
    device: str = "cpu",
) -> tuple[dict[int, np.ndarray], str]:
    """``A_t`` ``(T,)`` per episode from the estimator at ``checkpoint`` (its own ``norm_stats.json``)."""
    from wam.policies.stage_advantage_estimator.data import PairSource, check_lengths
    from wam.policies.stage_advantage_estimator.evaluate import episode_advantage
    from wam.policies.stage_advantage_estimator.model import AdvantageEstimator

    ckpt = Path(checkpoint)
    model = AdvantageEstimator.from_pretrained(ckpt, device=device)
    stats_file = ckpt / "norm_stats.json"
    if not stats_file.is_file():
        raise FileNotFoundError(
            f"{ckpt} has no norm_stats.json (the state statistics the estimator was trained with)"
        )
    stats = load_stats(stats_file)
    if STATE not in stats:
        raise KeyError(f"{stats_file}: no {STATE!r} statistics")
    check_lengths(stages, delta, what="delta")
    source = PairSource(ds, stages, stats[STATE], model.config.image_size, cache_frames=False)
    values = {e: episode_advantage(model, source, e, delta, batch_size) for e in sorted(stages)}
    return values, model.config.objective


def label_dataset(
    data: str | Path,
    checkpoint: str | Path,
    epsilon: float | None = None,
    percentile: float | None = None,
    delta: int = DEFAULT_DELTA,
    stage_counts: tuple[int, ...] | None = None,
    out: str | Path | None = None,
    overwrite: bool = False,
    batch_size: int = 256,
    stage_key: str | None = None,
    min_stage_frames: int | None = None,
) -> LabelReport:
    """Write ``advantage`` and ``advantage_value`` into ``data`` (or a labelled copy at ``out``).

    In place, the dataset's :class:`~wam.core.writer_lock.WriterLock` is held while it is rewritten: a
    collection or another labelling of the same dataset meanwhile is refused, naming this one."""
    if out is None:
        with WriterLock(data, "wam-advantage label", create=False):
            return _label(data, checkpoint, epsilon, percentile, delta, stage_counts, None, overwrite,
                          batch_size, stage_key, min_stage_frames)
    return _label(data, checkpoint, epsilon, percentile, delta, stage_counts, out, overwrite, batch_size,
                  stage_key, min_stage_frames)


def _label(data, checkpoint, epsilon, percentile, delta, stage_counts, out, overwrite, batch_size, stage_key,
           min_stage_frames) -> LabelReport:
    from wam.policies.stage_advantage_estimator.stage_targets import load_episode_stages

    if epsilon is None and percentile is None:
        epsilon = 0.0
    stage_key, min_stage_frames = _stage_reading(checkpoint, stage_key, min_stage_frames)
    src = Path(data)
    if out is not None:
        return _label_copy(
            src,
            Path(out),
            checkpoint,
            epsilon,
            percentile,
            delta,
            stage_counts,
            batch_size,
            stage_key,
            min_stage_frames,
        )
    ds = LeRobotDataset(src)
    present = [c for c in (INDICATOR, VALUE) if c in ds.schema.features]
    if present and not overwrite:
        raise DatasetError(f"{src}: already labelled (columns {present}); pass overwrite=True (--overwrite)")
    if len(ds.episode_ids) != len(ds.meta):
        raise DatasetError(f"{src}: some episodes are unreadable; label a dataset whose episodes all read")
    stages = load_episode_stages(ds, stage_counts=stage_counts, stage_key=stage_key, min_run=min_stage_frames)
    values, objective = predict_dataset(checkpoint, ds, stages, delta, batch_size)
    flags, thresholds = indicators(values, stages, epsilon, percentile)
    _write_columns(ds, {INDICATOR: flags, VALUE: values})
    n = sum(len(v) for v in flags.values())
    report = LabelReport(
        dataset=str(src),
        checkpoint=str(Path(checkpoint).resolve()),
        objective=objective,
        delta=delta,
        rule="epsilon" if percentile is None else "percentile",
        epsilon=epsilon if percentile is None else None,
        percentile=percentile,
        episodes=len(flags),
        frames=n,
        positive_fraction=float(sum(v.sum() for v in flags.values()) / max(n, 1)),
        thresholds=thresholds,
        stage_key=stage_key,
        min_stage_frames=min_stage_frames,
        time=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    )
    info = layout.read_info(src)
    for name in (INDICATOR, VALUE):
        info["features"][name] = advantage_feature(name).to_json()
    info["advantage"] = report.to_json()
    layout.write_json(src / layout.INFO, info)  # the commit point
    return report


def _stage_reading(checkpoint: str | Path, stage_key: str | None, min_run: int | None) -> tuple[str, int]:
    """The stage column and flicker merge the estimator was trained with (its config.json), unless given."""
    recipe = Path(checkpoint) / "config.json"
    data = (json.loads(recipe.read_text()).get("data") or {}) if recipe.is_file() else {}
    key = stage_key if stage_key is not None else data.get("stage_key", STAGE_INDEX)
    run = min_run if min_run is not None else int(data.get("min_stage_frames", 1))
    return key, run


def _write_columns(ds: LeRobotDataset, columns: dict[str, dict[int, np.ndarray]]) -> None:
    """Append per-frame float32 columns (per episode ``(T,)``) to every data parquet, then stats.json."""
    root = ds.root
    total = int(ds.columns["index"].max()) + 1 if len(ds.columns["index"]) else 0
    flat = {name: np.full(total, np.nan, np.float32) for name in columns}
    for name, per_ep in columns.items():
        for e, v in per_ep.items():
            start = int(ds.row(e)["dataset_from_index"])
            flat[name][start : start + len(v)] = v
    files = sorted({(int(r["data/chunk_index"]), int(r["data/file_index"])) for r in ds.meta.to_pylist()})
    for c, f in files:
        path = root / ds.info["data_path"].format(chunk_index=c, file_index=f)
        table = pq.read_table(path)
        table = table.drop_columns([n for n in columns if n in table.column_names])
        idx = table.column("index").to_numpy()
        for name in columns:
            vals = flat[name][idx]
            if np.isnan(vals).any():
                raise DatasetError(
                    f"{path}: rows without a label (indices {idx[np.isnan(vals)][:5].tolist()})", path=path
                )
            table = table.append_column(name, pa.array(vals, pa.float32()))
        layout.write_table(path, table)
    stats_path = root / layout.STATS  # merged as JSON: other entries (public datasets' too) kept verbatim
    raw = json.loads(stats_path.read_text()) if stats_path.is_file() else {}
    new = compute_stats(
        {name: [v.reshape(-1, 1) for v in per_ep.values()] for name, per_ep in columns.items()}
    )
    layout.write_json(stats_path, {**raw, **{k: v.to_json() for k, v in new.items()}})


def _label_copy(
    src: Path, out: Path, checkpoint, epsilon, percentile, delta, stage_counts, batch_size, stage_key, min_run
) -> LabelReport:
    if out.exists():
        raise FileExistsError(f"{out} exists; choose a new folder for the labelled copy")
    tmp = out.with_name(f".{out.name}.labelling")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns(layout.STAGING))
    try:
        report = label_dataset(
            tmp,
            checkpoint,
            epsilon,
            percentile,
            delta,
            stage_counts,
            overwrite=True,
            batch_size=batch_size,
            stage_key=stage_key,
            min_stage_frames=min_run,
        )
        report.dataset = str(out)
        info = layout.read_info(tmp)
        info["advantage"] = {**report.to_json(), "source": str(src)}
        layout.write_json(tmp / layout.INFO, info)
        publish_dir(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return report


def summary(report: LabelReport) -> str:
    """A few human-readable lines for the CLI."""
    rule = f"A > {report.epsilon:g}" if report.rule == "epsilon" else f"A >= per-stage p{report.percentile:g}"
    lines = [
        f"labelled {report.episodes} episodes, {report.frames} frames of {report.dataset}",
        f"  estimator: {report.objective} ({report.checkpoint}), delta = {report.delta} frames",
        f"  indicator: {rule}: {100 * report.positive_fraction:.1f}% positive",
        f"  columns: {', '.join(report.columns)}; provenance in meta/info.json['advantage']",
    ]
    if report.rule == "percentile":
        lines += [f"  threshold {k}: {v:+.4f}" for k, v in report.thresholds.items()]
    return "\n".join(lines)
