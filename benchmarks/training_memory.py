"""Peak memory of a training run per model variant, at the tiny recipes' config (and at 160x320).

Each variant runs in a fresh process: the real Trainer on a synthetic LeRobot dataset for a few steps
(no checkpoint). On CPU the peak is the process's VmHWM (reset just before ``fit``, read after), reported
with the resident size before ``fit`` (imports, dataset) and the model's parameter count; on a GPU it is
``torch.cuda.max_memory_allocated``.

    nice -n 10 .venv/bin/python benchmarks/training_memory.py [--size 64x128 160x320] [--batch 2]
        [--variants joint] [--gradient-checkpointing]   # the latter: each run without and with it
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("action_only", "alignment", "joint", "self_feedback")


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def child(variant: str, data: str, size: str, batch: int, steps: int, ckpt: bool) -> None:
    import torch

    from wam.training.recipe import load_recipe
    from wam.training.trainer import Trainer

    h, w = (int(v) for v in size.split("x"))
    out = tempfile.mkdtemp(prefix="bench_mem_")
    recipe = load_recipe(ROOT / "recipes" / "tiny" / f"{variant}.yaml", [
        f"data.path={data}", f"output_dir={out}/run", f"batch_size={batch}", "max_steps=1000",
        "num_workers=0",
        "logging.tensorboard=false", f"model.image_size=[{h},{w}]",
        f"gradient_checkpointing={'true' if ckpt else 'false'}"])
    trainer = Trainer(recipe)
    cuda = torch.cuda.is_available()
    before = _status_kb("VmRSS")
    Path("/proc/self/clear_refs").write_text("5")  # reset VmHWM (peak RSS) to the current RSS
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    trainer.fit(until_step=steps)
    params = sum(p.numel() for p in trainer.model.parameters())
    print(json.dumps({
        "variant": variant, "size": size, "batch": batch, "params": params, "gradient_checkpointing": ckpt,
        "rss_before_mib": before / 1024, "peak_rss_mib": _status_kb("VmHWM") / 1024,
        "cuda_peak_mib": torch.cuda.max_memory_allocated() / 2**20 if cuda else None,
    }))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--size", nargs="+", default=["64x128", "160x320"])
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    p.add_argument("--gradient-checkpointing", action="store_true",
                   help="run every configuration without and with gradient checkpointing")
    p.add_argument("--child", nargs=2, metavar=("VARIANT", "DATA"), help=argparse.SUPPRESS)
    p.add_argument("--child-size", default="64x128", help=argparse.SUPPRESS)
    p.add_argument("--child-ckpt", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        child(args.child[0], args.child[1], args.child_size, args.batch, args.steps, args.child_ckpt)
        return
    from data.synthetic import write_synthetic_dataset

    with tempfile.TemporaryDirectory(prefix="bench_mem_data_") as tmp:
        data = Path(tmp) / "ds"
        write_synthetic_dataset(data, [120, 140, 160], size=(128, 128))
        print("| image | variant | grad. ckpt | parameters | RSS before fit MiB | peak RSS in fit MiB "
              f"| peak - before MiB |  batch {args.batch}, {args.steps} steps, fp32, CPU")
        modes = (False, True) if args.gradient_checkpointing else (False,)
        for size, variant, ckpt in ((s, v, c) for s in args.size for v in args.variants for c in modes):
            cmd = [sys.executable, __file__, "--child", variant, str(data), "--child-size", size,
                   "--batch", str(args.batch), "--steps", str(args.steps), *(["--child-ckpt"] * ckpt)]
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
            if proc.returncode:
                raise RuntimeError(proc.stderr[-2000:])
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            extra = f" (CUDA peak {r['cuda_peak_mib']:.0f} MiB)" if r["cuda_peak_mib"] else ""
            print(f"| {size} | {variant} | {'on' if ckpt else 'off'} | {r['params']:,} | "
                  f"{r['rss_before_mib']:.0f} | "
                  f"{r['peak_rss_mib']:.0f} | {r['peak_rss_mib'] - r['rss_before_mib']:.0f}{extra} |",
                  flush=True)


if __name__ == "__main__":
    main()
