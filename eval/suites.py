"""LIBERO suites and tasks: names, step caps, BDDL files, init states, with input validation.

Everything here reads LIBERO's task tables only; no simulator is built. ``task_id`` is the index in
LIBERO's default task order (``task_order_index=0``), the order every published number uses.
"""

from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np

#: Maximum policy steps per episode (settle steps excluded), the usual LIBERO protocol.
MAX_STEPS: dict[str, int] = {
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}
#: The four suites of [WAM-AC]'s main table (Table 1), in its column order.
MAIN_SUITES: tuple[str, ...] = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
SUITES: tuple[str, ...] = (*MAIN_SUITES, "libero_90")


@dataclass(frozen=True)
class TaskSpec:
    """One LIBERO task.

    suite / task_id: where it lives; name: LIBERO's task name (the BDDL file stem); language: the
    instruction; bddl_file: absolute path; max_steps: the suite's step cap; n_init_states: 50.
    """

    suite: str
    task_id: int
    name: str
    language: str
    bddl_file: str
    max_steps: int
    n_init_states: int


def check_suite(suite: str) -> str:
    """Return ``suite`` or raise ``ValueError`` naming it and the known suites."""
    if suite not in SUITES:
        raise ValueError(f"unknown LIBERO suite {suite!r}; known suites: {', '.join(SUITES)}")
    return suite


@cache
def _benchmark(suite: str):
    from libero.libero import benchmark

    with contextlib.redirect_stdout(io.StringIO()):  # LIBERO prints its task order on construction
        return benchmark.get_benchmark_dict()[suite]()


def n_tasks(suite: str) -> int:
    """Number of tasks in ``suite`` (10, or 90 for libero_90)."""
    return _benchmark(check_suite(suite)).n_tasks


@cache
def task_spec(suite: str, task_id: int) -> TaskSpec:
    """The :class:`TaskSpec` of ``suite``/``task_id``; ``ValueError`` naming both when out of range."""
    bench = _benchmark(check_suite(suite))
    if not isinstance(task_id, (int, np.integer)) or not 0 <= task_id < bench.n_tasks:
        raise ValueError(
            f"unknown task id {task_id!r} for suite {suite!r}: valid ids are 0..{bench.n_tasks - 1}"
        )
    from libero.libero import get_libero_path

    task = bench.get_task(int(task_id))
    bddl = os.path.join(get_libero_path("bddl_files"), task.problem_folder, task.bddl_file)
    return TaskSpec(
        suite=suite,
        task_id=int(task_id),
        name=task.name,
        language=task.language,
        bddl_file=bddl,
        max_steps=MAX_STEPS[suite],
        n_init_states=len(init_states(suite, int(task_id))),
    )


@lru_cache(maxsize=64)
def init_states(suite: str, task_id: int) -> np.ndarray:
    """The task's fixed init states, ``(50, 1 + nq + nv) float64`` flattened MuJoCo states."""
    return _benchmark(check_suite(suite)).get_task_init_states(int(task_id))


def resolve_tasks(suite: str, tasks: list[int] | None) -> list[int]:
    """Validate a task-id list for ``suite`` (``None`` = every task)."""
    if tasks is None:
        return list(range(n_tasks(suite)))
    for t in tasks:
        task_spec(suite, t)
    return list(tasks)
