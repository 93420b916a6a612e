"""wam.policies.stage_advantage_estimator.evaluate: the measures on inputs whose answer is known by hand."""

import numpy as np
import pytest

from wam.policies.stage_advantage_estimator.evaluate import auroc, jitter, pearson, segment_pairs


def test_auroc_known_values():
    assert auroc([0.9, 0.8, 0.1, 0.2], [True, True, False, False]) == 1.0  # perfectly separated
    assert auroc([0.1, 0.2, 0.9, 0.8], [True, True, False, False]) == 0.0  # perfectly inverted
    assert auroc([0.5, 0.5, 0.5], [True, False, False]) == 0.5  # all ties count half
    # positives 0.8, 0.4; negatives 0.6, 0.2: pairs won (0.8>0.6, 0.8>0.2, 0.4>0.2), lost (0.4<0.6) -> 3/4
    assert auroc([0.8, 0.4, 0.6, 0.2], [True, True, False, False]) == pytest.approx(0.75)
    # one tie (0.6 vs 0.6) among 4 pairs: (2 + 0.5) / 4
    assert auroc([0.6, 0.9, 0.6, 0.1], [True, True, False, False]) == pytest.approx(0.875)
    with pytest.raises(ValueError, match="needs both classes"):
        auroc([0.1, 0.2], [True, True])


def test_pearson_known_values():
    x = np.arange(10.0)
    assert pearson(x, 3 * x + 2) == pytest.approx(1.0)
    assert pearson(x, -0.5 * x) == pytest.approx(-1.0)
    assert pearson([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)  # cov 1.0 / (var 1.25)
    assert pearson([1, -1, 1, -1], [1, 1, -1, -1]) == pytest.approx(0.0)
    assert pearson([2, 2, 2], [1, 2, 3]) == 0.0  # a constant has no correlation (defined as 0)


def test_jitter_and_segment_pairs():
    assert jitter(np.array([0.0, 1.0, 0.0, 1.0])) == 1.0
    assert jitter(np.array([0.0, 0.5, 1.0])) == 0.5
    assert jitter(np.array([3.0])) == 0.0
    assert segment_pairs(2, 6, 3) == [(2, 5), (3, 6)]
    assert segment_pairs(2, 4, 3) == []
