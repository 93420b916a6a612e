"""The training recipe: one typed schema, YAML files, ``key=value`` overrides, one validation step.

A recipe file is YAML. Its optional ``base:`` key names another recipe (relative to the file) that is
loaded first and deep-merged under it, so the four model variants share one base and differ in a few
lines. ``key=value`` overrides (dotted keys, YAML values: ``optim.lr=3e-4``, ``resume_from=latest``,
``optim.betas=[0.9,0.95]``, ``resume_from=null``) apply after the files. The ``task`` key picks the
:class:`~wam.training.task.Task` whose own dataclasses type the ``model`` and ``data`` sections.

:func:`load_recipe` returns a frozen :class:`Recipe` or raises :class:`ConfigError` naming the key and
its source (file or ``command line``) for an unknown key, a wrong type, a value out of range or a
missing input path — before any model is built or any data is read.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from wam.core.schema import ConfigError, convert, from_dict, missing_paths, to_dict
from wam.training.task import resolve_task

RESUME_KEYWORDS = ("latest", "auto")


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with linear warm-up then a cosine (to ``min_lr_ratio`` x lr) or constant schedule."""

    lr: float = 1e-5
    weight_decay: float = 1e-5
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    grad_clip: float = 1.0  # max global L2 norm; 0 disables clipping
    schedule: Literal["cosine", "constant"] = "cosine"
    warmup_ratio: float = 0.05  # fraction of max_steps spent warming up linearly from 0
    min_lr_ratio: float = 0.0  # cosine floor as a fraction of lr

    def __post_init__(self):
        _check(self.lr > 0, "lr must be > 0")
        _check(self.weight_decay >= 0, "weight_decay must be >= 0")
        _check(all(0 <= b < 1 for b in self.betas), "betas must lie in [0, 1)")
        _check(self.eps > 0, "eps must be > 0")
        _check(self.grad_clip >= 0, "grad_clip must be >= 0 (0 = off)")
        _check(0 <= self.warmup_ratio < 1, "warmup_ratio must lie in [0, 1)")
        _check(0 <= self.min_lr_ratio <= 1, "min_lr_ratio must lie in [0, 1]")


@dataclass(frozen=True)
class EMAConfig:
    """Exponential moving average of the weights, saved as ``checkpoint-STEP/ema/`` (a policy folder)."""

    enabled: bool = False
    decay: float = 0.999
    warmup: bool = True  # effective decay min(decay, (1 + n) / (10 + n)) after n updates

    def __post_init__(self):
        _check(0 < self.decay < 1, "decay must lie in (0, 1)")


@dataclass(frozen=True)
class LoggingConfig:
    tensorboard: bool = True  # OUTPUT_DIR/tensorboard
    wandb: bool = False  # needs `pip install wandb`
    wandb_project: str = "wam"
    run_name: str = ""  # default: the name of output_dir


@dataclass(frozen=True)
class Recipe:
    """A complete, resolved training run. Steps count optimizer updates."""

    task: str  # a policy type ("world_action_model", ...) or "package.module:TaskClass"
    output_dir: str
    max_steps: int
    model: Any = None  # the task's ModelConfig dataclass
    data: Any = None  # the task's DataConfig dataclass
    batch_size: int = 1  # per device, per micro-step
    grad_accum: int = 1  # micro-steps per optimizer step
    mixed_precision: Literal["fp32", "bf16", "fp16"] = "bf16"  # fp32 = no autocast
    gradient_checkpointing: bool = False
    seed: int = 42
    cpu_threads: int = 0  # torch intra-op threads when training on CPU (0 = torch's default)
    save_every: int = 1000
    keep_last: int = 3  # full checkpoints kept (0 = all)
    keep_old_weights: bool = False  # older checkpoints lose trainer_state/ only, not their weights
    log_every: int = 10
    eval_every: int = 0  # validation loss every N steps on the task's validation set (0 = off)
    eval_batches: int = 8
    num_workers: int = 2  # DataLoader worker processes per rank
    resume_from: str | None = None  # a checkpoint folder, "latest" (must exist) or "auto" (if any)
    # how the trained policy is meant to run (an --execution spec, e.g. "sync:4"): every checkpoint's
    # config.json carries it, and wam-eval / wam-serve use it unless --execution is given
    execution: str | None = None
    optim: OptimConfig = field(default_factory=OptimConfig)
    ema: EMAConfig = field(default_factory=EMAConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)

    def __post_init__(self):
        _check(self.max_steps > 0, "max_steps must be > 0")
        _check(self.batch_size > 0, "batch_size must be > 0")
        _check(self.grad_accum > 0, "grad_accum must be > 0")
        _check(self.save_every > 0, "save_every must be > 0")
        _check(self.keep_last >= 0, "keep_last must be >= 0 (0 = keep all)")
        _check(self.log_every > 0, "log_every must be > 0")
        _check(self.eval_every >= 0, "eval_every must be >= 0 (0 = off)")
        _check(self.eval_batches > 0, "eval_batches must be > 0")
        _check(self.num_workers >= 0, "num_workers must be >= 0")
        _check(self.cpu_threads >= 0, "cpu_threads must be >= 0 (0 = torch's default)")
        _check(bool(self.output_dir), "output_dir must not be empty")
        if self.execution is not None:
            from wam.core.execution import make_execution

            make_execution(self.execution)  # an ExecutionConfigError (a ValueError) names what is wrong

    def to_dict(self) -> dict:
        return to_dict(self)


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


def read_yaml(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict:
    """Read a recipe file, resolving its ``base:`` chain (deep merge, the file wins)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"recipe file not found: {path}")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: a recipe must be a mapping of keys, got {type(raw).__name__}")
    base = raw.pop("base", None)
    if base is None:
        return raw
    if not isinstance(base, str):
        raise ConfigError(f"{path}: base must be a path string, got {base!r}")
    base_path = (path.parent / base).resolve()
    if base_path in _seen:
        raise ConfigError(f"{path}: base chain loops back to {base_path}")
    if not base_path.is_file():
        raise ConfigError(f"{path}: base recipe not found: {base_path}")
    return deep_merge(read_yaml(base_path, (*_seen, path.resolve())), raw)


def deep_merge(base: Mapping, top: Mapping) -> dict:
    out = copy.deepcopy(dict(base))
    for k, v in top.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def parse_overrides(items: Sequence[str]) -> list[tuple[str, Any]]:
    """``["a.b=1", "c=x"]`` -> ``[("a.b", 1), ("c", "x")]`` (values parsed as YAML)."""
    out = []
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"command line: override {item!r} is not of the form key=value")
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError as e:
            raise ConfigError(f"command line: {key}: value {text!r} is not valid YAML ({e})") from e
        out.append((key, value))
    return out


def apply_overrides(raw: dict, overrides: Sequence[tuple[str, Any]]) -> dict:
    """Set dotted keys in a nested dict (creating sections as needed); type checks come later."""
    out = copy.deepcopy(raw)
    for key, value in overrides:
        node = out
        parts = key.split(".")
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif not isinstance(child, dict):
                raise ConfigError(f"command line: {key}: {'.'.join(parts[: i + 1])!r} is not a section")
            node = child
        node[parts[-1]] = value
    return out


def build_recipe(raw: Mapping, source: str = "recipe") -> Recipe:
    """Typed :class:`Recipe` from a merged dict (task-specific sections typed by the task)."""
    raw = dict(raw)
    if "task" not in raw:
        raise ConfigError(f"{source}: missing required key 'task'")
    if not isinstance(raw["task"], str):
        raise ConfigError(f"{source}: task must be a string, got {raw['task']!r}")
    try:
        task_cls = resolve_task(raw["task"])
    except (ImportError, AttributeError, ValueError) as e:
        raise ConfigError(f"{source}: task: {e}") from e
    model = convert(task_cls.ModelConfig, raw.pop("model", None) or {}, "model", source)
    data = convert(task_cls.DataConfig, raw.pop("data", None) or {}, "data", source)
    recipe = from_dict(Recipe, raw, "", source)
    object.__setattr__(recipe, "model", model)
    object.__setattr__(recipe, "data", data)
    return recipe


def validate_paths(recipe: Recipe, source: str = "recipe") -> None:
    """Every input path exists and ``resume_from`` is a checkpoint folder or a keyword."""
    problems = [f"{key} = {path!r} ({kind} not found)" for key, path, kind in missing_paths(recipe)]
    r = recipe.resume_from
    if r and r not in RESUME_KEYWORDS and not (Path(r) / "trainer_state").is_dir():
        problems.append(f"resume_from = {r!r} (not a checkpoint folder: no trainer_state/ inside)")
    if problems:
        raise ConfigError(f"{source}: missing input paths: " + "; ".join(problems))


def load_recipe(path: str | Path | None, overrides: Sequence[str] = (), check_paths: bool = True) -> Recipe:
    """Read, merge, override, type-check and validate a recipe. ``path=None``: overrides only."""
    raw = read_yaml(path) if path is not None else {}
    source = f"{path}" if path is not None else "command line"
    parsed = parse_overrides(overrides)
    if parsed:
        source += " + command line" if path is not None else ""
    recipe = build_recipe(apply_overrides(raw, parsed), source)
    if check_paths:
        validate_paths(recipe, source)
    return recipe


def recipe_from_json(path: str | Path) -> Recipe:
    """Rebuild the recipe a checkpoint was trained with (``checkpoint-STEP/config.json``)."""
    path = Path(path)
    return build_recipe(json.loads(path.read_text()), str(path))
