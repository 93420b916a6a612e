"""wam.execution: the Sync execution policy and the spec parser."""

import numpy as np
import pytest

from wam.execution import ExecutionPolicy, Sync, make_execution


def chunk(h: int, start: float) -> np.ndarray:
    c = np.zeros((h, 7), dtype=np.float32)
    c[:, 0] = start + np.arange(h)
    return c


def drive(ex: ExecutionPolicy, steps: int, h: int) -> tuple[list[int], list[float]]:
    """Run the runner's protocol; chunk q's actions are 100 q + index. Returns (query steps, actions)."""
    ex.reset()
    queries, actions = [], []
    for t in range(steps):
        if ex.wants_query(t):
            ex.add_chunk(chunk(h, 100 * len(queries)), t)
            queries.append(t)
        actions.append(float(ex.action(t)[0]))
    return queries, actions


def test_sync_executes_whole_chunks_by_default():
    q, a = drive(Sync(), 10, h=4)
    assert q == [0, 4, 8]
    assert a == [0, 1, 2, 3, 100, 101, 102, 103, 200, 201]


def test_sync_executes_first_n_then_requeries():
    q, a = drive(Sync(n_execute=2), 6, h=5)
    assert q == [0, 2, 4]
    assert a == [0, 1, 100, 101, 200, 201]


def test_sync_with_n_longer_than_chunk_runs_the_chunk():
    q, _ = drive(Sync(n_execute=10), 7, h=3)
    assert q == [0, 3, 6]


def test_reset_forgets_the_chunk():
    ex = Sync()
    drive(ex, 2, h=4)
    ex.reset()
    assert ex.wants_query(0)


def test_bad_chunks_and_misuse_are_named():
    ex = Sync()
    with pytest.raises(ValueError, match=r"shape \(H >= 1, 7\)"):
        ex.add_chunk(np.zeros((3, 6)), 0)
    with pytest.raises(ValueError, match="shape"):
        ex.add_chunk(np.zeros((0, 7)), 0)
    with pytest.raises(RuntimeError, match="before any chunk"):
        ex.action(0)
    with pytest.raises(ValueError, match="n_execute"):
        Sync(0)


def test_make_execution_specs():
    assert make_execution("sync").describe() == {"name": "Sync", "n_execute": None}
    assert make_execution("sync:8").describe() == {"name": "Sync", "n_execute": 8}
    with pytest.raises(ValueError, match="unknown execution policy 'rtc'"):
        make_execution("rtc")
    with pytest.raises(ValueError, match="bad execution spec"):
        make_execution("sync:x")
