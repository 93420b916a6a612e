"""Merge time and peak RSS against the number of candidates (model arithmetic, ``wam.merge``).

Builds ``max(--n)`` random candidates of one architecture (``--mb`` MiB of float32 tensors each,
``--tensors`` tensors), then, for each n and repeat, runs one merge in a fresh subprocess and
reports its wall time, CPU time (user + system: steadier than wall time on shared cores) and peak
RSS (``VmHWM``, which counts the mapped file pages it touched), also net of the process's RSS just
before the merge (Python, torch and wam.merge imported):

- ``stream``: ``wam.merge`` (``run_merge`` with fixed equal weights: read, mix in float64, write),
  with the default 64 MiB groups and with ``--small-group-mb`` groups;
- ``naive``: ``safetensors.torch.load_file`` of every candidate, then the float64 sum: memory grows
  with n (the reference projects' way), shown for comparison.

Usage::

    nice -n 10 .venv/bin/python benchmarks/merge_scaling.py --mb 48 --n 2 4 8 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def make_candidates(root: Path, n: int, mb: float, tensors: int) -> list[Path]:
    """``n`` checkpoint folders with ``tensors`` float32 tensors summing to ``mb`` MiB each."""
    import torch
    from safetensors.torch import save_file

    cols = 512
    rows = max(1, int(mb * 2**20 / 4 / tensors / cols))
    folders = []
    for i in range(n):
        g = torch.Generator().manual_seed(i)
        f = root / f"cand{i}"
        f.mkdir()
        save_file({f"layer{k}.weight": torch.randn(rows, cols, generator=g) for k in range(tensors)},
                  f / "model.safetensors", metadata={"format": "pt"})
        (f / "model_config.json").write_text(json.dumps({"model_type": "bench", "rows": rows}))
        (f / "config.json").write_text(json.dumps({"name": f.name}))
        folders.append(f)
    return folders


def _status_mb(key: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(f"{key}:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no {key} in /proc/self/status")


def current_rss_mb() -> float:
    """This process's resident set size now (VmRSS), MiB."""
    return _status_mb("VmRSS")


def peak_rss_mb() -> float:
    """This process's peak resident set size (VmHWM), MiB.

    Not ``ru_maxrss``: Linux carries that across ``execve``, so a child started from a big parent
    would report at least the parent's size at fork time.
    """
    return _status_mb("VmHWM")


def worker(mode: str, folders: list[str], out: str, group_mb: float, threads: int) -> dict:
    """One merge in this (fresh) process; returns seconds and peak RSS in MiB."""
    import torch
    from safetensors.torch import load_file, save_file

    from wam.merge import run_merge

    torch.set_num_threads(threads)

    r0 = resource.getrusage(resource.RUSAGE_SELF)
    base = current_rss_mb()
    t0 = time.perf_counter()
    if mode == "stream":
        n = len(folders)
        run_merge(folders, out, weights=[1 / n] * n, group_bytes=int(group_mb * 2**20))
    else:
        states = [load_file(Path(f) / "model.safetensors") for f in folders]
        merged = {k: (sum(s[k].double() for s in states) / len(states)).float() for k in states[0]}
        Path(out).mkdir()
        save_file(merged, Path(out) / "model.safetensors")
    seconds = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    return {"seconds": seconds, "cpu_seconds": cpu, "peak_rss_mb": peak_rss_mb(), "baseline_rss_mb": base}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mb", type=float, default=48, help="MiB per candidate")
    p.add_argument("--tensors", type=int, default=24)
    p.add_argument("--n", type=int, nargs="+", default=[2, 4, 8])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--small-group-mb", type=float, default=8)
    p.add_argument("--threads", type=int, default=1, help="torch threads per merge (1: steady when shared)")
    p.add_argument("--verbose", action="store_true", help="print every run")
    p.add_argument("--modes", nargs="+", choices=["stream", "naive"], default=["stream", "naive"])
    p.add_argument("--worker", nargs=4, metavar=("MODE", "FOLDERS", "OUT", "GROUP_MB"),
                   help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        mode, folders, out, group_mb = args.worker
        print(json.dumps(worker(mode, folders.split(","), out, float(group_mb), args.threads)))
        return
    root = Path(tempfile.mkdtemp(prefix="merge_bench_"))
    try:
        folders = make_candidates(root, max(args.n), args.mb, args.tensors)
        size = sum(f.stat().st_size for f in folders[0].iterdir()) / 2**20
        print(f"candidate size {size:.1f} MiB, {args.tensors} tensors; {args.threads} torch thread(s); "
              f"median of {args.repeats} runs")
        print(f"{'mode':<22}{'n':>3}{'wall s':>8}{'CPU s':>8}{'CPU s/cand':>11}{'peak RSS MiB':>14}"
              f"{'over base':>11}")
        configs = [("stream", 64.0, "stream (64 MiB group)"),
                   ("stream", args.small_group_mb, f"stream ({args.small_group_mb:g} MiB group)"),
                   ("naive", 0.0, "naive (load all)")]
        for mode, group_mb, label in [c for c in configs if c[0] in args.modes]:
            cpus = []
            for n in args.n:
                runs = []
                for r in range(args.repeats):
                    out = root / f"out_{mode}_{group_mb}_{n}_{r}"
                    cmd = [sys.executable, __file__, "--threads", str(args.threads), "--worker", mode,
                           ",".join(map(str, folders[:n])), str(out), str(group_mb)]
                    res = subprocess.run(cmd, check=True, capture_output=True, text=True)
                    runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
                    if args.verbose:
                        print("   ", label, n, r, runs[-1], flush=True)
                    shutil.rmtree(out)
                sec = statistics.median(x["seconds"] for x in runs)
                cpu = statistics.median(x["cpu_seconds"] for x in runs)
                peak = statistics.median(x["peak_rss_mb"] for x in runs)
                over = statistics.median(x["peak_rss_mb"] - x["baseline_rss_mb"] for x in runs)
                print(f"{label:<22}{n:>3}{sec:>8.2f}{cpu:>8.2f}{cpu / n:>11.3f}{peak:>14.0f}{over:>11.0f}",
                      flush=True)
                cpus.append(cpu)
            if len(args.n) > 1:
                slope, intercept = np.polyfit(args.n, cpus, 1)
                print(f"{'':<4}least squares: CPU s = {intercept:.3f} + {slope:.4f} n", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
