"""Figures and tables of the studies of :mod:`eval.studies`, drawn from a study folder's finished cells.

:func:`write_study_outputs` reads ``OUT/study.json`` and every cell's ``metrics.json`` and writes, into
``OUT``: ``study.md`` (one row per cell: settings, SR, progress, jerk, EE-osc, energy, U_a, N; plus the
study's own table) and the study's figure:

* ``latency.png``: success rate vs ``d`` per suite (one line per execution policy); below, jerk,
  EE-osc and energy vs ``d`` on the first suite ([LIBERO-LQ] Fig. 2);
* ``continuation.png``: success rate against jerk per suite, RTC retain vs release, naive async as
  dashed reference lines ([LIBERO-LQ] Fig. 1 / 3);
* ``staleness.png``: success-rate heat maps over staleness ``S`` (rows) and offset ``k`` (columns) per
  suite ([Staleness] Fig. 3);
* ``matched_budget.png`` and its table in ``study.md``: chunk-forced ``k = H - e`` (and, for H > 8,
  ``k = 8 - e``, [Staleness]'s) against decoupled ``k = min(S, 4)`` per ``(e, S)`` row, with the numbers
  of [Staleness] Table 2 beside ours.

Cells without results yet are left out (a partial study draws what it has); a cell's value is the
suite's pooled success rate (%) and its quality aggregate (:mod:`eval.metrics`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eval.report import SUITE_LABEL, _save
from eval.studies import PAPER_CHUNK, TABLE2, load_study
from wam.core.fileio import atomic_write


def cell_values(cell: dict, doc: dict | None) -> dict | None:
    """SR / progress (%) and quality of a finished cell, or None."""
    if doc is None or cell["suite"] not in doc.get("suites", {}):
        return None
    s = doc["suites"][cell["suite"]]
    q = s.get("quality") or {}
    return {
        "sr": 100.0 * s["success_rate"],
        "progress": 100.0 * s["overall_mean_progress"],
        "n": s["n_episodes"],
        **{k: q.get(k) for k in ("jerk", "ee_osc", "energy", "accel_uniformity", "accel_uniformity_deg",
                                 "path_length")},
    }


def _fmt(v, scale=1.0, f="{:.2f}") -> str:
    return "–" if v is None else f.format(v * scale)


def cells_table(manifest: dict, docs: dict) -> str:
    head = (
        "| cell | execution | d | S | SR % | Pr % | jerk (m/s³) | EE-osc (mm) | energy (J) "
        "| U_a (10³ deg²/s⁴) | U_a (1e-6 rad²/step⁴) | N |"
    )
    lines = [head, "|" + "---|" * 12]
    for c in manifest["cells"]:
        v = cell_values(c, docs.get(c["key"]))
        if v is None:
            continue
        lines.append(
            f"| {c['key']} | {c['execution']} | {c['delay']} | {c['staleness']} | {v['sr']:.1f} | "
            f"{v['progress']:.1f} | {_fmt(v['jerk'])} | {_fmt(v['ee_osc'], 1e3)} | "
            f"{_fmt(v['energy'], 1, '{:.1f}')} | {_fmt(v['accel_uniformity_deg'], 1, '{:.1f}')} | "
            f"{_fmt(v['accel_uniformity'], 1e6)} | {v['n']} |"
        )
    return "\n".join(lines)


def _matched_protocols(rows: dict) -> tuple[str, ...]:
    """The matched-budget protocols present in ``rows`` (``{row: {protocol: ...}}``), in column order."""
    if any("chunk_paper" in r for r in rows.values()):  # H > [Staleness]'s K: its offset beside ours
        return ("chunk", "chunk_paper", "decoupled")
    return ("chunk", "decoupled")


def matched_budget_table(manifest: dict, docs: dict) -> str:
    rows: dict[tuple[str, int, int], dict] = {}
    for c in manifest["cells"]:
        v = cell_values(c, docs.get(c["key"]))
        if v is None:
            continue
        lab = c["labels"]
        rows.setdefault((c["suite"], lab["e"], lab["S"]), {})[lab["protocol"]] = (lab["k"], v["sr"], v["n"])
    protocols = _matched_protocols(rows)
    names = {"chunk": "chunk", "chunk_paper": f"chunk (paper K = {PAPER_CHUNK})", "decoupled": "decoupled"}
    gap_of = "chunk_paper" if "chunk_paper" in protocols else "chunk"
    head = "| suite | (e, S) | " + " | ".join(f"{names[p]} k | {names[p]} SR %" for p in protocols)
    head += f" | gap (decoupled - {names[gap_of]}) | paper chunk / decoupled / gap |"
    lines = [head, "|" + "---|" * (2 * len(protocols) + 4)]
    for (suite, e, S), r in sorted(rows.items()):
        cols = []
        for proto in protocols:
            k, sr, _ = r.get(proto, (None, None, 0))
            cols.append(f"{_fmt(k, 1, '{}')} | {_fmt(sr, 1, '{:.1f}')}")
        base, dsr = r.get(gap_of, (None, None, 0))[1], r.get("decoupled", (None, None, 0))[1]
        gap = None if base is None or dsr is None else dsr - base
        paper = TABLE2.get((e, S))
        ptxt = "–" if paper is None else f"{paper[0]:.1f} / {paper[1]:.1f} / {paper[1] - paper[0]:+.1f}"
        lines.append(
            f"| {SUITE_LABEL.get(suite, suite)} | ({e}, {S}) | " + " | ".join(cols)
            + f" | {_fmt(gap, 1, '{:+.1f}')} | {ptxt} |"
        )
    return "\n".join(lines)


def _suites(manifest: dict) -> list[str]:
    return list(dict.fromkeys(c["suite"] for c in manifest["cells"]))


_STYLES = [
    {"marker": m, "linestyle": ls, "markersize": 5}
    for m, ls in zip("osv^DPX", ("-", "--", "-.", ":", "-", "--", "-."), strict=True)
]


def latency_figure(manifest: dict, docs: dict, path: Path) -> Path:
    import matplotlib.pyplot as plt

    suites = _suites(manifest)
    policies = list(dict.fromkeys(c["labels"]["policy"] for c in manifest["cells"]))
    ncols = max(len(suites), 3)
    fig, axes = plt.subplots(2, ncols, figsize=(3.6 * ncols, 6.4), squeeze=False)
    series: dict[tuple[str, str], list[tuple[int, dict]]] = {}
    for c in manifest["cells"]:
        v = cell_values(c, docs.get(c["key"]))
        if v is not None:
            series.setdefault((c["suite"], c["labels"]["policy"]), []).append((c["delay"], v))
    style = {
        pol: _STYLES[i % len(_STYLES)] for i, pol in enumerate(policies)
    }  # overlapping lines stay visible
    for j, suite in enumerate(suites):
        ax = axes[0, j]
        for pol in policies:
            pts = sorted(series.get((suite, pol), []), key=lambda p: p[0])
            if pts:
                ax.plot([d for d, _ in pts], [v["sr"] for _, v in pts], label=pol, **style[pol])
        ax.set_title(f"{SUITE_LABEL.get(suite, suite)}: success", fontsize=9)
        ax.set_xlabel("d (steps)")
        ax.set_ylim(-3, 103)
    for j in range(len(suites), ncols):
        axes[0, j].axis("off")
    axes[0, 0].set_ylabel("success rate (%)")
    axes[0, 0].legend(fontsize=7)
    first = suites[0] if suites else None
    for j, (key, title, scale) in enumerate(
        (("jerk", "jerk (m/s³)", 1.0), ("ee_osc", "EE-osc (mm)", 1e3), ("energy", "energy (J)", 1.0))
    ):
        ax = axes[1, j]
        for pol in policies:
            pts = sorted(series.get((first, pol), []), key=lambda p: p[0])
            pts = [(d, v[key]) for d, v in pts if v[key] is not None]
            if pts:
                ax.plot([d for d, _ in pts], [x * scale for _, x in pts], label=pol, **style[pol])
        ax.set_title(f"{SUITE_LABEL.get(first, first)}: {title}", fontsize=9)
        ax.set_xlabel("d (steps)")
    for j in range(3, ncols):
        axes[1, j].axis("off")
    return _save(fig, path)


def continuation_figure(manifest: dict, docs: dict, path: Path) -> Path:
    import matplotlib.pyplot as plt

    suites = _suites(manifest)
    fig, axes = plt.subplots(1, len(suites), figsize=(4.2 * len(suites), 3.8), squeeze=False)
    for ax, suite in zip(axes[0], suites, strict=True):
        for c in manifest["cells"]:
            v = cell_values(c, docs.get(c["key"])) if c["suite"] == suite else None
            if v is None or v["jerk"] is None:
                continue
            label = c["labels"]["policy"]
            if label == "naive_async":
                ax.axhline(v["sr"], ls="--", color="gray", lw=1, label="naive async")
                ax.axvline(v["jerk"], ls="--", color="gray", lw=1)
            else:
                ax.scatter([v["jerk"]], [v["sr"]], s=50, label=label)
                ax.annotate(
                    f"{v['sr']:.0f}%",
                    (v["jerk"], v["sr"]),
                    fontsize=8,
                    xytext=(4, 4),
                    textcoords="offset points",
                )
        ax.set_xlabel("jerk (m/s³)")
        ax.set_ylabel("success rate (%)")
        ax.set_title(f"{SUITE_LABEL.get(suite, suite)}: continuation retained vs released", fontsize=9)
        ax.legend(fontsize=7)
    return _save(fig, path)


def staleness_figure(manifest: dict, docs: dict, path: Path) -> Path:
    import matplotlib.pyplot as plt

    suites = _suites(manifest)
    S_vals = sorted({c["labels"]["S"] for c in manifest["cells"]})
    k_vals = sorted({c["labels"]["k"] for c in manifest["cells"]})
    fig, axes = plt.subplots(1, len(suites), figsize=(5.0 * len(suites), 4.4), squeeze=False)
    for ax, suite in zip(axes[0], suites, strict=True):
        grid = np.full((len(S_vals), len(k_vals)), np.nan)
        for c in manifest["cells"]:
            v = cell_values(c, docs.get(c["key"])) if c["suite"] == suite else None
            if v is not None:
                grid[S_vals.index(c["labels"]["S"]), k_vals.index(c["labels"]["k"])] = v["sr"]
        im = ax.imshow(grid, vmin=0, vmax=100, cmap="viridis", origin="lower", aspect="auto")
        for (i, j), x in np.ndenumerate(grid):
            if np.isfinite(x):
                ax.text(j, i, f"{x:.0f}", ha="center", va="center", fontsize=7, color="w" if x < 60 else "k")
        ax.set_xticks(range(len(k_vals)), k_vals)
        ax.set_yticks(range(len(S_vals)), S_vals)
        ax.set_xlabel("offset k")
        ax.set_ylabel("staleness S")
        ax.set_title(f"{SUITE_LABEL.get(suite, suite)}: success (%), e = 1", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    return _save(fig, path)


def matched_budget_figure(manifest: dict, docs: dict, path: Path) -> Path:
    import matplotlib.pyplot as plt

    rows: dict[tuple[int, int], dict] = {}
    for c in manifest["cells"]:
        v = cell_values(c, docs.get(c["key"]))
        if v is not None:
            rows.setdefault((c["labels"]["e"], c["labels"]["S"]), {})[c["labels"]["protocol"]] = v["sr"]
    keys = [k for k in TABLE2 if k in rows] + sorted(set(rows) - set(TABLE2))
    fig, ax = plt.subplots(figsize=(max(5, 1.0 * len(keys) + 2), 3.6))
    x = np.arange(len(keys))
    labels = {
        "chunk": "chunk k = H - e",
        "chunk_paper": f"chunk k = {PAPER_CHUNK} - e (paper's K)",
        "decoupled": "decoupled k = min(S, 4)",
    }
    protocols = _matched_protocols(rows)
    width = 0.8 / len(protocols)
    for i, proto in enumerate(protocols):
        offset = (i - (len(protocols) - 1) / 2) * width
        ax.bar(x + offset, [rows[k].get(proto, np.nan) for k in keys], width, label=labels[proto])
    ax.set_xticks(x, [f"e={e}, S={S}" for e, S in keys], fontsize=8, rotation=20)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    ax.set_title("matched budget (same e, same compute)", fontsize=9)
    return _save(fig, path)


FIGURES = {
    "latency": latency_figure,
    "continuation": continuation_figure,
    "staleness": staleness_figure,
    "matched_budget": matched_budget_figure,
}


def write_study_outputs(out: str | Path) -> list[Path]:
    """Write ``study.md`` and the study's figure into ``out`` (module docstring); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out)
    manifest, docs = load_study(out)
    name = manifest["study"]
    parts = [
        f"# Study `{name}`: policy `{manifest['policy']}`, H = {manifest['horizon']}",
        "",
        f"suites {manifest['suites']}, tasks {manifest['tasks']}, {manifest['trials']} trial(s) per task; "
        f"{len(docs)} of {len(manifest['cells'])} cells have results.",
        "",
        cells_table(manifest, docs),
    ]
    if name == "matched_budget":
        parts += ["", matched_budget_table(manifest, docs)]
    if manifest.get("dropped"):
        parts += ["", "Left out:", *(f"- {d}" for d in manifest["dropped"])]
    written = [atomic_write(out / "study.md", "\n".join(parts) + "\n")]
    if docs:
        written.append(FIGURES[name](manifest, docs, out / f"{name}.png"))
    return written
