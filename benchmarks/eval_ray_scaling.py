"""Evaluation throughput: the local process pool against Ray actors, 1 and 2 workers, one machine.

Every run is the same ``wam-eval`` work (``--policy oracle``, no rendering, libero_spatial task 0,
``--trials N``, the suite's step cap) into a fresh run folder; the wall time of :func:`eval.runner.evaluate`
counts worker start-up (spawned interpreters or Ray actors importing LIBERO and building their env) and
the episodes. One local Ray instance (loopback, no dashboard) is started first and reused, and its
start-up is reported on its own. Backends and worker counts are interleaved over ``--repeats`` rounds;
medians are reported, and every run is checked to give the same episodes.

    nice -n 10 .venv/bin/python benchmarks/eval_ray_scaling.py --trials 8 --repeats 2
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback-only Ray, before it is imported


def episodes_key(doc: dict) -> list:
    eps = doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"]
    return [(e["trial"], e["max_stages"], e["steps"], e["success"]) for e in eps]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    args = ap.parse_args()

    import ray

    from eval.runner import EvalConfig, evaluate

    t0 = time.perf_counter()
    root = Path(__file__).resolve().parents[1]
    ray.init(
        num_cpus=max(args.workers),
        include_dashboard=False,
        object_store_memory=100 * 2**20,
        configure_logging=False,
        runtime_env={"env_vars": {"PYTHONPATH": str(root)}},
    )
    init_s = time.perf_counter() - t0
    times: dict[tuple[str, int], list[float]] = {}
    reference = None
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for workers in args.workers:
                for backend in ("local", "ray"):
                    cfg = EvalConfig(
                        policy="oracle",
                        suites=("libero_spatial",),
                        tasks=(0,),
                        trials=args.trials,
                        workers=workers,
                        backend=backend,
                        out=str(Path(tmp) / f"{backend}{workers}_{r}"),
                    )
                    t0 = time.perf_counter()
                    doc = evaluate(cfg, show_progress=False)
                    times.setdefault((backend, workers), []).append(time.perf_counter() - t0)
                    key = episodes_key(doc)
                    reference = reference or key
                    assert key == reference, f"{backend} x{workers} gave other episodes"
                    print(
                        f"round {r}: {backend} x{workers}: {times[(backend, workers)][-1]:.1f} s", flush=True
                    )
    ray.shutdown()
    n = args.trials
    print(f"\nRay local start-up: {init_s:.1f} s (not in the times below); {n} episodes per run")
    print(f"successes: {sum(k[3] for k in reference)}/{n}, steps: {[k[2] for k in reference]}")
    base = statistics.median(times[("local", min(args.workers))])
    print(f"{'backend':<8} {'workers':>7} {'median s':>9} {'episodes/h':>10} {'x local-1':>9}")
    for workers in args.workers:
        for backend in ("local", "ray"):
            m = statistics.median(times[(backend, workers)])
            print(f"{backend:<8} {workers:>7} {m:>9.1f} {n / m * 3600:>10.0f} {base / m:>9.2f}")


if __name__ == "__main__":
    main()
