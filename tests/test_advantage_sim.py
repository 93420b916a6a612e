"""Stage advantage on real LIBERO rollouts with injected failures (slow: builds the data in the simulator).

Oracle demonstrations of libero_spatial task 0 plus DAgger-style recovery episodes train the estimator;
held-out episodes with an injected partial drop (gripper forced open while carrying, then the oracle
re-plans and recovers) test it (:mod:`data.failure_rollouts`). Set ``WAM_ADVANTAGE_LIBERO`` to a folder
``benchmarks/advantage_libero_data.py`` built to skip the ~15 minutes of simulation.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

pytestmark = [pytest.mark.slow, pytest.mark.sim]

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def libero(tmp_path_factory) -> Path:
    cached = os.environ.get("WAM_ADVANTAGE_LIBERO")
    if cached:
        return Path(cached)
    from data.failure_rollouts import build

    root = tmp_path_factory.mktemp("libero_adv")
    build(
        root,
        "libero_spatial",
        0,
        n_nominal=6,
        n_failure=3,
        n_eval_nominal=1,
        n_eval_failure=3,
        size=64,
        drop_after=6,
        fail_steps=15,
    )
    return root


def test_estimator_on_libero_ranks_failure_below_recovery(libero, tmp_path):
    from wam.policies.stage_advantage_estimator.evaluate import measure_estimator
    from wam.training.recipe import load_recipe
    from wam.training.trainer import Trainer

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        overrides = [f"data.path={libero / 'train'}", f"output_dir={tmp_path / 'direct'}", "max_steps=1500",
                     "save_every=1500", "seed=0", "eval_every=0", "data.val_episodes=0",
                     "model.objective=direct", "model.use_stage=true", "data.delta_max=48",
                     "data.stage_key=stage_index"]
        ckpt = Trainer(load_recipe(ROOT / "recipes" / "tiny" / "advantage.yaml", overrides)).fit().checkpoint
        m = measure_estimator(ckpt, libero / "eval", delta=24, gap=12)
    finally:
        torch.set_num_threads(threads)
    print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in m.items()})
    # figures of the 8 + 4 episode build: benchmarks/results/advantage.md
    assert m["pair_pearson"] > 0.75
    assert m["auroc"] > 0.9
    neg, total = (int(v) for v in m["failure_segments_negative"].split("/"))
    assert neg >= np.ceil(total / 2)
