import numpy as np
import pytest

from data.normalize import RunningStats, compute_stats, load_stats, normalize, save_stats, unnormalize


def _data(n=20_000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * [1.0, 5.0, 0.01] + [0.0, 3.0, 1.0]


def test_streaming_stats_match_numpy_within_a_bin():
    x = _data()
    rs = RunningStats(bins=10_000)
    for b in np.array_split(x, 37):  # ranges widen batch by batch: rebinning is exercised
        rs.update(b)
    s = rs.finalize()
    width = (x.max(0) - x.min(0)) / 10_000
    np.testing.assert_allclose(s.mean, x.mean(0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(s.std, x.std(0), rtol=1e-8)
    np.testing.assert_array_equal(s.min, x.min(0))
    np.testing.assert_array_equal(s.max, x.max(0))
    assert np.all(np.abs(s.q01 - np.quantile(x, 0.01, axis=0)) < 3 * width)
    assert np.all(np.abs(s.q99 - np.quantile(x, 0.99, axis=0)) < 3 * width)
    assert s.count == len(x)


def test_normalize_maps_quantiles_and_inverts_exactly():
    x = _data()
    s = compute_stats({"a": [x]})["a"]
    y = normalize(x, s)
    np.testing.assert_allclose(normalize(s.q01[None], s), -1.0, atol=1e-12)
    np.testing.assert_allclose(normalize(s.q99[None], s), 1.0, atol=1e-12)
    np.testing.assert_allclose(unnormalize(y, s), x, atol=1e-9)
    inside = np.mean((y >= -1) & (y <= 1), axis=0)
    assert np.all(inside > 0.97)


def test_degenerate_dimension_maps_to_zero():
    x = np.stack([np.linspace(0, 1, 100), np.full(100, 2.5)], 1)
    s = compute_stats({"a": [x]})["a"]
    y = normalize(x, s)
    assert np.all(y[:, 1] == 0.0)
    np.testing.assert_allclose(unnormalize(y, s)[:, 1], 2.5)


def test_save_load_round_trip_and_errors(tmp_path):
    s = compute_stats({"action": [_data()]})
    save_stats(s, tmp_path / "stats.json")
    back = load_stats(tmp_path / "stats.json")
    np.testing.assert_array_equal(back["action"].q99, s["action"].q99)
    with pytest.raises(ValueError, match="does not match"):
        normalize(np.zeros((4, 5)), back["action"])
    (tmp_path / "bad.json").write_text('{"action": {"mean": [0]}}')
    with pytest.raises(ValueError, match=r"bad.json.*action"):
        load_stats(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="NaN"):
        RunningStats().update(np.array([[np.nan]]))
