"""Training pairs: random Δ of both signs inside the episode, targets from progress, bad lengths named."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _advantage_helpers import annotated_episode, stage_rows, write_dataset

from data.lerobot_layout import DatasetError
from data.reader import LeRobotDataset
from wam.policies.stage_advantage_estimator.data import FixedPairs, PairDataset, PairSource, partner_range
from wam.policies.stage_advantage_estimator.stage_targets import load_episode_stages


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> PairSource:
    rows = [
        stage_rows([0] * 6 + [1] * 4 + [2] * 5 + [3] * 3 + [4] * 2),
        stage_rows([0] * 5 + [1] * 6 + [2] * 3),
    ]
    eps = [annotated_episode(r, meta={"stage_counts": [4]}, seed=i) for i, r in enumerate(rows)]
    ds = LeRobotDataset(write_dataset(tmp_path_factory.mktemp("pairs") / "ds", eps))
    return PairSource(ds, load_episode_stages(ds), ds.stats["observation.state"], (16, 16))


def test_partner_range_bounds():
    assert partner_range(5, 20, 2, 4) == ((1, 3), (7, 9))
    assert partner_range(0, 20, 2, 4)[0][0] > partner_range(0, 20, 2, 4)[0][1]  # nothing before frame 0
    assert partner_range(10, 20, 1, 0) == ((0, 9), (11, 19))  # delta_max 0: the whole episode


def test_pairs_cover_both_signs_within_bounds(source):
    pairs = PairDataset(source, delta_min=2, delta_max=5)
    assert len(pairs) == 20 + 14  # every frame has a partner 2..5 frames away
    np.random.seed(0)
    deltas = []
    for i in range(len(pairs)):
        for _ in range(20):
            item = pairs[i]
            d = int(item["t_b"] - item["t_a"])
            n = source.stages[int(item["episode"])].length
            assert 2 <= abs(d) <= 5 and 0 <= int(item["t_b"]) < n
            deltas.append(d)
    deltas = np.array(deltas)
    assert 0.35 < (deltas < 0).mean() < 0.65  # negative spans are as common as positive ones
    assert set(np.abs(deltas)) == {2, 3, 4, 5}


def test_item_fields_and_target(source):
    item = source.item(0, 3, 12)
    st = source.stages[0]
    assert item["image_a"].shape == (3, 16, 32) and item["image_a"].dtype == torch.uint8
    assert item["state_a"].shape == (8,) and item["state_a"].dtype == torch.float32
    np.testing.assert_allclose(float(item["target"]), st.progress[12] - st.progress[3], atol=1e-6)
    assert float(item["stage_a"]) == 0.0 and float(item["stage_b"]) == pytest.approx(2 / 4)
    back = source.item(0, 12, 3)
    assert float(back["target"]) == pytest.approx(-float(item["target"]))
    raw = source.ds.frames(0, "observation.images.image", [12], (16, 16))[0]
    np.testing.assert_array_equal(item["image_b"][:, :, :16].permute(1, 2, 0).numpy(), raw)  # agentview left


def test_fixed_pairs_are_reproducible(source):
    a, b = FixedPairs(source, 50, seed=3), FixedPairs(source, 50, seed=3)
    assert a.pairs == b.pairs and a.pairs != FixedPairs(source, 50, seed=4).pairs


def test_episode_shorter_than_delta_names_it(source):
    with pytest.raises(DatasetError, match=r"episode 1: 14 frames, shorter than delta_min \+ 1 = 15"):
        PairDataset(source, delta_min=14, delta_max=20)
