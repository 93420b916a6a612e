"""Typed conversion between plain dicts (YAML, JSON) and frozen config dataclasses.

The one schema of the project: training recipes (:mod:`wam.training.recipe`) and every model's
``model_config.json`` (:mod:`wam.core.pretrained`) are read through it. One function, :func:`from_dict`, turns
a nested mapping into a nested dataclass, checking every key
and every type on the way; errors name the full dotted key (``optim.lr``) and the source (file or
command line). Supported field types: ``bool``, ``int``, ``float``, ``str``, ``Literal[...]``,
``X | None``, ``tuple[T, ...]`` / ``tuple[A, B]``, ``list[T]``, ``dict[str, T]``, ``Any`` and nested
dataclasses. A dataclass may validate itself in ``__post_init__`` by raising ``ValueError``; the
message is prefixed with the key of that dataclass.

Fields whose metadata holds ``{"path": "file" | "dir" | "any"}`` name inputs that must exist; the
recipe loader checks them (:func:`missing_paths`) before any compute.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, Union


class ConfigError(ValueError):
    """A config (a recipe file, an override, a model_config.json) is invalid; the message names the key and
    its source."""


def input_path(default: str = "", kind: str = "any") -> Any:
    """A dataclass field holding an input path that must exist (``kind``: "file", "dir" or "any")."""
    if kind not in ("file", "dir", "any"):
        raise ValueError(f"input_path kind must be 'file', 'dir' or 'any', not {kind!r}")
    return dataclasses.field(default=default, metadata={"path": kind})


def from_dict(cls: type, raw: Any, where: str = "", source: str = "recipe", require_all: bool = False) -> Any:
    """Build dataclass ``cls`` from mapping ``raw``; unknown keys, wrong types and missing keys raise.

    Every unknown key and every missing one is named in one error. ``require_all``: every field is
    required, defaults included, in nested dataclasses too (a stored config must say everything it means).
    """
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{source}: {where or 'recipe'} must be a mapping, got {type(raw).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in raw if k not in fields]
    if unknown:
        named = []
        for key in unknown:
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f" (did you mean {_join(where, close[0])!r}?)" if close else ""
            named.append(repr(_join(where, key)) + hint)
        raise ConfigError(
            f"{source}: unknown key{'s' if len(named) > 1 else ''} {', '.join(named)}; "
            f"known keys{' of ' + repr(where) if where else ''}: {sorted(fields)}"
        )
    has_default = {n for n, f in fields.items()
                   if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING}
    missing = [_join(where, n) for n in fields if n not in raw and (require_all or n not in has_default)]
    if missing:
        keys = ", ".join(repr(k) for k in missing)
        raise ConfigError(f"{source}: missing required key{'s' if len(missing) > 1 else ''} {keys}")
    kwargs = {name: convert(hints[name], raw[name], _join(where, name), source, require_all)
              for name in fields if name in raw}
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as e:
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"{source}: {where or 'recipe'}: {e}") from e


def convert(tp: Any, value: Any, key: str, source: str, require_all: bool = False) -> Any:
    """Check / convert one value against type ``tp``; errors name ``key``. A float must be finite."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return convert(option, value, key, source, require_all)
            except ConfigError as e:
                errors.append(str(e))
        if len(errors) == 1:
            raise ConfigError(errors[0])
        raise ConfigError(f"{source}: {key}: {value!r} matches none of {tp}")
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{source}: {key} must be one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(value) and isinstance(value, tp):
            return value
        return from_dict(tp, value, key, source, require_all)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{source}: {key} must be a list, got {type(value).__name__} {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{source}: {key} must have {len(args)} items, got {len(value)}")
            pairs = enumerate(zip(args, value, strict=True))
            items = [convert(a, v, f"{key}[{i}]", source, require_all) for i, (a, v) in pairs]
        else:
            item_tp = args[0] if args else Any
            items = [convert(item_tp, v, f"{key}[{i}]", source, require_all) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: {key} must be a mapping, got {type(value).__name__}")
        val_tp = args[1] if len(args) == 2 else Any
        return {str(k): convert(val_tp, v, f"{key}.{k}", source, require_all) for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{source}: {key} must be true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ConfigError(f"{source}: {key} must be an integer, got {value!r}")
    if tp is float:
        number = None
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            number = float(value)
        elif isinstance(value, str):  # YAML 1.1 reads "1e-5" as a string
            with contextlib.suppress(ValueError):
                number = float(value)
        if number is None:
            raise ConfigError(f"{source}: {key} must be a number, got {value!r}")
        if not math.isfinite(number):
            raise ConfigError(f"{source}: {key} must be a finite number, got {value!r}")
        return number
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{source}: {key} must be a string, got {type(value).__name__} {value!r}")
    raise TypeError(f"schema: unsupported field type {tp!r} at {key}")


def to_dict(obj: Any) -> Any:
    """Dataclass (nested) -> plain JSON/YAML-ready structures (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def missing_paths(obj: Any, where: str = "") -> list[tuple[str, str, str]]:
    """``(key, path, kind)`` for every non-empty ``input_path`` field whose path does not exist."""
    from pathlib import Path

    out = []
    if not (dataclasses.is_dataclass(obj) and not isinstance(obj, type)):
        return out
    for f in dataclasses.fields(obj):
        value, key = getattr(obj, f.name), _join(where, f.name)
        kind = f.metadata.get("path")
        if kind and value:
            p = Path(value).expanduser()
            ok = p.is_file() if kind == "file" else p.is_dir() if kind == "dir" else p.exists()
            if not ok:
                out.append((key, str(value), kind))
        elif dataclasses.is_dataclass(value):
            out.extend(missing_paths(value, key))
        elif isinstance(value, (tuple, list)):  # e.g. the parts of a training mixture
            for i, item in enumerate(value):
                out.extend(missing_paths(item, f"{key}[{i}]"))
    return out


def _join(where: str, key: Any) -> str:
    return f"{where}.{key}" if where else str(key)
