"""``resolve("package.module:attr.path")``: the one parser of import strings in the project.

Recipes name tasks (``task: mypkg.tasks:MyTask``), checkpoints name their policy loader through
``model_type``, ``wam-eval --policy mypkg.policies:make`` names a factory and ``wam-merge`` names model
classes and batch builders: each goes through :func:`resolve`, so every one of them fails the same way,
with an error that names the string, the module and the attribute at fault.
"""

from __future__ import annotations

import importlib
from typing import Any


class ResolveError(ValueError):
    """An import string that does not name an importable object."""


def split_spec(spec: str) -> tuple[str, str]:
    """``"module:attr"`` -> ``(module, attr)``; ``ResolveError`` if malformed."""
    module, sep, attr = str(spec).partition(":")
    if not sep or not module or not attr or ":" in attr:
        raise ResolveError(f"{spec!r} is not an import string of the form 'package.module:attr'")
    return module, attr


def resolve(spec: str, what: str = "object") -> Any:
    """The object named by ``"package.module:attr.path"`` (dots after the colon walk attributes).

    ``what`` names the role in error messages (e.g. ``"task"``, ``"policy factory"``).
    """
    module_name, attr_path = split_spec(spec)
    try:
        obj = importlib.import_module(module_name)
    except ImportError as e:
        raise ResolveError(f"{what} {spec!r}: cannot import module {module_name!r}: {e}") from None
    for part in attr_path.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ResolveError(
                f"{what} {spec!r}: module {module_name!r} has no attribute {attr_path!r}"
            ) from None
    return obj
