"""What the trust-boundary checks cost: the resume manifest's hashing, the start-up decode check, and the
merge's NaN / inf check of candidate tensors.

* **manifest**: :func:`wam.training.trainer_state.file_sha256` over a ``--hash-mb`` file (MB/s), and
  :func:`~wam.training.trainer_state.write_manifest` over a folder of ``--files`` such files (threads).
* **decode check**: :func:`data.decode_check.find_undecodable` (no cache) over a synthetic dataset with two
  ``--size`` views (frames/s, both views counted), against :meth:`LeRobotDataset` opening it (the probe);
  with ``--dataset DIR`` also over that dataset (e.g. oracle demonstrations from ``wam-data collect``).
* **merge NaN check**: :meth:`wam.merge.candidates.Candidates.iter_mixed` over ``--candidates`` candidates of
  ``--tensor-mb`` float32 tensors, with the check (first read of every tensor) and without; the ratio.

CPU time of this process (``--clock process``, default) or wall time; medians over ``--repeats``::

    nice -n 10 .venv/bin/python benchmarks/trust_checks.py --repeats 3 [--dataset DIR]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file
from timing import add_timing_args, timing_setup

from data.decode_check import find_undecodable
from data.reader import LeRobotDataset
from data.synthetic import write_synthetic_dataset
from wam.merge.candidates import Candidates
from wam.training.trainer_state import file_sha256, write_manifest


def _median(clock, fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hash-mb", type=int, default=256)
    ap.add_argument("--files", type=int, default=4)
    ap.add_argument("--size", type=int, default=256, help="camera height = width of the decode-check data")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--length", type=int, default=150, help="frames per episode")
    ap.add_argument("--dataset", type=Path, help="also time the decode check over this dataset")
    ap.add_argument("--candidates", type=int, default=3)
    ap.add_argument("--tensor-mb", type=int, default=128, help="float32 MB per candidate (8 tensors)")
    add_timing_args(ap, repeats=3)
    args = ap.parse_args()
    clock = timing_setup(args)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(prefix="bench_trust_") as tmp:
        root = Path(tmp)
        # manifest hashing
        folder = root / "ckpt"
        (folder / "trainer_state").mkdir(parents=True)
        for i in range(args.files):
            (folder / "trainer_state" / f"part{i}.bin").write_bytes(rng.bytes(args.hash_mb << 20))
        one = _median(clock, lambda: file_sha256(folder / "trainer_state" / "part0.bin"), args.repeats)
        many = _median(clock, lambda: write_manifest(folder), args.repeats)
        total = args.files * args.hash_mb
        print(f"sha256 of one {args.hash_mb} MB file: {one:.2f} s = {args.hash_mb / one:.0f} MB/s")
        print(f"manifest of {args.files} x {args.hash_mb} MB: {many:.2f} s = {total / many:.0f} MB/s")
        # decode check
        data = root / "ds"
        write_synthetic_dataset(data, [args.length] * args.episodes, size=(args.size, args.size))
        frames = 2 * args.length * args.episodes
        probe = _median(clock, lambda: LeRobotDataset(data), args.repeats)
        ds = LeRobotDataset(data)
        check = _median(clock, lambda: find_undecodable(ds, cache=None), args.repeats)
        print(f"decode check, {frames} frames at {args.size}x{args.size}: {check:.2f} s = "
              f"{frames / check:.0f} frames/s (opening with the probe: {probe:.2f} s)")
        if args.dataset is not None:
            real = LeRobotDataset(args.dataset)
            n = len(real.schema.video_keys) * real.num_frames
            h, w = real.schema.features[real.schema.video_keys[0]].shape[:2]
            t = _median(clock, lambda: find_undecodable(real, cache=None), args.repeats)
            print(f"decode check of {args.dataset.name}, {n} frames at {h}x{w}: {t:.2f} s = "
                  f"{n / t:.0f} frames/s")
        # merge NaN check
        per = (args.tensor_mb << 20) // 4 // 8  # elements per tensor
        folders = []
        for c in range(args.candidates):
            f = root / f"cand{c}"
            f.mkdir()
            g = torch.Generator().manual_seed(c)
            tensors = {f"t{k}": torch.randn(per, generator=g) for k in range(8)}
            save_file(tensors, str(f / "model.safetensors"))
            (f / "model_config.json").write_text('{"model_type": "bench"}')
            folders.append(f)
        w = [1.0 / args.candidates] * args.candidates

        def mix(check: bool) -> None:
            for _ in Candidates(folders, check_finite=check).iter_mixed(w):
                pass

        on = _median(clock, lambda: mix(True), args.repeats)
        off = _median(clock, lambda: mix(False), args.repeats)
        print(f"merge of {args.candidates} x {args.tensor_mb} MB: {off:.2f} s without the NaN check, "
              f"{on:.2f} s with it (x{on / off:.2f})")


if __name__ == "__main__":
    main()
