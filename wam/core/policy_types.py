"""The policy-type registry: one registration per ``model_type`` names its model, policy, task and example.

A *policy type* (the world-action model, the privileged-state flow policy, the stage-advantage estimator,
...) is one folder of :mod:`wam.policies` named after its ``model_type``, holding its config, model,
inference policy and training task. It is registered once, by a :class:`PolicyType` in the folder's
``__init__.py``::

    POLICY_TYPE = PolicyType(
        name="state_flow_policy",   # model_config.json's "model_type" and a recipe's "task:"
        model="wam.policies.state_flow_policy.model:StateFlowModel",
        policy="wam.policies.state_flow_policy.policy:StateFlowPolicy.from_checkpoint",
        task="wam.policies.state_flow_policy.task:StateFlowTask",
        tiny_checkpoint="wam.policies.state_flow_policy.tiny:write_tiny_checkpoint",
    )

and named once under the ``wam.policy_types`` entry-point group of ``pyproject.toml``::

    [project.entry-points."wam.policy_types"]
    state_flow_policy = "wam.policies.state_flow_policy:POLICY_TYPE"

That is how this layer finds the types without holding an import string of a layer above it: the
registry reads the installed distribution's entry points (``pip install -e .`` after adding one), so a
package outside this repository registers its own types the same way; :func:`register_policy_type` adds
one at run time (tests, notebooks). Import strings are resolved on use, so reading the registry loads
no model code, and every failure names the string and the role it plays.

The pieces a registration names:

* ``model``: ``"module:Class"`` with ``from_pretrained(folder, **kwargs)`` (``wam-merge`` also calls
  ``compute_loss(batch)`` when a checkpoint carries no recipe);
* ``policy``: ``"module:callable"`` taking ``(folder, **options)`` and returning a
  :class:`~wam.core.policy_interface.Policy`; the options are what ``--policy CKPT?key=value`` sets
  (:func:`policy_options`). None for a type that is not a policy (the advantage estimator);
* ``task``: ``"module:Class"``, the :class:`wam.training.task.Task` that trains it;
* ``tiny_checkpoint``: ``"module:function"`` writing a tiny random checkpoint of the type into a folder
  and returning an observation its policy accepts (None for a non-policy): what the contract tests run
  over every registration (``tests/test_policy_types.py``).
"""

from __future__ import annotations

import inspect
import typing
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

from wam.core.checkpoint_folder import MODEL_CONFIG, model_type_of
from wam.core.resolve import resolve

if TYPE_CHECKING:
    from wam.core.policy_interface import Policy

ENTRY_POINT_GROUP = "wam.policy_types"
_UnionType = type(int | None)


class PolicyTypeError(ValueError):
    """An unknown type, a registration that does not load, or options its policy does not take."""


@dataclass(frozen=True)
class PolicyType:
    """One registration (module docstring): the type's name and import strings, resolved on use."""

    name: str
    model: str
    task: str | None = None
    policy: str | None = None
    tiny_checkpoint: str | None = None

    def __post_init__(self) -> None:
        if not self.name or not self.name.isidentifier():
            raise PolicyTypeError(f"policy type name {self.name!r}: expected a Python identifier")

    def model_class(self) -> Any:
        return resolve(self.model, f"model class of policy type {self.name!r}")

    def task_class(self) -> Any:
        if self.task is None:
            raise PolicyTypeError(f"policy type {self.name!r} registers no training task")
        return resolve(self.task, f"training task of policy type {self.name!r}")

    def policy_loader(self) -> Any:
        if self.policy is None:
            raise PolicyTypeError(f"policy type {self.name!r} is not a policy (it registers no loader)")
        return resolve(self.policy, f"policy loader of policy type {self.name!r}")


_RUNTIME: dict[str, PolicyType] = {}
_INSTALLED: dict[str, PolicyType] | None = None


def _installed() -> dict[str, PolicyType]:
    """The registrations of the installed entry points (read once per process)."""
    global _INSTALLED
    if _INSTALLED is None:
        found: dict[str, PolicyType] = {}
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            try:
                entry = ep.load()
            except Exception as e:  # an entry point that does not import names itself
                where = f"entry point {ep.name} = {ep.value!r} ({ENTRY_POINT_GROUP})"
                raise PolicyTypeError(f"{where}: {e}") from e
            if not isinstance(entry, PolicyType) or entry.name != ep.name:
                raise PolicyTypeError(
                    f"entry point {ep.name} = {ep.value!r} ({ENTRY_POINT_GROUP}) must name a PolicyType "
                    f"called {ep.name!r}, got {entry!r}"
                )
            found[ep.name] = entry
        _INSTALLED = found
    return _INSTALLED


def policy_types() -> dict[str, PolicyType]:
    """Every registered type by name: the installed entry points, then the run-time registrations."""
    return {**_installed(), **_RUNTIME}


def register_policy_type(entry: PolicyType) -> None:
    """Register ``entry`` for this process; a second registration of a name must be identical."""
    old = policy_types().get(entry.name)
    if old is not None and old != entry:
        raise PolicyTypeError(f"policy type {entry.name!r} is already registered as {old}; refusing {entry}")
    _RUNTIME[entry.name] = entry


def unregister_policy_type(name: str) -> None:
    """Drop a run-time registration (installed entry points stay)."""
    _RUNTIME.pop(name, None)


def get_policy_type(name: str, where: str | Path | None = None) -> PolicyType:
    """The registration called ``name``; an unknown one is a :class:`PolicyTypeError` naming ``where``."""
    types = policy_types()
    if name not in types:
        raise PolicyTypeError(
            f"{f'{where}: ' if where else ''}unknown policy type {name!r}; registered: {sorted(types)} "
            f"(a type registers under [project.entry-points.\"{ENTRY_POINT_GROUP}\"] in pyproject.toml; "
            "reinstall the package after adding one)"
        )
    return types[name]


def policy_type_of(folder: str | Path) -> PolicyType:
    """The registration of checkpoint ``folder`` (its ``model_config.json``'s ``model_type``)."""
    return get_policy_type(model_type_of(folder), Path(folder) / MODEL_CONFIG)


def load_model(folder: str | Path, **kwargs: Any) -> Any:
    """The model stored in ``folder``: ``Class.from_pretrained(folder, **kwargs)`` of its type."""
    return policy_type_of(folder).model_class().from_pretrained(folder, **kwargs)


def callable_options(fn: Any, skip: int = 0) -> dict[str, Any]:
    """``name -> annotated type`` of the keyword arguments ``fn`` takes, after its first ``skip``."""
    try:
        hints = typing.get_type_hints(fn)
    except Exception:  # an annotation that does not evaluate here: treat the option as a string
        hints = {}
    params = list(inspect.signature(fn).parameters.values())[skip:]
    kinds = (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    return {p.name: hints.get(p.name, str) for p in params if p.kind in kinds}


def policy_options(folder: str | Path) -> dict[str, Any]:
    """``name -> type`` of the options the policy loader of ``folder``'s type takes (after the folder)."""
    return callable_options(policy_type_of(folder).policy_loader(), skip=1)


def parse_option(tp: Any, text: str, key: str) -> Any:
    """The string ``text`` of option ``key`` as a value of the annotated type ``tp``.

    bool (``true|false|1|0|yes|no``), int, float, str, ``Literal[...]`` and ``X | None`` (``none``)
    parse; another type (a dtype, a tuple) cannot be set from a spec and is a :class:`PolicyTypeError`.
    """
    options = typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, _UnionType) else (tp,)
    if text.lower() in ("none", "null") and type(None) in options:
        return None
    for opt in sorted((o for o in options if o is not type(None)), key=_parse_order):
        if opt is bool:
            flag = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
            if text.lower() in flag:
                return flag[text.lower()]
        elif opt in (int, float):
            try:
                return opt(text)
            except ValueError:
                continue
        elif typing.get_origin(opt) is typing.Literal:
            if text in opt.__args__:
                return text
        elif opt is str:
            return text
    raise PolicyTypeError(f"option {key}={text!r}: expected {getattr(tp, '__name__', tp)}")


def _parse_order(tp: Any) -> int:
    return {bool: 0, int: 1, float: 2, str: 4}.get(tp, 3)


def bind_options(fn: Any, raw: dict[str, str], what: str, skip: int = 0) -> dict[str, Any]:
    """Parse ``raw`` (option -> string) against ``fn``'s keyword arguments (:func:`parse_option`).

    An option ``fn`` does not take is a :class:`PolicyTypeError` naming ``what`` and the options it takes.
    """
    known = callable_options(fn, skip)
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise PolicyTypeError(f"{what}: no option(s) {unknown}; it takes {sorted(known)}")
    return {k: parse_option(known[k], v, k) for k, v in raw.items()}


def bind_policy_options(folder: str | Path, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` checked against the policy loader of ``folder``'s type; string values parsed
    (:func:`parse_option`). An option it does not take is a :class:`PolicyTypeError` naming those it takes."""
    entry = policy_type_of(folder)
    known = policy_options(folder)
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise PolicyTypeError(
            f"{folder}: policy type {entry.name!r} takes no option(s) {unknown}; it takes {sorted(known)}"
        )
    return {k: parse_option(known[k], v, k) if isinstance(v, str) else v for k, v in options.items()}


def load_checkpoint_policy(folder: str | Path, **options: Any) -> Policy:
    """The policy in checkpoint ``folder``: its type's loader called with ``(folder, **options)``
    (checked and parsed by :func:`bind_policy_options`)."""
    return policy_type_of(folder).policy_loader()(Path(folder), **bind_policy_options(folder, options))
