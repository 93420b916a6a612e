"""Shared helpers of the tests/test_merge_*.py modules: a tiny flow-matching MLP policy with the
checkpoint-model contract, its synthetic tasks, and families of fine-tuned candidates.

Contract (:mod:`wam.core.checkpoint_folder`): ``save_pretrained(dir)`` writes ``model.safetensors`` +
``model_config.json`` (with ``model_type``), ``from_pretrained(dir)`` reads them,
``compute_loss(batch, generator=None)`` returns ``{"loss", "loss_action", "loss_video"}``. Batch:
``state (B, 8)``, ``actions (B, H, 7)`` normalised, ``task`` list of B strings. Also holds a frozen
``embed`` layer (identical in every fine-tuned candidate, like a frozen encoder) and an integer buffer,
so merges meet both kinds. ``tests/test_merge_standin.py`` checks the stand-in itself.
"""

from __future__ import annotations

import atexit
import functools
import json
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from data.normalize import compute_stats, save_stats

STATE, ACTION = 8, 7


class TinyFlowPolicy(nn.Module):
    """Velocity field ``v(x_tau, tau, state)`` for ``(B, H, 7)`` chunks; x_tau = (1-tau) x0 + tau x1."""

    model_type = "merge_test_mlp"

    def __init__(self, horizon: int = 4, hidden: int = 64):
        super().__init__()
        self.config = {"horizon": horizon, "hidden": hidden}
        self.embed = nn.Linear(STATE, hidden)
        self.embed.requires_grad_(False)
        self.net = nn.Sequential(
            nn.Linear(hidden + horizon * ACTION + 1, hidden), nn.SiLU(),
            nn.Linear(hidden, hidden), nn.SiLU(),
            nn.Linear(hidden, horizon * ACTION),
        )
        self.register_buffer("version", torch.tensor(3, dtype=torch.int64))

    def forward(self, x: torch.Tensor, tau: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """x ``(B, H, 7)``, tau ``(B,)``, state ``(B, 8)`` -> velocity ``(B, H, 7)``."""
        h = torch.cat([self.embed(state), x.flatten(1), tau[:, None]], dim=1)
        return self.net(h).view_as(x)

    def compute_loss(self, batch: dict, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        x1 = batch["actions"]
        x0 = torch.randn(x1.shape, generator=generator, device=x1.device, dtype=x1.dtype)
        tau = torch.rand(x1.shape[0], generator=generator, device=x1.device, dtype=x1.dtype)
        xt = (1 - tau[:, None, None]) * x0 + tau[:, None, None] * x1
        loss = (self(xt, tau, batch["state"]) - (x1 - x0)).pow(2).mean()
        return {"loss": loss, "loss_action": loss, "loss_video": torch.zeros_like(loss)}

    def save_pretrained(self, folder: str | Path) -> None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        save_file({k: v.contiguous() for k, v in self.state_dict().items()}, folder / "model.safetensors",
                  metadata={"format": "pt"})
        (folder / "model_config.json").write_text(json.dumps({**self.config, "model_type": self.model_type}))

    @classmethod
    def from_pretrained(cls, folder: str | Path) -> TinyFlowPolicy:
        folder = Path(folder)
        cfg = json.loads((folder / "model_config.json").read_text())
        cfg.pop("model_type")
        model = cls(**cfg)
        model.load_state_dict(load_file(folder / "model.safetensors"))
        return model


def task_data(task: int, n: int, horizon: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    """``n`` samples of a synthetic task: states around a task-specific centre, actions a fixed
    task-specific function of the state (plus a little noise)."""
    g = torch.Generator().manual_seed(1000 * task + seed)
    centre = torch.zeros(STATE)
    centre[task % STATE] = 2.0
    state = centre + 0.5 * torch.randn(n, STATE, generator=g)
    mix = torch.randn(STATE, horizon * ACTION, generator=torch.Generator().manual_seed(77 + task))
    actions = torch.tanh(state @ mix / STATE**0.5).view(n, horizon, ACTION)
    actions = actions + 0.05 * torch.randn(n, horizon, ACTION, generator=g)
    return {"state": state, "actions": actions, "task": [f"task {task}"] * n}


def as_batches(data: dict, batch_size: int) -> list[dict]:
    """Split a dict of ``(N, ...)`` tensors / lists into consecutive batches."""
    n = len(data["task"])
    return [{k: v[i : i + batch_size] for k, v in data.items()} for i in range(0, n, batch_size)]


def concat(*parts: dict) -> dict:
    return {k: (torch.cat([p[k] for p in parts]) if isinstance(parts[0][k], torch.Tensor)
                else sum((p[k] for p in parts), [])) for k in parts[0]}


@contextmanager
def one_thread() -> Iterator[None]:
    """Run torch on one thread (tiny models on 2 shared cores: ~20x faster than two threads)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def train(model: TinyFlowPolicy, data: dict, steps: int, lr: float = 3e-3, seed: int = 0,
          batch_size: int = 64) -> TinyFlowPolicy:
    """Plain Adam on the flow-matching loss with random minibatches (fresh draws per step)."""
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=lr)
    g = torch.Generator().manual_seed(seed)
    n = len(data["task"])
    model.train()
    with one_thread():
        for _ in range(steps):
            idx = torch.randint(0, n, (batch_size,), generator=g)
            batch = {"state": data["state"][idx], "actions": data["actions"][idx]}
            loss = model.compute_loss(batch, generator=g)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()
    return model


def save_candidate(model: TinyFlowPolicy, folder: Path, data: dict, recipe: dict | None = None) -> Path:
    """A full checkpoint folder: weights, model config, norm stats of ``data``, recipe, trainer_state."""
    model.save_pretrained(folder)
    flat = {"observation.state": [data["state"].numpy()],
            "action": [data["actions"].reshape(-1, ACTION).numpy()]}
    save_stats(compute_stats(flat, bins=200), folder / "norm_stats.json")
    (folder / "config.json").write_text(json.dumps(recipe or {"name": folder.name}))
    (folder / "trainer_state").mkdir(exist_ok=True)
    return folder


def build_batches(val_data: Path, checkpoint: Path, batch_size: int, max_batches: int,
                  seed: int) -> list[dict]:
    """Batch builder for the CLI's ``--batches``: ``val_data/val.pt`` holds one dict of tensors."""
    data = torch.load(Path(val_data) / "val.pt")
    return as_batches(data, batch_size)[:max_batches]


def make_family(root: Path, n: int, base_steps: int = 300, ft_steps: int = 300, samples: int = 256,
                off_task: int = 0) -> tuple[list[Path], dict]:
    """A shared base trained on tasks 0..n-1, fine-tuned on task i alone for candidate i.

    ``off_task`` extra candidates are fine-tuned (longer, faster) on a task absent from the held-out
    data: poor candidates a search should learn to leave out. Returns the candidate folders and the
    held-out data (fresh samples of tasks 0..n-1).
    """
    torch.manual_seed(0)
    subsets = [task_data(i, samples) for i in range(n)]
    base = train(TinyFlowPolicy(), concat(*subsets), base_steps, seed=0)
    jobs = [(sub, ft_steps, 3e-3) for sub in subsets]
    jobs += [(task_data(n + k, samples), 3 * ft_steps, 1e-2) for k in range(off_task)]
    folders = []
    for i, (sub, steps, lr) in enumerate(jobs):
        m = TinyFlowPolicy()
        m.load_state_dict(base.state_dict())
        train(m, sub, steps, lr=lr, seed=i + 1)
        folders.append(save_candidate(m, root / f"cand{i}", sub, {"name": f"cand{i}", "subset": i}))
    held_out = concat(*[task_data(i, 64, seed=99) for i in range(n)])
    return folders, held_out


@functools.cache
def cached_family(n: int, off_task: int = 0) -> tuple[list[Path], dict]:
    """:func:`make_family` built once per test process, in a temporary folder removed at exit."""
    root = Path(tempfile.mkdtemp(prefix="merge_family_"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    return make_family(root, n, off_task=off_task)
