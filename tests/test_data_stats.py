"""Dataset statistics written at collection time against a direct numpy computation."""

import json

import numpy as np
import pytest

from data import lerobot_layout as layout
from data.features import STATE
from data.normalize import load_stats, normalize, unnormalize
from data.reader import LeRobotDataset
from data.synthetic import write_synthetic_dataset


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = tmp_path_factory.mktemp("stats") / "ds"
    eps = write_synthetic_dataset(root, [80, 33, 120, 57, 90], size=(32, 32))
    return root, eps


@pytest.mark.parametrize("key", [STATE, "action"])
def test_stats_json_matches_numpy(written, key):
    root, eps = written
    x = np.concatenate([ep.columns[key] for ep in eps]).astype(np.float64)
    s = load_stats(root / layout.STATS)[key]
    width = (x.max(0) - x.min(0)) / 10_000
    assert s.count == len(x)
    np.testing.assert_allclose(s.mean, x.mean(0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(s.std, x.std(0), rtol=1e-6)
    np.testing.assert_array_equal(s.min, x.min(0))
    np.testing.assert_array_equal(s.max, x.max(0))
    # with a few hundred frames the quantile's definition matters (numpy interpolates between order
    # statistics, the histogram within a bin): the streamed value must lie between the order
    # statistics around rank q (n - 1), up to one bin width
    xs = np.sort(x, axis=0)
    for q, got in ((0.01, s.q01), (0.99, s.q99)):
        r = q * (len(x) - 1)
        lo, hi = xs[max(int(np.floor(r)) - 1, 0)], xs[min(int(np.ceil(r)) + 1, len(x) - 1)]
        assert np.all((got >= lo - 2 * width) & (got <= hi + 2 * width)), (q, got, lo, hi)


def test_reader_recomputes_missing_quantiles_and_reads_lerobot_counts(written, tmp_path):
    root, eps = written
    raw = json.loads((root / layout.STATS).read_text())
    # a public LeRobot stats.json: count as a one-element list, and (older releases) no quantiles
    raw[STATE]["count"] = [raw[STATE]["count"]]
    del raw["action"]["q01"], raw["action"]["q99"]
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    (copy / layout.STATS).write_text(json.dumps(raw))
    ds = LeRobotDataset(copy)
    ref = LeRobotDataset(root).stats
    assert ds.stats[STATE].count == ref[STATE].count
    np.testing.assert_allclose(ds.stats["action"].q99, ref["action"].q99)
    # normalisation through the one module: inverse exact, quantiles map to -1 / +1
    a = ds.column("action", 2)
    np.testing.assert_allclose(
        unnormalize(normalize(a, ds.stats["action"]), ds.stats["action"]), a, atol=1e-6
    )
