"""The layering of the packages (README, "Layout"): no module imports a layer above its own.

Every ``import`` / ``from ... import`` of the first-party packages is read with ``ast``, at module level
and inside functions alike (a function-level import is still a dependency), so the rule cannot be
dodged by importing late. Import strings resolved at run time (``wam.checkpoint.MODEL_TYPES``, a
recipe's ``task: module:Class``) are the one sanctioned way a lower layer reaches a higher one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The shared foundation (layer 0): the policy and execution interfaces and the one home of each shared
#: fact (checkpoint layout, atomic writes, import strings, the flow-matching convention, the MP4 encoder,
#: rotation conversions).
FOUNDATION = (
    "wam",  # the package's __init__ only
    "wam.policy",
    "wam.execution",
    "wam.checkpoint",
    "wam.fileio",
    "wam.resolve",
    "wam.flow_matching",
    "wam.video",
    "wam.rotation",
)
#: The simulator, the episode runner and the metrics (layer 1); datasets and collection (layer 2); models,
#: training, merging and stage advantage (layer 3, the rest of ``wam``).
LAYERS = {"foundation": 0, "eval": 1, "data": 2, "models_and_training": 3}
FIRST_PARTY = ("wam", "data", "eval", "scripts", "benchmarks", "tests")


def layer_of(module: str) -> int | None:
    """The layer of a first-party module name (None for entry points, tests, benchmarks, third party)."""
    top = module.split(".")[0]
    if top == "wam":
        hit = any(module == f or module.startswith(f + ".") for f in FOUNDATION if f != "wam")
        return LAYERS["foundation"] if hit or module == "wam" else LAYERS["models_and_training"]
    if top == "eval":
        return LAYERS["eval"]
    if top == "data":
        return LAYERS["data"]
    return None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports(source: str, module: str, is_package: bool = False) -> list[tuple[str, int]]:
    """``(imported module, line)`` of every first-party import in ``source`` (the text of ``module``)."""
    here = module.split(".")
    package = here if is_package else here[:-1]
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import: resolve against the importing package
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            # ``from wam import checkpoint`` imports the module wam.checkpoint
            names = [f"{base}.{a.name}" if base in ("wam", "data", "eval") else base for a in node.names]
        else:
            continue
        out += [(n, node.lineno) for n in names if n.split(".")[0] in FIRST_PARTY]
    return out


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    """``"line: imports X (layer a > b)"`` for every import of ``module`` that reaches a higher layer."""
    own = layer_of(module)
    out = []
    for name, line in imports(source, module, is_package):
        other = layer_of(name)
        if own is not None and other is not None and other > own:
            out.append(f"{line}: imports {name} (layer {other} > {own})")
    return out


def file_imports(path: Path) -> list[tuple[str, int]]:
    return imports(path.read_text(), module_name(path), path.name == "__init__.py")


def sources(*packages: str) -> list[Path]:
    return sorted(p for pkg in packages for p in (ROOT / pkg).rglob("*.py"))


def test_the_layer_map_covers_the_tree():
    """Every foundation module exists, so a rename cannot silently move a module up a layer."""
    for name in FOUNDATION[1:]:
        path = ROOT / Path(*name.split("."))
        assert path.with_suffix(".py").is_file() or (path / "__init__.py").is_file(), name
    assert layer_of("wam.models.model") == 3 and layer_of("wam.execution.base") == 0
    assert layer_of("data.reader") == 2 and layer_of("eval.runner") == 1 and layer_of("scripts.train") is None


@pytest.mark.parametrize("package", ["wam", "data", "eval"])
def test_no_module_imports_a_higher_layer(package):
    bad = [
        f"{path.relative_to(ROOT)}:{v}"
        for path in sources(package)
        for v in violations(path.read_text(), module_name(path), path.name == "__init__.py")
    ]
    assert bad == [], "\n".join(bad)


def test_tests_never_import_benchmarks_and_helpers_live_in_underscore_modules():
    bad = []
    for path in sources("tests"):
        for name, line in file_imports(path):
            if name.split(".")[0] == "benchmarks":
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("test_"):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports test module {node.module}")
            if isinstance(node, ast.Import) and any(a.name.startswith("test_") for a in node.names):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports a test module")
        if path.name != "test_layers.py" and "sys.path" in path.read_text():
            bad.append(f"{path.relative_to(ROOT)} edits sys.path")
    assert bad == [], "\n".join(bad)


def test_the_checker_reports_function_level_and_from_imports():
    """The checker itself can fail: upward imports inside a function of a foundation module are found."""
    src = (
        "import json\n\n"
        "def f():\n"
        "    from wam.models import model\n"
        "    import data.reader\n"
        "    from eval import oracle\n"
    )
    assert violations(src, "wam.policy") == [
        "4: imports wam.models (layer 3 > 0)",
        "5: imports data.reader (layer 2 > 0)",
        "6: imports eval.oracle (layer 1 > 0)",
    ]
    assert violations("from wam.training.task import Task\n", "data.clips") == [
        "1: imports wam.training.task (layer 3 > 2)"
    ]
    assert violations("from eval.episode import run_episode\nfrom wam import fileio\n", "data.collect") == []
