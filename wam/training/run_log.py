"""Training metrics: a window of per-step losses reduced across ranks, and the run's writers.

``OUTPUT_DIR/metrics.jsonl`` holds one JSON object per logged step (``step``, ``loss``, the other
losses, ``lr``, ``grad_norm``, ``samples_per_s``, ...). Lines are appended and flushed one at a time; on
resume from step S the file is rewritten (atomically) to the lines with ``step <= S``, which also drops
a line half-written by a crash. TensorBoard events go to ``OUTPUT_DIR/tensorboard`` (events after S
purged on resume); W&B is optional.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from wam.core.fileio import atomic_write, write_json_atomic


class LossWindow:
    """Sums of each loss over the optimizer steps since the last log (kept on the device, no syncs)."""

    def __init__(self) -> None:
        self.sums: dict[str, torch.Tensor] = {}
        self.count = 0

    def add(self, losses: Mapping[str, torch.Tensor], weight: float = 1.0) -> None:
        for k, v in losses.items():
            v = v.detach().double() * weight
            self.sums[k] = self.sums[k] + v if k in self.sums else v

    def reduce(self, accelerator) -> dict[str, float]:
        """Mean over steps and ranks (a collective: every rank must call it)."""
        if not self.sums or self.count == 0:
            return {}
        keys = sorted(self.sums)
        device = accelerator.device
        packed = torch.stack([self.sums[k].to(device) for k in keys] + [
            torch.tensor(float(self.count), dtype=torch.float64, device=device)])
        packed = accelerator.reduce(packed, reduction="sum")
        count = float(packed[-1])
        return {k: float(packed[i]) / count for i, k in enumerate(keys)}

    def clear(self) -> None:
        self.sums, self.count = {}, 0

    def state_dict(self) -> dict:
        return {"sums": {k: float(v) for k, v in self.sums.items()}, "count": self.count}

    def load_state_dict(self, state: Mapping, device: torch.device) -> None:
        self.sums = {k: torch.tensor(v, dtype=torch.float64, device=device) for k, v in state["sums"].items()}
        self.count = int(state["count"])


def truncate_metrics(path: Path, last_step: int) -> int:
    """Keep the lines of ``path`` with ``step <= last_step`` (atomically); returns the lines kept."""
    if not path.is_file():
        return 0
    kept = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get("step"), int) and rec["step"] <= last_step:
            kept.append(line)
    atomic_write(path, "".join(line + "\n" for line in kept))
    return len(kept)


def read_metrics(path: str | Path) -> list[dict]:
    """Every complete record of a ``metrics.jsonl`` file."""
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


class RunWriters:
    """metrics.jsonl + TensorBoard + optional W&B, on the main process only."""

    def __init__(self, out: Path, resume_step: int, *, tensorboard: bool, wandb: bool, wandb_project: str,
                 run_name: str, config: Mapping[str, Any]):
        self.path = out / "metrics.jsonl"
        truncate_metrics(self.path, resume_step)
        self._file = open(self.path, "a")  # noqa: SIM115 -- held open for the run, closed in close()
        self._tb = self._wandb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            purge = resume_step + 1 if resume_step else None  # drop events logged after the checkpoint
            self._tb = SummaryWriter(str(out / "tensorboard"), purge_step=purge)
        if wandb:
            self._wandb = _init_wandb(out, wandb_project, run_name, config)

    def write(self, record: Mapping[str, Any]) -> None:
        self._file.write(json.dumps(dict(record)) + "\n")
        self._file.flush()
        step = int(record["step"])
        scalars = {k: v for k, v in record.items() if k != "step" and isinstance(v, (int, float))}
        if self._tb is not None:
            for k, v in scalars.items():
                self._tb.add_scalar(k if "/" in k else f"train/{k}", v, step)
        if self._wandb is not None:
            self._wandb.log(scalars, step=step)

    def sync(self) -> None:
        """Make everything written so far durable (called with each checkpoint)."""
        self._file.flush()
        os.fsync(self._file.fileno())
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        self.sync()
        self._file.close()
        if self._tb is not None:
            self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()


def _init_wandb(out: Path, project: str, name: str, config: Mapping[str, Any]):
    try:
        import wandb
    except ImportError as e:
        raise ImportError("logging.wandb=true needs the wandb package: pip install 'wam[wandb]'") from e
    id_file = out / "wandb_id.json"
    run_id = json.loads(id_file.read_text())["id"] if id_file.is_file() else wandb.util.generate_id()
    write_json_atomic(id_file, {"id": run_id})
    return wandb.init(project=project, name=name, id=run_id, resume="allow", dir=str(out),
                      config=dict(config))
