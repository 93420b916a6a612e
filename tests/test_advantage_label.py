"""Labelling round trip (wam-advantage label) and consumption of the labels by the WAM trainer."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from _advantage_helpers import annotated_episode, stage_rows, write_dataset

from data.lerobot_layout import DatasetError
from data.normalize import save_stats
from data.reader import LeRobotDataset
from wam.policies.stage_advantage_estimator.cli import main as wam_advantage
from wam.policies.stage_advantage_estimator.label import INDICATOR, VALUE, label_dataset
from wam.policies.stage_advantage_estimator.model import AdvantageEstimator, EstimatorConfig
from wam.policies.stage_advantage_estimator.stage_targets import load_episode_stages
from wam.policies.stage_advantage_estimator.synthetic import write_toy_dataset


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp("label")
    data = write_toy_dataset(root / "toy", 3, 1, size=(16, 16))
    torch.manual_seed(0)
    ckpt = root / "ckpt"
    AdvantageEstimator(EstimatorConfig(image_size=(16, 16), channels=(8, 8), dim=32)).save_pretrained(ckpt)
    save_stats(
        {"observation.state": LeRobotDataset(data).stats["observation.state"]}, ckpt / "norm_stats.json"
    )
    return data, ckpt


def _independent_advantage(ckpt, ds, episode: int, delta: int) -> np.ndarray:
    """A_t recomputed from the raw dataset without the labeller's code path: the frames decoded and put
    side by side here, the state normalised with the checkpoint's own statistics, the estimator called
    directly on every pair (t, min(t + delta, T - 1))."""
    from data.features import AGENTVIEW, STATE, WRIST
    from data.normalize import load_stats, normalize

    model = AdvantageEstimator.from_pretrained(ckpt)
    n = ds.length(episode)
    h, w = model.config.image_size
    views = [ds.frames(episode, key, np.arange(n), (h, w)) for key in (AGENTVIEW, WRIST)]
    images = torch.from_numpy(np.concatenate(views, axis=2)).permute(0, 3, 1, 2).contiguous()
    stats = load_stats(ckpt / "norm_stats.json")[STATE]
    state = torch.from_numpy(normalize(ds.column(STATE, episode).astype(np.float32), stats))
    stage = torch.from_numpy(load_episode_stages(ds)[episode].label.astype(np.float32))
    t = torch.arange(n)
    t2 = torch.clamp(t + delta, max=n - 1)
    with torch.no_grad():
        return model(images[t], state[t], images[t2], state[t2], stage[t]).numpy()


def test_label_in_place_round_trip(toy, tmp_path):
    data = shutil.copytree(toy[0], tmp_path / "ds")
    probe = LeRobotDataset(data)
    want = {e: _independent_advantage(toy[1], probe, e, 8) for e in probe.episode_ids}
    eps = float(np.median(np.concatenate(list(want.values()))))
    rep = label_dataset(data, toy[1], epsilon=eps, delta=8)
    ds = LeRobotDataset(data)  # the labelled dataset still passes every reader check
    assert {INDICATOR, VALUE} <= set(ds.schema.features)
    assert rep.objective == "direct" and rep.frames == sum(len(v) for v in want.values()) == ds.num_frames
    for e in ds.episode_ids:
        a = ds.column(VALUE, e)[:, 0]
        np.testing.assert_allclose(a, want[e], atol=1e-5)
        np.testing.assert_array_equal(ds.column(INDICATOR, e)[:, 0], (a > eps).astype(np.float32))
    info = json.loads((data / "meta/info.json").read_text())["advantage"]
    assert info["delta"] == 8 and info["rule"] == "epsilon" and info["checkpoint"] == str(toy[1].resolve())
    assert 0.4 < rep.positive_fraction < 0.6
    assert {INDICATOR, VALUE} <= set(json.loads((data / "meta/stats.json").read_text()))
    with pytest.raises(DatasetError, match="already labelled"):
        label_dataset(data, toy[1])


def test_per_stage_percentile(toy, tmp_path):
    data = shutil.copytree(toy[0], tmp_path / "ds")
    rep = label_dataset(data, toy[1], percentile=30.0, delta=8)
    ds = LeRobotDataset(data)
    st = load_episode_stages(ds)
    for k in range(8):
        flags = np.concatenate([ds.column(INDICATOR, e)[:, 0][np.minimum(st[e].stage, 7) == k] for e in st])
        values = np.concatenate([ds.column(VALUE, e)[:, 0][np.minimum(st[e].stage, 7) == k] for e in st])
        thr = rep.thresholds[f"{st[0].task} | stage {k}"]
        np.testing.assert_array_equal(flags, (values >= thr).astype(np.float32))
        assert 0.6 <= flags.mean() <= 0.8  # ~70% of each stage's frames are at or above its 30th percentile


def test_cli_copy_leaves_the_source_alone(toy, tmp_path):
    out = tmp_path / "labelled"
    rc = wam_advantage(
        [
            "label",
            "--checkpoint",
            str(toy[1]),
            "--data",
            str(toy[0]),
            "--out",
            str(out),
            "--delta",
            "8",
            "--epsilon",
            "0.01",
        ]
    )
    assert rc == 0
    assert INDICATOR not in LeRobotDataset(toy[0]).schema.features
    labelled = LeRobotDataset(out)
    assert (
        labelled.info["advantage"]["source"] == str(toy[0]) and labelled.info["advantage"]["epsilon"] == 0.01
    )
    assert not list(tmp_path.glob(".labelled*"))  # the temporary copy is gone


def test_cli_bad_input_names_the_episode(toy, tmp_path, capsys):
    short = write_dataset(
        tmp_path / "short",
        [
            annotated_episode(stage_rows([0] * 30 + [1] * 10), meta={"stage_counts": [1]}),
            annotated_episode(stage_rows([0, 0, 1, 1]), meta={"stage_counts": [1]}, seed=1),
        ],
    )
    args = ["label", "--checkpoint", str(toy[1]), "--data", str(short), "--delta", "24"]
    assert wam_advantage(args) == 1
    assert "episode 1: 4 frames, shorter than delta + 1 = 25" in capsys.readouterr().err
    bare = write_dataset(tmp_path / "bare", [annotated_episode(None, length=30)], with_stages=False)
    assert wam_advantage(["label", "--checkpoint", str(toy[1]), "--data", str(bare)]) == 1
    assert (
        "no stage annotations" in capsys.readouterr().err
        and INDICATOR not in LeRobotDataset(bare).schema.features
    )


def test_labels_reach_the_world_action_model(toy, tmp_path):
    """A labelled dataset trains an advantage-conditioned WAM through the trainer; the clip batch carries
    the label at the clip start, and the checkpoint deploys "positive"."""
    from data.clips import ClipConfig, WAMClipDataset, collate_clips
    from wam.policies.world_action_model.model import WorldActionModel
    from wam.training.recipe import load_recipe
    from wam.training.trainer import Trainer

    data = shutil.copytree(toy[0], tmp_path / "ds")
    label_dataset(data, toy[1], epsilon=0.0, delta=8)
    ds = LeRobotDataset(data)
    clips = WAMClipDataset(
        ds,
        ClipConfig(
            n_blocks=1,
            frames_per_block=4,
            action_horizon=4,
            frame_stride=1,
            height=16,
            width=32,
            advantage_key=INDICATOR,
        ),
    )
    batch = collate_clips([clips[i] for i in (0, 7, 40)])
    want = [[float(ds.column(INDICATOR, int(e))[int(t), 0])] for e, t in clips.starts[[0, 7, 40]]]
    assert batch["advantage"].tolist() == want and batch["advantage_mask"].all()

    recipe = load_recipe(
        "recipes/tiny/joint.yaml",
        [
            f"data.path={data}",
            f"output_dir={tmp_path / 'run'}",
            "max_steps=2",
            "save_every=2",
            "num_workers=0",
            "batch_size=2",
            "data.advantage_key=advantage",
            "model.advantage_condition=true",
            "model.n_blocks=1",
            "model.window=1",
            "data.frame_stride=1",
            "model.action_horizon=8",
            "logging.tensorboard=false",
        ],
    )
    result = Trainer(recipe).fit()
    model = WorldActionModel.from_pretrained(result.checkpoint)
    assert model.config.advantage_condition and model.extra_conditioner.deploy == "positive"
    # the trained embedding moved away from its initial value: the indicator got gradients
    torch.manual_seed(recipe.seed)
    init = WorldActionModel(model.config).extra_conditioner.table.weight
    assert not torch.allclose(init, model.extra_conditioner.table.weight)


def test_stage_reading_follows_the_checkpoint_recipe(tmp_path):
    from wam.policies.stage_advantage_estimator.label import _stage_reading

    assert _stage_reading(tmp_path, None, None) == ("stage_index", 1)  # no config.json: the defaults
    (tmp_path / "config.json").write_text(
        json.dumps({"data": {"stage_key": "stage_max", "min_stage_frames": 3}})
    )
    assert _stage_reading(tmp_path, None, None) == ("stage_max", 3)
    assert _stage_reading(tmp_path, "stage_index", 1) == ("stage_index", 1)  # explicit arguments win


def test_each_block_of_a_clip_carries_its_own_label(tmp_path):
    """The indicator is estimated per chunk: a clip of several blocks carries the label at each block's
    first action step, masked past the episode's end."""
    from _advantage_helpers import annotated_episode

    from data.clips import ClipConfig, WAMClipDataset
    from data.features import FeatureSpec, Schema, libero_features
    from data.writer import DatasetWriter

    feats = {**libero_features((16, 16)), "advantage": FeatureSpec("advantage", "float32", (1,))}
    with DatasetWriter(tmp_path / "ds", Schema(feats), resume=False) as w:
        for i, n in enumerate((30, 17)):
            ep = annotated_episode(None, length=n, seed=i)
            ep.columns["advantage"] = ((np.arange(n) // 3 + i) % 2).astype(np.float32)[:, None]
            w.add(ep)
    ds = LeRobotDataset(tmp_path / "ds")
    blocks = WAMClipDataset(ds, ClipConfig(n_blocks=3, frames_per_block=4, action_horizon=4, frame_stride=1,
                                           height=16, width=32, advantage_key="advantage"))
    seen = set()
    for k in range(len(blocks)):
        e, t0 = (int(v) for v in blocks.starts[k])
        item, column, n = blocks[k], ds.column("advantage", e)[:, 0], ds.length(e)
        starts = [t0 + 4 * b for b in range(3)]
        assert item["advantage_mask"].tolist() == [t < n for t in starts]
        assert item["advantage"].tolist() == [float(column[min(t, n - 1)]) for t in starts]
        seen.add(tuple(item["advantage"].tolist()))
    assert len(seen) >= 4  # the blocks of one clip differ: not one label for the clip
