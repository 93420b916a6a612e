"""Per-call timing of a remote policy: percentiles of server ``infer_ms`` and client round trips.

Episodes evaluated through :class:`~eval.serving.client.RemotePolicy` carry ``timing`` in metrics.json:
``{"infer_ms": [...], "roundtrip_ms": [...]}``, one entry per ``infer`` call (``infer_ms`` is None where
the server reports no ``server_timing``). :func:`summarize` pools them over episodes.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

FIELDS = ("infer_ms", "roundtrip_ms")


def _stats(values: list[float]) -> dict | None:
    if not values:
        return None
    arr = np.asarray(values, dtype=np.float64)
    return {
        "p50": float(np.percentile(arr, 50)),
        "p95": float(np.percentile(arr, 95)),
        "mean": float(arr.mean()),
        "max": float(arr.max()),
    }


def summarize(episodes: Iterable[dict]) -> dict | None:
    """``{"n_calls", "infer_ms": {p50, p95, mean, max} | None, "roundtrip_ms": {...}}``; None: no timing."""
    pooled: dict[str, list[float]] = {f: [] for f in FIELDS}
    found = False
    for ep in episodes:
        timing = ep.get("timing")
        if not timing:
            continue
        found = True
        for f in FIELDS:
            pooled[f].extend(float(v) for v in timing.get(f, []) if v is not None)
    if not found:
        return None
    return {"n_calls": len(pooled["roundtrip_ms"]), **{f: _stats(pooled[f]) for f in FIELDS}}


def format_summary(summary: dict | None) -> str:
    """One line for the console, e.g. ``remote policy, 120 calls: infer p50 12.1 / p95 14.0 ms, ...``."""
    if not summary:
        return ""

    def part(name: str, key: str) -> str:
        s = summary[key]
        return f"{name} p50 {s['p50']:.1f} / p95 {s['p95']:.1f} ms" if s else f"{name} not reported"

    return (
        f"remote policy, {summary['n_calls']} calls: {part('server infer', 'infer_ms')}, "
        f"{part('round trip', 'roundtrip_ms')}"
    )


def round_timing(timing: dict, digits: int = 3) -> dict:
    """The per-episode record with values rounded to ``digits`` decimals of a millisecond (smaller JSON)."""
    return {f: [None if v is None else round(float(v), digits) for v in timing.get(f, [])] for f in FIELDS}
