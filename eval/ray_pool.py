"""The episode pool on Ray: the same ``imap_unordered`` as :mod:`eval.pool`, with workers as Ray actors.

``imap_unordered(items, make_fn, workers, address=None)`` starts ``workers`` actors; each calls
``make_fn()`` once (it builds its own env and policy, or a client to a shared policy server) and then
runs one item at a time, the next item of the list going to whichever actor is free -- the process
pool's order, so a worker reuses its env across the items of one task. Results come back to this
process, which writes them (so ``metrics.json``, its per-episode atomic writes and resume are the
runner's own, whatever the backend). ``fn.close()`` runs on every actor when the work is done.

* ``address=None``: start a private local Ray instance for this call (loopback only: its node address
  is 127.0.0.1, no dashboard, a small object store) and shut it down afterwards; if Ray is already
  initialised in this process, use that. ``address="auto"`` or ``"HOST:PORT"``: join that cluster
  (``ray start --head`` on one machine, ``ray start --address HOST:PORT`` on the others); every node
  needs this package and LIBERO installed the same way, and ``--video`` needs the run folder on a
  shared file system (each worker writes its own videos).
* ``cpus_per_worker`` / ``gpus_per_worker``: each actor's Ray resources (fractions allowed, e.g. four
  workers sharing one GPU with 0.25). A cluster with fewer resources than ``workers`` need is an
  error before anything runs, rather than actors that never start.
* An exception in ``make_fn`` or ``fn`` stops the pool with :class:`eval.pool.WorkerError` naming the
  item and carrying the remote traceback; so does an actor that dies, or one that Ray's memory monitor
  kills (Ray's own policy when a node runs out of memory; the process pool has no such monitor).

Ray is an optional extra (``pip install 'wam[ray]'``); nothing imports it until this pool is used.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from eval.pool import WorkerError, _close

#: Ray reads this when it is imported: "0" keeps a local instance on 127.0.0.1 (no multi-node
#: address detection, which would pick the machine's network interface).
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
LOCAL_OBJECT_STORE_BYTES = 256 * 2**20
_POLL_S = 1.0


class _Host:
    """The actor body: builds the worker function once, runs items, closes it."""

    def __init__(self, make_fn: Callable[[], Callable[[Any], Any]]):
        self.fn = make_fn()

    def run(self, item: Any) -> Any:
        return self.fn(item)

    def close(self) -> None:
        _close(self.fn)


def ray_available() -> bool:
    from importlib.util import find_spec

    return find_spec("ray") is not None


def _init(address: str | None, need_cpus: float) -> bool:
    """Connect to (or start) Ray; True if this call started it (and must shut it down)."""
    if address is None:
        os.environ.setdefault(LOOPBACK_ENV, "0")
    import ray

    if ray.is_initialized():
        return False
    if address is None:
        ray.init(
            num_cpus=max(int(need_cpus + 0.999), os.cpu_count() or 1),
            include_dashboard=False,
            object_store_memory=LOCAL_OBJECT_STORE_BYTES,
            configure_logging=False,
        )
    else:
        try:
            ray.init(address=address, configure_logging=False)
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise ValueError(f"cannot join the Ray cluster at {address!r}: {e}") from None
    return True


def _check_resources(workers: int, cpus: float, gpus: float) -> None:
    import ray

    have = ray.cluster_resources()
    for name, each in (("CPU", cpus), ("GPU", gpus)):
        need = workers * each
        if need > have.get(name, 0) + 1e-9:
            raise ValueError(
                f"the Ray cluster has {have.get(name, 0):g} {name}(s) but {workers} worker(s) x {each:g} "
                f"need {need:g}; lower --workers or add nodes"
            )


def imap_unordered(
    items: Sequence[Any],
    make_fn: Callable[[], Callable[[Any], Any]],
    workers: int = 1,
    address: str | None = None,
    cpus_per_worker: float = 1.0,
    gpus_per_worker: float = 0.0,
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index into items, fn(item))`` for every item, in completion order (module docstring)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if cpus_per_worker < 0 or gpus_per_worker < 0:
        raise ValueError("cpus_per_worker and gpus_per_worker must be >= 0")
    if not items:
        return
    n = min(workers, len(items))
    started = _init(address, n * cpus_per_worker)
    import ray
    from ray.exceptions import RayActorError, RayError, RayTaskError

    actors: list = []
    try:
        _check_resources(n, cpus_per_worker, gpus_per_worker)
        host = ray.remote(_Host).options(num_cpus=cpus_per_worker, num_gpus=gpus_per_worker, max_restarts=0)
        actors = [host.remote(make_fn) for _ in range(n)]
        pending: dict = {}  # ObjectRef -> (worker, item index)
        queue = iter(range(len(items)))

        def submit(w: int) -> None:
            i = next(queue, None)
            if i is not None:
                pending[actors[w].run.remote(items[i])] = (w, i)

        for w in range(n):
            submit(w)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=_POLL_S)
            if not ready:
                continue
            w, i = pending.pop(ready[0])
            try:
                out = ray.get(ready[0])
            except RayTaskError as e:
                raise WorkerError(f"worker {w}: item {items[i]!r} failed:\n{e}") from None
            except RayActorError as e:
                raise WorkerError(f"worker {w} died while running item {items[i]!r}: {e}") from None
            except RayError as e:  # e.g. Ray's memory monitor killed the worker (OutOfMemoryError)
                raise WorkerError(
                    f"worker {w}: item {items[i]!r} was lost: {type(e).__name__}: {e}"
                ) from None
            submit(w)
            yield i, out
        try:
            ray.get([a.close.remote() for a in actors], timeout=60)
        except RayError as e:
            raise WorkerError(f"a worker failed to close: {e}") from None
    finally:
        for a in actors:
            ray.kill(a)
        if started:
            ray.shutdown()
