"""Candidate checks and the streamed float64 weighted sum (wam/merge/candidates.py)."""

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from data.normalize import FeatureStats, load_stats, save_stats
from wam.merge.candidates import Candidates, MergeInputError, check_weights


def _checkpoint(folder, tensors, config=None, stats=None, shards=None):
    """A checkpoint folder with ``tensors`` (one file, or ``shards``: file name -> tensor names)."""
    folder.mkdir(parents=True)
    if shards is None:
        save_file(tensors, folder / "model.safetensors", metadata={"format": "pt"})
    else:
        wm = {}
        for file, names in shards.items():
            save_file({n: tensors[n] for n in names}, folder / file, metadata={"format": "pt"})
            wm.update({n: file for n in names})
        (folder / "model.safetensors.index.json").write_text(json.dumps({"metadata": {}, "weight_map": wm}))
    (folder / "model_config.json").write_text(json.dumps(config or {"model_type": "t", "width": 4}))
    if stats is not None:
        save_stats(stats, folder / "norm_stats.json")
    return folder


def _tensors(seed):
    g = torch.Generator().manual_seed(seed)
    return {
        "a.weight": torch.randn(5, 3, generator=g),
        "b.weight": torch.randn(7, generator=g).to(torch.bfloat16),
        "c.half": torch.randn(2, 2, generator=g).half(),
        "scalar": torch.randn((), generator=g, dtype=torch.float64),
        "counter": torch.tensor([seed, 10 * seed], dtype=torch.int64),
        "mask": torch.tensor([True, seed % 2 == 0]),
    }


def _stats(seed):
    rng = np.random.default_rng(seed)
    lo = rng.normal(size=3)
    return {"action": FeatureStats(mean=rng.normal(size=3), std=rng.random(3) + 0.1, min=lo - 1, max=lo + 2,
                                   q01=lo, q99=lo + 1, count=100 * (seed + 1))}


def _family(tmp_path, n=3, **kw):
    return [_checkpoint(tmp_path / f"c{i}", _tensors(i), stats=_stats(i), **kw) for i in range(n)]


def test_average_is_the_exact_float64_mean_cast_to_the_stored_dtype(tmp_path):
    folders = _family(tmp_path, 3)
    cands = Candidates(folders)
    mixed = dict(cands.iter_mixed([1 / 3] * 3, group_bytes=16))  # tiny groups: many file openings
    src = [load_file(f / "model.safetensors") for f in folders]
    for name in ("a.weight", "b.weight", "c.half", "scalar"):
        dtype = src[0][name].dtype
        assert mixed[name].dtype == dtype
        # bit-exact: the float64 sum of (1/3) x_i, rounded once to the stored dtype
        want = sum((1 / 3) * s[name].double() for s in src).to(dtype)
        assert torch.equal(mixed[name], want), name
        if dtype != torch.float64:  # ...which is the exact mean correctly rounded (ties aside)
            mean = sum(s[name].double() for s in src) / 3
            ulp = torch.finfo(dtype).eps * mixed[name].double().abs().clamp_min(torch.finfo(dtype).tiny)
            assert ((mixed[name].double() - mean).abs() <= 0.5 * ulp * (1 + 1e-6)).all(), name
    # summing in the stored dtype would not be exact: bf16 arithmetic rounds every partial sum
    b16 = [s["b.weight"] for s in src]
    assert not torch.equal((b16[0] / 3 + b16[1] / 3 + b16[2] / 3), mixed["b.weight"])
    assert set(mixed) == set(src[0])


def test_weighted_sum_matches_hand_computation_and_skips_zero_weights(tmp_path):
    folders = _family(tmp_path, 3)
    cands = Candidates(folders)
    opened = []
    read = cands.read
    cands.read = lambda i, names: (opened.append(i), read(i, names))[1]
    mixed = dict(cands.iter_mixed([0.25, 0.75, 0.0]))
    assert 2 not in opened  # a zero-weight candidate is never read
    src = [load_file(f / "model.safetensors") for f in folders]
    want = (0.25 * src[0]["a.weight"].double() + 0.75 * src[1]["a.weight"].double()).float()
    torch.testing.assert_close(mixed["a.weight"], want, rtol=0, atol=0)
    # non-floating tensors come from the highest-weight candidate, unchanged
    assert torch.equal(mixed["counter"], src[1]["counter"])
    assert torch.equal(mixed["mask"], src[1]["mask"])
    assert not torch.equal(src[0]["counter"], src[1]["counter"])


def test_norm_stats_are_mixed_with_the_same_weights(tmp_path):
    cands = Candidates(_family(tmp_path, 2))
    mixed = cands.mixed_norm_stats([0.3, 0.7])["action"]
    s0, s1 = (load_stats(tmp_path / f"c{i}" / "norm_stats.json")["action"] for i in range(2))
    for key in ("mean", "std", "min", "max", "q01", "q99"):
        np.testing.assert_allclose(getattr(mixed, key), 0.3 * getattr(s0, key) + 0.7 * getattr(s1, key))
    assert mixed.count == round(0.3 * 100 + 0.7 * 200)


def test_sharded_checkpoints_are_read_through_their_index(tmp_path):
    shards = {"model-00001-of-00002.safetensors": ["a.weight", "counter", "mask"],
              "model-00002-of-00002.safetensors": ["b.weight", "c.half", "scalar"]}
    folders = _family(tmp_path, 2, shards=shards)
    cands = Candidates(folders)
    assert cands.sharded
    mixed = dict(cands.iter_mixed([0.5, 0.5]))
    a = [load_file(f / "model-00001-of-00002.safetensors")["a.weight"] for f in folders]
    want = ((a[0].double() + a[1].double()) / 2).float()
    torch.testing.assert_close(mixed["a.weight"], want, rtol=0, atol=0)


def test_groups_respect_the_byte_budget():
    cands = Candidates.__new__(Candidates)
    from wam.merge.candidates import TensorInfo
    cands.infos = {n: TensorInfo(n, "F32", (s,)) for n, s in [("a", 10), ("b", 10), ("c", 100), ("d", 1)]}
    assert cands.groups(group_bytes=80) == [["a", "b"], ["c"], ["d"]]
    assert cands.groups(group_bytes=10_000) == [["a", "b", "c", "d"]]


@pytest.mark.parametrize(
    "weights, msg",
    [([0.5, float("nan")], "finite"), ([0.5, float("inf")], "finite"), ([1.5, -0.5], "non-negative"),
     ([0.5, 0.6], "sum to 1"), ([1.0], "got 1 weights for 2")],
)
def test_bad_weights_are_refused(weights, msg):
    with pytest.raises(MergeInputError, match=msg):
        check_weights(weights, 2)


def test_bad_candidates_are_refused_with_the_culprit_named(tmp_path):
    good = _family(tmp_path, 2)
    with pytest.raises(MergeInputError, match="at least two"):
        Candidates(good[:1])
    with pytest.raises(MergeInputError, match="more than once"):
        Candidates([good[0], tmp_path / "c0" / "."])
    t = _tensors(5)
    t["a.weight"] = torch.zeros(5, 4)
    bad_shape = _checkpoint(tmp_path / "shape", t, stats=_stats(5))
    with pytest.raises(MergeInputError, match=r"tensor 'a.weight' differs: \[5, 3\] F32 .* vs \[5, 4\] F32"):
        Candidates([good[0], bad_shape])
    t = _tensors(6)
    t["b.weight"] = t["b.weight"].float()
    with pytest.raises(MergeInputError, match=r"tensor 'b.weight' differs: .*BF16.*F32"):
        Candidates([good[0], _checkpoint(tmp_path / "dtype", t, stats=_stats(6))])
    t = _tensors(7)
    del t["mask"]
    with pytest.raises(MergeInputError, match="tensor 'mask' is missing from"):
        Candidates([good[0], _checkpoint(tmp_path / "missing", t, stats=_stats(7))])
    cfg = {"model_type": "t", "width": 8}
    other_cfg = _checkpoint(tmp_path / "cfg", _tensors(8), config=cfg, stats=_stats(8))
    with pytest.raises(MergeInputError, match="model configs differ at key 'width'"):
        Candidates([good[0], other_cfg])
    no_stats = _checkpoint(tmp_path / "nostats", _tensors(9))
    with pytest.raises(MergeInputError, match="norm_stats.json is missing"):
        Candidates([good[0], no_stats])
    (tmp_path / "empty").mkdir()
    with pytest.raises(MergeInputError, match="model_config.json is missing"):
        Candidates([good[0], tmp_path / "empty"])
    with pytest.raises(MergeInputError, match="not found"):
        Candidates([good[0], tmp_path / "nowhere"])


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_a_non_finite_candidate_is_refused_naming_candidate_and_tensor(tmp_path, bad):
    good = [_checkpoint(tmp_path / f"c{i}", _tensors(i)) for i in range(2)]
    poisoned = _tensors(2)
    poisoned["b.weight"][3] = bad
    bad_folder = _checkpoint(tmp_path / "bad", poisoned)
    cands = Candidates([*good, bad_folder])
    want = rf"candidate {bad_folder}: tensor 'b.weight' holds 1 non-finite"
    with pytest.raises(MergeInputError, match=want):
        list(cands.iter_mixed([0.2, 0.3, 0.5]))
    # never read by the mix (weight 0) but still refused before a merge writes anything
    cands = Candidates([*good, bad_folder])
    list(cands.iter_mixed([0.5, 0.5, 0.0]))
    with pytest.raises(MergeInputError, match="tensor 'b.weight' holds 1 non-finite"):
        cands.ensure_finite()
    Candidates(good).ensure_finite()  # finite candidates pass
