"""wam.core.scene_provenance: scene sets, their overlap, their file; the trainer and the merge carry them."""

from __future__ import annotations

import json

import pytest

from wam.core.scene_provenance import Scenes, episodes_scenes, provenance_doc, read_provenance


def test_fixed_scenes_overlap_whatever_the_seed_and_sampled_ones_only_with_it():
    train = episodes_scenes([
        {"suite": "libero_10", "task_id": 0, "trial": 3, "init": "fixed", "seed": 7},
        {"suite": "libero_10", "task_id": 0, "trial": 1000, "init": "sampled", "seed": 7},
        {"suite": "libero_10", "task_id": 1, "trial": 1000, "init": "sampled", "seed": 7},
        {"suite": None, "task_id": None, "trial": None},  # not a LIBERO episode: skipped
    ])
    assert len(train) == 3
    test = Scenes()
    for trial in range(5):
        test.add("libero_10", 0, "fixed", trial, seed=11)
    assert train.overlap(test) == [("libero_10", 0, "fixed", 3)]
    val = Scenes()
    val.add("libero_10", 0, "sampled", 1000, seed=8)  # the same trial under another seed: another scene
    val.add("libero_10", 1, "sampled", 1000, seed=7)
    assert train.overlap(val) == [("libero_10", 1, "sampled", 1000)]
    with pytest.raises(ValueError, match="init 'random'"):
        val.add("libero_10", 0, "random", 1, 7)


def test_the_file_round_trips_and_unions(tmp_path):
    a, b = Scenes(), Scenes()
    a.add("libero_spatial", 2, "fixed", 4, 7)
    b.add("libero_spatial", 2, "sampled", 1001, 7)
    path = tmp_path / "provenance.json"
    path.write_text(json.dumps(provenance_doc(["d"], 2, a.union(b))))
    doc, back = read_provenance(path)
    assert doc["episodes"] == 2 and back.fixed == {("libero_spatial", 2): {4}}
    assert back.sampled == {("libero_spatial", 2, 7): {1001}}
    path.write_text("{}")
    with pytest.raises(ValueError, match="not a provenance file"):
        read_provenance(path)
