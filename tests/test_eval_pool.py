"""eval.pool: in-process and spawned workers, per-worker state, error reporting."""

import os
from functools import partial

import pytest

from eval.pool import WorkerError, imap_unordered


class Worker:
    """Squares items; remembers its process and how many items it did (per-worker state)."""

    def __init__(self, fail_on=None):
        self.fail_on = fail_on
        self.done = 0

    def __call__(self, item):
        if item == self.fail_on:
            raise ValueError(f"cannot do {item}")
        self.done += 1
        return item * item, os.getpid(), self.done


def test_in_process_pool_keeps_order_and_state():
    out = list(imap_unordered(list(range(5)), Worker, workers=1))
    assert [i for i, _ in out] == [0, 1, 2, 3, 4]
    assert [r[0] for _, r in out] == [0, 1, 4, 9, 16]
    assert {r[1] for _, r in out} == {os.getpid()} and out[-1][1][2] == 5


def test_spawned_workers_do_every_item_once():
    items = list(range(12))
    out = dict(imap_unordered(items, Worker, workers=2))
    assert sorted(out) == items
    assert all(out[i][0] == i * i for i in items)
    assert os.getpid() not in {r[1] for r in out.values()}


def test_worker_errors_name_the_item():
    with pytest.raises(WorkerError, match=r"item 3 failed.*cannot do 3"):
        list(imap_unordered([1, 2, 3], partial(Worker, fail_on=3), workers=1))
    with pytest.raises(WorkerError, match=r"item 3 failed(.|\n)*ValueError: cannot do 3"):
        list(imap_unordered([1, 2, 3, 4], partial(Worker, fail_on=3), workers=2))
    with pytest.raises(ValueError, match="workers must be >= 1"):
        list(imap_unordered([1], Worker, workers=0))


def _threads_seen():
    import torch

    return lambda item: (os.environ.get("OMP_NUM_THREADS"), torch.get_num_threads())


def test_spawned_workers_share_the_cores_out_and_the_callers_setting_wins(monkeypatch):
    from eval.pool import worker_threads

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    want = worker_threads(2)
    assert want == max(1, (os.cpu_count() or 1) // 2)
    out = dict(imap_unordered([0, 1], _threads_seen, workers=2))
    assert all(r == (str(want), want) for r in out.values())
    assert "OMP_NUM_THREADS" not in os.environ  # the parent's environment is left as it was
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    out = dict(imap_unordered([0, 1], _threads_seen, workers=2))
    assert all(r[0] == "3" for r in out.values())  # (torch caps its own count at the cores)
