"""Draw an attention mask as a PNG, in [WAM-AC]'s reading order (per block: c, h, v, s, a).

A filled (dark) cell means the row token attends to the column token, as in [WAM-AC] Figure 1.
"""

from __future__ import annotations

from pathlib import Path

import torch

from wam.core.fileio import atomic_write
from wam.policies.world_action_model.token_layout import Kind, TokenLayout

_LETTER = {Kind.CTX: "c", Kind.HIST: "h", Kind.STATE: "s", Kind.VIDEO: "v", Kind.ACTION: "a"}
_ORDER_IN_BLOCK = {Kind.CTX: 0, Kind.HIST: 1, Kind.VIDEO: 2, Kind.STATE: 3, Kind.ACTION: 4}


def display_order(layout: TokenLayout) -> torch.Tensor:
    """``(S,)`` permutation: for each block i, CTX_i, HIST_i, VIDEO_i, STATE_i, ACTION_i."""
    key = [
        (int(b), _ORDER_IN_BLOCK[Kind(int(k))], t)
        for t, (k, b) in enumerate(zip(layout.kind.tolist(), layout.block.tolist(), strict=True))
    ]
    return torch.tensor([t for *_, t in sorted(key)], dtype=torch.long)


def group_labels(layout: TokenLayout, order: torch.Tensor) -> list[tuple[int, int, str]]:
    """Runs of equal (kind, block) along ``order``: ``(start, stop, label)`` with labels like ``v0``."""
    kinds, blocks = layout.kind[order].tolist(), layout.block[order].tolist()
    runs: list[tuple[int, int, str]] = []
    start = 0
    for t in range(1, len(kinds) + 1):
        if t == len(kinds) or (kinds[t], blocks[t]) != (kinds[start], blocks[start]):
            kind = Kind(kinds[start])
            label = f"{_LETTER[kind]}{blocks[start]}"
            runs.append((start, t, label))
            start = t
    return runs


def save_mask_png(mask: torch.Tensor, layout: TokenLayout, path: str | Path, title: str = "") -> Path:
    """Write ``mask`` ``(S, S) bool`` for ``layout`` to ``path`` (PNG) and return the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if mask.shape != (layout.size, layout.size):
        raise ValueError(f"mask has shape {tuple(mask.shape)}; expected ({layout.size}, {layout.size})")
    order = display_order(layout)
    shown = mask[order][:, order].float().cpu().numpy()
    runs = group_labels(layout, order)
    fig, ax = plt.subplots(figsize=(7, 7), dpi=120)
    ax.imshow(shown, cmap="Greys", vmin=0, vmax=1, interpolation="nearest")
    for start, _, _ in runs[1:]:
        ax.axhline(start - 0.5, color="tab:red", lw=0.4)
        ax.axvline(start - 0.5, color="tab:red", lw=0.4)
    centers = [(a + b - 1) / 2 for a, b, _ in runs]
    names = [label for *_, label in runs]
    ax.set_xticks(centers, names, rotation=90, fontsize=6)
    ax.set_yticks(centers, names, fontsize=6)
    ax.set_xlabel("key (attended to)")
    ax.set_ylabel("query")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return path
