"""The layering of the packages (docs/architecture.md): no module imports a layer above its own.

Every ``import`` / ``from ... import`` of the first-party packages is read with ``ast``, at module level
and inside functions alike (a function-level import is still a dependency), so the rule cannot be
dodged by importing late. An import string resolved at run time (a policy type's registration, found
through the ``wam.policy_types`` entry points; a recipe's ``task: module:Class``) is the one sanctioned way
a lower layer reaches a higher one.

The units of the map, each with its rank (a unit imports only from units of a lower or equal rank):

====  ==========================  =====================================================================
rank  unit                        what
====  ==========================  =====================================================================
0     ``wam.core``                layer 0, the foundation (and the package ``wam``'s ``__init__``)
1     ``eval``                    layer 1: simulator, runner, metrics, oracle, serving
2     ``data``                    layer 2: datasets; collection and DAgger drive the simulator
3     ``wam.training``            layer 3: the trainer, recipes, the Task interface
4     ``wam.policies``            layer 3: what several policy types share (modules beside the folders)
5     ``wam.policies.<type>``     layer 3: one folder per policy type; type folders never import each other
6     ``wam.merge``               layer 3: model arithmetic over any type's checkpoints
====  ==========================  =====================================================================

and the graph of units, whatever their ranks, has no cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIRST_PARTY = ("wam", "data", "eval", "scripts", "benchmarks", "tests")
#: unit -> rank (module docstring); policy-type folders are found on disk (:func:`policy_type_units`).
RANKS = {"wam.core": 0, "eval": 1, "data": 2, "wam.training": 3, "wam.policies": 4, "wam.merge": 6}
TYPE_RANK = 5
#: rank -> layer of the four-layer rule (layer 3 is ordered within by rank).
LAYER_OF_RANK = {0: 0, 1: 1, 2: 2, 3: 3, 4: 3, 5: 3, 6: 3}


def policy_type_units() -> list[str]:
    """``wam.policies.<type>`` for every folder under ``wam/policies/``."""
    base = ROOT / "wam" / "policies"
    return sorted(f"wam.policies.{p.name}" for p in base.iterdir() if (p / "__init__.py").is_file())


def unit_of(module: str) -> str | None:
    """The unit of a first-party module name (None for entry points, tests, benchmarks, third party)."""
    if module == "wam":
        return "wam.core"  # the package's __init__ holds only its docstring and version
    for unit in [*policy_type_units(), *sorted(RANKS, key=len, reverse=True)]:
        if module == unit or module.startswith(unit + "."):
            return unit
    if module.split(".")[0] == "wam":
        raise AssertionError(f"{module}: a wam package the layer map does not know; add it to RANKS")
    return None


def rank_of(unit: str) -> int:
    return RANKS.get(unit, TYPE_RANK)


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
            # ``from wam.core import checkpoint_folder`` imports the module wam.core.checkpoint_folder
            is_pkg = (ROOT / Path(*base.split("."))).is_dir()
            names = [f"{base}.{a.name}" if is_pkg else base for a in node.names]
        else:
            continue
        out += [(n, node.lineno) for n in names if n.split(".")[0] in FIRST_PARTY]
    return out


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    """``"line: imports X (...)"`` for every import of ``module`` that breaks the order of units."""
    own = unit_of(module)
    out = []
    if own is None:
        return out
    for name, line in imports(source, module, is_package):
        other = unit_of(name)
        if other is None or other == own:
            continue
        a, b = rank_of(own), rank_of(other)
        if LAYER_OF_RANK[b] > LAYER_OF_RANK[a]:
            out.append(f"{line}: imports {name} (layer {LAYER_OF_RANK[b]} > {LAYER_OF_RANK[a]})")
        elif b > a:
            out.append(f"{line}: imports {name} ({other} comes after {own} in layer 3)")
        elif a == b == TYPE_RANK:
            out.append(f"{line}: imports {name} (policy type {other} from policy type {own})")
    return out


def file_imports(path: Path) -> list[tuple[str, int]]:
    return imports(path.read_text(), module_name(path), path.name == "__init__.py")


def sources(*packages: str) -> list[Path]:
    return sorted(p for pkg in packages for p in (ROOT / pkg).rglob("*.py"))


def unit_graph() -> dict[str, set[str]]:
    """unit -> the other units it imports from, over every module of ``wam``, ``data`` and ``eval``."""
    graph: dict[str, set[str]] = {}
    for path in sources("wam", "data", "eval"):
        own = unit_of(module_name(path))
        for name, _ in file_imports(path):
            other = unit_of(name)
            if other is not None and other != own:
                graph.setdefault(own, set()).add(other)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as ``[a, b, ..., a]``, or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt, node]
            if nxt not in state and (cycle := visit(nxt, [*path, nxt])):
                return cycle
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (cycle := visit(start, [start])):
            return cycle
    return None


def test_the_layer_map_covers_the_tree():
    """Every package under wam/ has a unit, so a new package cannot silently sit outside the rules."""
    for path in sources("wam"):
        assert unit_of(module_name(path)) is not None, path
    assert {"wam.policies.world_action_model", "wam.policies.state_flow_policy"} <= set(policy_type_units())
    assert unit_of("wam.policies.world_action_model.model") == "wam.policies.world_action_model"
    assert unit_of("wam.policies.advantage_conditioning") == "wam.policies"
    assert unit_of("wam.core.execution.base") == "wam.core" and unit_of("eval.serving.server") == "eval"
    assert unit_of("data.reader") == "data" and unit_of("scripts.train") is None


@pytest.mark.parametrize("package", ["wam", "data", "eval"])
def test_no_module_imports_a_unit_above_its_own(package):
    bad = [
        f"{path.relative_to(ROOT)}:{v}"
        for path in sources(package)
        for v in violations(path.read_text(), module_name(path), path.name == "__init__.py")
    ]
    assert bad == [], "\n".join(bad)


def test_the_units_form_no_cycle():
    assert find_cycle(unit_graph()) is None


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


def test_the_checker_reports_function_level_imports_order_and_cycles():
    """The checker itself can fail: upward, out-of-order and sideways imports, and a cycle, are found."""
    src = (
        "import json\n\n"
        "def f():\n"
        "    from wam.policies.world_action_model import model\n"
        "    import data.reader\n"
        "    from eval import oracle\n"
    )
    assert violations(src, "wam.core.policy_interface") == [
        "4: imports wam.policies.world_action_model.model (layer 3 > 0)",
        "5: imports data.reader (layer 2 > 0)",
        "6: imports eval.oracle (layer 1 > 0)",
    ]
    assert violations("from wam.training.task import Task\n", "data.clips") == [
        "1: imports wam.training.task (layer 3 > 2)"
    ]
    late = "def f():\n    from wam.policies.world_action_model import model\n"
    assert violations(late, "wam.training.trainer") == [
        "2: imports wam.policies.world_action_model.model (wam.policies.world_action_model comes after "
        "wam.training in layer 3)"
    ]
    assert violations("from wam.policies.world_action_model import batch\n",
                      "wam.policies.state_flow_policy.task") == [
        "1: imports wam.policies.world_action_model.batch (policy type wam.policies.world_action_model from "
        "policy type wam.policies.state_flow_policy)"
    ]
    down = "from eval.episode import run_episode\nfrom wam.core import fileio\n"
    assert violations(down, "data.collect") == []
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}}) is None
