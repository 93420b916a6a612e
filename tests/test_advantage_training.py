"""The estimator trained by the common trainer tracks held-out progress and ranks failure below recovery.

Data: the toy stage world (:mod:`wam.policies.stage_advantage_estimator.synthetic`). Training: 16 nominal
demonstrations and
8 DAgger-style recovery episodes (they start in a dropped-object state and hold only the corrective
demonstration). Evaluation: other episodes (another seed): 3 nominal, and 6 with an injected partial
drop followed by the recovery. The failure segments are never seen in training.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from data.normalize import load_stats
from data.reader import LeRobotDataset
from wam.policies.stage_advantage_estimator import evaluate as ev
from wam.policies.stage_advantage_estimator.data import FixedPairs, PairSource
from wam.policies.stage_advantage_estimator.model import AdvantageEstimator
from wam.policies.stage_advantage_estimator.stage_targets import load_episode_stages
from wam.policies.stage_advantage_estimator.synthetic import write_toy_dataset

GAP = 8  # frames: the shortest span of the segment pairs compared


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from wam.training.recipe import load_recipe
    from wam.training.trainer import Trainer

    root = tmp_path_factory.mktemp("adv_train")
    train = write_toy_dataset(root / "train", n_nominal=16, n_recovery=8, seed=0)
    held = write_toy_dataset(root / "eval", n_nominal=3, n_failure=6, seed=1)
    recipe = load_recipe(
        "recipes/tiny/advantage.yaml",
        [
            f"data.path={train}",
            f"output_dir={root / 'run'}",
            "max_steps=600",
            "save_every=600",
            "eval_every=0",
            "data.val_episodes=0",
            "data.delta_max=12",
        ],
    )
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # shared 2-core machine: one thread is ~4x faster than two under load
    try:
        ckpt = Trainer(recipe).fit().checkpoint
    finally:
        torch.set_num_threads(threads)
    model = AdvantageEstimator.from_pretrained(ckpt)
    ds = LeRobotDataset(held)
    stats = load_stats(ckpt / "norm_stats.json")["observation.state"]
    return model, PairSource(ds, load_episode_stages(ds), stats, model.config.image_size), ds, stats


def _failures(ds):
    for e in ds.episode_ids:
        r = ds.row(e)
        if r["failure_start"] >= 0:
            yield e, r["failure_start"], r["failure_end"], r["recovery_end"]


def _predict(model, source, episode, pairs):
    batch = torch.utils.data.default_collate([source.item(episode, a, b) for a, b in pairs])
    with torch.no_grad():
        return model.predict(batch).numpy()


def test_checkpoint_is_a_model_folder(trained):
    model = trained[0]
    assert model.config.objective == "direct" and not model.training


def test_held_out_pairs_track_the_true_progress_difference(trained, record_property):
    model, source, ds, stats = trained
    nominal = {e: s for e, s in source.stages.items() if ds.row(e)["failure_start"] < 0}
    out = ev.predict_pairs(
        model, FixedPairs(PairSource(ds, nominal, stats, model.config.image_size), 512, seed=3)
    )
    r = ev.pearson(out["pred"], out["target"])
    mae = float(np.abs(out["pred"] - out["target"]).mean())
    record_property("pearson", r)
    print(f"held-out pairs: pearson {r:.3f}, MAE {mae:.3f}")
    assert r > 0.9 and mae < 0.15


def test_ranks_recovery_above_failure(trained, record_property):
    model, source, ds, _ = trained
    scores, labels, ends = [], [], []
    for e, fs, fe, re in _failures(ds):
        fail = [(a, b) for a in range(fs, fe + 1) for b in range(a + GAP, fe + 1)]
        rec = [(a, b) for a in range(fe, re + 1) for b in range(a + GAP, re + 1)]
        scores += list(_predict(model, source, e, fail + rec))
        labels += [False] * len(fail) + [True] * len(rec)
        ends.append(_predict(model, source, e, [(fs, fe), (fe, re)]))
    auc = ev.auroc(scores, labels)
    ends = np.array(ends)
    record_property("auroc", auc)
    fmt = lambda v: " ".join(f"{x:+.2f}" for x in v)  # noqa: E731
    print(
        f"failure vs recovery pairs (span >= {GAP}): AUROC {auc:.3f}; whole segments: "
        f"failure A {fmt(ends[:, 0])}, recovery A {fmt(ends[:, 1])}"
    )
    assert auc > 0.8
    assert (ends[:, 0] < 0).all() and ends[:, 0].max() < ends[:, 1].min()
