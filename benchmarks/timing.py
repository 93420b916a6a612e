"""Shared timing options of the model benchmarks: ``--repeats``, ``--threads``, ``--clock``."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

CLOCKS: dict[str, Callable[[], float]] = {"process": time.process_time, "wall": time.perf_counter}


def add_timing_args(ap: argparse.ArgumentParser, repeats: int = 10) -> None:
    """Add ``--repeats`` (timed runs; the median is reported), ``--threads`` and ``--clock``."""
    ap.add_argument("--repeats", type=int, default=repeats)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="process",
        help="process: CPU time of this process (robust on a shared machine); wall",
    )


def timing_setup(args: argparse.Namespace) -> Callable[[], float]:
    """Apply ``--threads`` to torch and return the ``--clock`` function."""
    torch.set_num_threads(args.threads)
    return CLOCKS[args.clock]
