"""Direct stage advantage vs value difference on the same held-out data ([Chi0]'s stability claim, measured).

Every variant is trained by the common trainer from ``recipes/tiny/advantage.yaml`` with the same
encoder, data, steps, learning rate and seed; only the objective / stage input differ:

* ``direct``: A = f(s, s' | g) (Stage Advantage, [Chi0] Eq. 3);
* ``direct_nostage``: A = f(s, s') (no stage label);
* ``value``: A = V(s') - V(s), V without stage label ([Chi0]'s value-difference baseline);
* ``value_stage``: A = V(s' | g') - V(s | g).

Measured on held-out episodes (never trained on), identical for every variant:

* **pairs**: 1024 fixed random pairs of the nominal episodes (any Δ, both signs): MAE, RMSE and Pearson r
  of A against the true ``clip(p(s') - p(s), -1, 1)``;
* **curves**: per frame, ``A_t = f(s_t, s_{t+Δ})`` with the labeller's fixed Δ over every held-out frame
  (failure episodes included): MAE to the true curve, **jitter** = mean ``|A_{t+1} - A_t|`` against the true
  curve's own, and the excess jitter ``mean |e_{t+1} - e_t|`` of the error ``e = A - A_true``;
* **failure ranking**: AUROC of the pairs (span >= ``--gap``) inside failure segments (negatives) against
  those inside recovery segments (positives), and how many whole failure segments get A < 0.

Medians and ranges over ``--seeds``. Data: ``toy`` (the procedural world of
:mod:`wam.policies.stage_advantage_estimator.synthetic`, written here) or a folder with ``train/`` and
``eval/`` datasets
(``benchmarks/advantage_libero_data.py``). Usage::

    nice -n 10 .venv/bin/python benchmarks/advantage_compare.py --data toy --steps 600 --delta 8
    nice -n 10 .venv/bin/python benchmarks/advantage_compare.py --data runs/advantage/libero_spatial_0 \\
        --steps 1500 --delta 24 --gap 24
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import time
from pathlib import Path

import torch

from wam.core.fileio import write_json_atomic
from wam.policies.stage_advantage_estimator.evaluate import measure_estimator

VARIANTS = {
    "direct": ["model.objective=direct", "model.use_stage=true"],
    "direct_nostage": ["model.objective=direct", "model.use_stage=false"],
    "value": ["model.objective=value", "model.use_stage=false"],
    "value_stage": ["model.objective=value", "model.use_stage=true"],
}


def train(variant: str, data: Path, out: Path, steps: int, seed: int, extra: list[str]) -> Path:
    from wam.training.recipe import load_recipe
    from wam.training.trainer import Trainer

    run = out / f"{variant}_s{seed}"
    if (run / f"checkpoint-{steps}").is_dir():
        return run / f"checkpoint-{steps}"
    shutil.rmtree(run, ignore_errors=True)
    recipe = load_recipe(
        "recipes/tiny/advantage.yaml",
        [
            f"data.path={data}",
            f"output_dir={run}",
            f"max_steps={steps}",
            f"save_every={steps}",
            f"seed={seed}",
            "eval_every=0",
            "data.val_episodes=0",
            *VARIANTS[variant],
            *extra,
        ],
    )
    return Trainer(recipe).fit().checkpoint


def toy_data(out: Path) -> Path:
    from wam.policies.stage_advantage_estimator.synthetic import write_toy_dataset

    root = out / "toy_data"
    if not (root / "eval" / "meta" / "info.json").is_file():
        shutil.rmtree(root, ignore_errors=True)
        write_toy_dataset(root / "train", n_nominal=16, n_recovery=8, seed=0)
        write_toy_dataset(root / "eval", n_nominal=4, n_failure=8, seed=1)
    return root


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="toy", help="'toy' or a folder holding train/ and eval/ datasets")
    p.add_argument("--out", type=Path, default=Path("runs/advantage/compare"))
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--delta", type=int, default=8, help="fixed Δ of the per-frame curves (frames)")
    p.add_argument("--gap", type=int, default=8, help="shortest span of the failure / recovery pairs")
    p.add_argument("--delta-max", type=int, default=12, help="training pairs: largest |Δ| (0 = any)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="more recipe overrides")
    a = p.parse_args()
    torch.set_num_threads(1)  # 2 shared cores: one thread per process is fastest
    out = a.out if a.data == "toy" else a.out / Path(a.data).name
    out.mkdir(parents=True, exist_ok=True)
    root = toy_data(out) if a.data == "toy" else Path(a.data)
    extra = [f"data.delta_max={a.delta_max}", *a.set]
    results: dict[str, list[dict]] = {}
    for seed in a.seeds:
        for v in a.variants:
            t0 = time.perf_counter()
            ckpt = train(v, root / "train", out, a.steps, seed, extra)
            t1 = time.perf_counter()
            measured = measure_estimator(ckpt, root / "eval", a.delta, a.gap)
            r = {"seed": seed, "train_s": round(t1 - t0, 1), **measured}
            results.setdefault(v, []).append(r)
            print(v, json.dumps(r), flush=True)
    doc = {"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()}, "results": results}
    write_json_atomic(out / "results.json", doc, indent=1)
    keys = ["pair_mae", "pair_pearson", "curve_mae", "jitter", "jitter_excess", "auroc"]
    print(f"\n| variant | {' | '.join(keys)} | failure segments A<0 |")
    print("|---" * (len(keys) + 2) + "|")
    for v, rs in results.items():
        cells = []
        for k in keys:
            vals = [r[k] for r in rs if k in r]
            cells.append(f"{statistics.median(vals):.3f} ({min(vals):.3f}–{max(vals):.3f})" if vals else "–")
        neg = ", ".join(str(r.get("failure_segments_negative", "–")) for r in rs)
        print(f"| {v} | {' | '.join(cells)} | {neg} |")
    true_j = statistics.median(r["jitter_true"] for rs in results.values() for r in rs)
    print(f"\ntrue curve jitter: {true_j:.4f}")


if __name__ == "__main__":
    main()
