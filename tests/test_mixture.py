"""Training on a mixture of datasets (``data.mix``, :mod:`data.mixture`): statistics of the union computed
from the parts, samples drawn by weight with exact resume, the composition in every checkpoint, and the
parts' disagreements refused by name."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from data.features import ACTION, STATE
from data.lerobot_layout import DatasetError
from data.mixture import check_parts, combine_moments, mixture_stats, sample_weights
from data.normalize import RunningStats, load_stats
from data.synthetic import write_synthetic_dataset, write_synthetic_state_dataset
from wam.core.schema import ConfigError
from wam.policies.privileged_state_data import open_dataset
from wam.policies.privileged_state_tiny import OBJECTS, TASK
from wam.training.data import ShardedSampler
from wam.training.recipe import load_recipe

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "state" / "libero_spatial.yaml"
LENGTHS_A, LENGTHS_B = [30, 40], [50, 20]


@pytest.fixture(scope="module")
def parts(tmp_path_factory) -> tuple[Path, Path, Path]:
    """Two parts of different action spread, and one dataset holding the episodes of both."""
    root = tmp_path_factory.mktemp("mix")
    write_synthetic_state_dataset(root / "a", LENGTHS_A, OBJECTS, TASK, seed=0, action_scale=0.3)
    write_synthetic_state_dataset(
        root / "b", LENGTHS_B, OBJECTS, TASK, seed=1, action_scale=0.9, first_trial=1100
    )
    return root / "a", root / "b"


def test_mixture_statistics_are_those_of_the_union_not_an_average(parts):
    a, b = (open_dataset(str(p)) for p in parts)
    mixed = mixture_stats([a, b], (STATE, ACTION))
    for key in (STATE, ACTION):
        x = np.concatenate([ds.column(key, e) for ds in (a, b) for e in ds.episode_ids]).astype(np.float64)
        got = mixed[key]
        assert got.count == len(x) == sum(LENGTHS_A + LENGTHS_B)
        for field in ("mean", "std", "min", "max"):  # exact from the parts' sufficient statistics
            np.testing.assert_allclose(getattr(got, field), getattr(np, field)(x, 0), rtol=1e-6, atol=1e-9)
        union = RunningStats()  # the quantiles: one pass over the union, as over one dataset holding both
        union.update(x)
        np.testing.assert_allclose(got.q99, union.finalize().q99, atol=1e-6)
        np.testing.assert_allclose(got.q01, union.finalize().q01, atol=1e-6)
        order, tol = np.sort(x, 0), (x.max(0) - x.min(0)) / 10_000 + 1e-9  # tol: one histogram bin
        # and they sit among the union's own order statistics around 1 % and 99 %
        assert (order[-4] - tol <= got.q99).all() and (got.q99 <= order[-1] + tol).all()
        assert (order[0] - tol <= got.q01).all() and (got.q01 <= order[3] + tol).all()
    averaged = (a.stats[ACTION].q01 + b.stats[ACTION].q01) / 2
    assert np.abs(averaged - mixed[ACTION].q01).max() > 0.1  # the parts differ: an average would be wrong
    assert mixture_stats([a], (ACTION,))[ACTION] == a.stats[ACTION]  # one part: its own


def test_combined_moments_match_numpy_on_the_concatenation():
    rng = np.random.default_rng(0)
    xs = [rng.normal(m, s, (n, 3)) for m, s, n in ((0, 1, 50), (3, 0.5, 10), (-1, 2, 200))]
    parts = []
    for x in xs:
        rs = RunningStats()
        rs.update(x)
        parts.append(rs.finalize())
    got, x = combine_moments(parts), np.concatenate(xs)
    assert got["count"] == len(x)
    np.testing.assert_allclose(got["mean"], x.mean(0), rtol=1e-10)
    np.testing.assert_allclose(got["std"], x.std(0), rtol=1e-10)
    np.testing.assert_allclose(got["min"], x.min(0))
    np.testing.assert_allclose(got["max"], x.max(0))


def test_samples_are_drawn_by_weight_and_each_epoch_reproducibly():
    w = sample_weights([1000, 3000], [3.0, 1.0])  # part 0 gets 3/4 of the samples though it is smaller
    assert w.shape == (4000,) and w.sum() == pytest.approx(1.0)
    sampler = ShardedSampler(4000, 100, rank=0, world=1, seed=5, weights=w)
    drawn = np.array([i for _, i in sampler])
    assert len(drawn) == 4000
    assert abs((drawn < 1000).mean() - 0.75) < 0.03
    assert len(np.unique(drawn[drawn < 1000])) < 1000 * 0.99  # with replacement: part 0 repeats
    again = ShardedSampler(4000, 100, rank=0, world=1, seed=5, weights=w)
    assert [i for _, i in again] == drawn.tolist()
    again.set_position(0, 7)  # resume mid-epoch: the same draw from batch 7 on
    assert [i for _, i in again] == drawn[700:].tolist()
    sampler.set_position(1)
    assert [i for _, i in sampler] != drawn.tolist()
    with pytest.raises(ValueError, match="sampler weights"):
        ShardedSampler(4000, 100, 0, 1, 5, weights=w[:10])


def test_a_state_policy_trains_on_a_mixture_and_its_checkpoint_records_the_composition(parts, tmp_path):
    from wam.training.cli import main as wam_train

    a, b = parts
    run = tmp_path / "run"
    mix = f"[{{path: {a}, weight: 3}}, {{path: {b}, weight: 1}}]"
    args = [str(RECIPE), "data.path=", f"data.mix={mix}", f"output_dir={run}", "max_steps=6", "save_every=6",
            "eval_every=6", "eval_batches=1", "batch_size=16", "data.val_episodes=0", "model.dim=32",
            "model.heads=2", "model.encoder_layers=1", "model.expert_layers=1", "log_every=3"]
    assert wam_train(args) == 0
    ckpt = run / "checkpoint-6"
    prov = json.loads((ckpt / "provenance.json").read_text())
    assert prov["datasets"] == [str(a), str(b)] and prov["episodes"] == 4
    assert prov["scenes"]["libero_spatial/0"]["sampled"] == {"7": [1000, 1001, 1100, 1101]}
    assert [(p["path"], p["share"], p["episodes"], p["samples"]) for p in prov["mixture"]] == [
        (str(a), 0.75, 2, sum(LENGTHS_A)),
        (str(b), 0.25, 2, sum(LENGTHS_B)),
    ]
    stats = load_stats(ckpt / "norm_stats.json")
    want = mixture_stats([open_dataset(str(a)), open_dataset(str(b))], (ACTION,))[ACTION]
    np.testing.assert_allclose(stats[ACTION].q99, want.q99)
    assert stats[ACTION].count == sum(LENGTHS_A + LENGTHS_B)
    recipe = json.loads((ckpt / "config.json").read_text())
    assert recipe["data"]["mix"] == [{"path": str(a), "weight": 3.0}, {"path": str(b), "weight": 1.0}]


@pytest.mark.parametrize("weight", ["0", "-1", ".nan", ".inf"])
def test_a_bad_weight_is_refused_before_training(parts, weight):
    # a non-finite float is the schema's own refusal, 0 and -1 the part's
    named = r"data\.mix(\[0\]\.weight must be a finite number|: the weight of .*a must be a finite)"
    with pytest.raises(ConfigError, match=named):
        load_recipe(RECIPE, ["data.path=", f"data.mix=[{{path: {parts[0]}, weight: {weight}}}]"])


def test_path_and_mix_together_and_a_missing_part_are_refused(parts, tmp_path):
    with pytest.raises(ConfigError, match="give data.path or data.mix, not both"):
        load_recipe(RECIPE, [f"data.path={parts[0]}", f"data.mix=[{{path: {parts[1]}}}]"])
    with pytest.raises(ConfigError, match=r"data\.mix\[1\]\.path = '.*nowhere' \(dir not found\)"):
        load_recipe(RECIPE, ["data.path=", f"data.mix=[{{path: {parts[0]}}}, {{path: {tmp_path}/nowhere}}]"])


def test_parts_that_disagree_are_refused_by_name(parts, tmp_path):
    a = open_dataset(str(parts[0]))
    write_synthetic_dataset(tmp_path / "video", [5], size=(16, 16))  # no privileged scene state
    from data.reader import LeRobotDataset

    video = LeRobotDataset(tmp_path / "video", check_videos=False)
    with pytest.raises(DatasetError, match=r"video/meta/info.json has no features \['observation.env"):
        check_parts([a, video], ("observation.environment_state",))
    info = json.loads((parts[1] / "meta" / "info.json").read_text())
    for field, change in (("fps", lambda i: i.update(fps=10)), ("action", None)):
        other = tmp_path / f"other_{field}"
        write_synthetic_state_dataset(other, [10], OBJECTS, TASK, seed=2)
        doc = json.loads((other / "meta" / "info.json").read_text())
        if change:
            change(doc)
        else:
            doc["features"][ACTION]["names"] = [*info["features"][ACTION]["names"][:6], "gripper_abs"]
        (other / "meta" / "info.json").write_text(json.dumps(doc))
        want = "fps: 10 against 20" if change else "the action convention: names"
        match = rf"other_{field}/meta/info.json and .*a/meta/info.json disagree on {want}"
        with pytest.raises(DatasetError, match=match):
            check_parts([a, open_dataset(str(other))])
