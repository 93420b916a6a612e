"""A small process pool for simulator work (evaluation episodes, data collection).

:func:`imap_unordered` runs ``fn(item)`` for every item and yields ``(index, result)`` as results
arrive. ``make_fn`` is called once per worker process and returns ``fn``; whatever ``fn`` closes over
(a cached ``LiberoEnv``, a policy, a dataset writer) lives as long as the worker, so a worker builds
a task's env once and reuses it for the following items of that task. Order the items by task.

* ``workers=1`` runs everything in this process (no pickling; easy to debug and profile).
* If ``fn`` has a ``close()`` method it is called when the worker is done (release envs, flush).
* ``workers>1`` starts ``spawn`` processes (a fresh interpreter each: safe with EGL and MuJoCo).
  ``make_fn`` must then be picklable: a module-level function or a ``functools.partial`` of one.
* Each spawned worker gets ``cpu_count // workers`` CPU threads (``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``,
  ``OPENBLAS_NUM_THREADS``, unless the caller set them): without the cap every worker's torch / OpenMP pool
  takes every core and the workers spin against each other (measured: ~4x slower episodes with two workers on
  two cores).
* An exception inside ``fn`` (or ``make_fn``) stops the pool and is re-raised here as
  :class:`WorkerError`, naming the item and carrying the worker's traceback; a worker that dies
  (segfault, OOM kill) is reported the same way. Closing the generator early stops the workers;
  workers whose main process was killed outright stop on their own (they poll their parent).

Used by ``eval.runner``; the data tools can call it the same way for collection, e.g.::

    for i, episode in imap_unordered(items, partial(make_collector, out_dir), workers=2):
        ...
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import Any

_POLL_S = 0.5
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def worker_threads(workers: int) -> int:
    """CPU threads each of ``workers`` pool processes gets: the cores shared out, at least one."""
    return max(1, (os.cpu_count() or 1) // workers)


class WorkerError(RuntimeError):
    """Work failed in a pool worker; the message names the item and holds the worker traceback."""


def _close(fn) -> None:
    """Call ``fn.close()`` if the worker function has one (release envs, flush writers)."""
    close = getattr(fn, "close", None)
    if callable(close):
        close()


def _worker_main(make_fn, tasks, results, wid: int) -> None:
    try:
        fn = make_fn()
    except BaseException:
        results.put(("error", wid, None, f"worker {wid}: setup failed:\n{traceback.format_exc()}"))
        return
    parent = os.getppid()
    while True:
        try:
            job = tasks.get(timeout=_POLL_S)
        except queue.Empty:
            if os.getppid() != parent:  # the main process died without stopping us: stop too
                return
            continue
        if job is None:
            _close(fn)
            results.put(("exit", wid, None, None))
            return
        index, item = job
        results.put(("start", wid, index, None))
        try:
            out = fn(item)
        except BaseException:
            results.put(
                ("error", wid, index, f"worker {wid}: item {item!r} failed:\n{traceback.format_exc()}")
            )
            return
        results.put(("done", wid, index, out))


def imap_unordered(
    items: Sequence[Any],
    make_fn: Callable[[], Callable[[Any], Any]],
    workers: int = 1,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index into items, fn(item))`` for every item, in completion order."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not items:
        return
    if workers == 1:
        fn = make_fn()
        try:
            for i, item in enumerate(items):
                try:
                    out = fn(item)
                except Exception as e:
                    raise WorkerError(f"item {item!r} failed: {type(e).__name__}: {e}") from e
                yield i, out
        finally:
            _close(fn)
        return

    ctx = mp.get_context("spawn")
    tasks, results = ctx.Queue(), ctx.Queue()
    n = min(workers, len(items))
    for job in enumerate(items):
        tasks.put(job)
    for _ in range(n):
        tasks.put(None)
    procs = [
        ctx.Process(target=_worker_main, args=(make_fn, tasks, results, w), daemon=True) for w in range(n)
    ]
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    for k in THREAD_VARS:  # a spawned interpreter reads these when its thread pools start; the caller's win
        os.environ.setdefault(k, str(worker_threads(n)))
    try:
        for p in procs:
            p.start()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    current: dict[int, int | None] = dict.fromkeys(range(n))
    finished, exited = 0, set()
    try:
        while finished < len(items):
            try:
                kind, wid, index, payload = results.get(timeout=_POLL_S)
            except queue.Empty:
                for w, p in enumerate(procs):
                    if w not in exited and p.exitcode not in (None, 0):
                        item = items[current[w]] if current[w] is not None else None
                        raise WorkerError(
                            f"worker {w} died (exit code {p.exitcode}) while running item {item!r}"
                        ) from None
                continue
            if kind == "start":
                current[wid] = index
            elif kind == "done":
                current[wid] = None
                finished += 1
                yield index, payload
            elif kind == "exit":
                exited.add(wid)
            else:
                raise WorkerError(payload)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)
        tasks.close()
        results.close()
