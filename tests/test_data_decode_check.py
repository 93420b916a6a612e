"""data.decode_check: a video damaged in the middle is found before training, and clean files are
decoded once per machine (cached by size and mtime)."""

import os

import numpy as np
import pytest

import data.decode_check as dc
from data.cli import main as wam_data
from data.features import AGENTVIEW
from data.lerobot_layout import DatasetError
from data.reader import LeRobotDataset
from data.synthetic import write_synthetic_dataset


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    root = tmp_path_factory.mktemp("decode") / "clean"
    write_synthetic_dataset(root, [40, 40, 40, 40], size=(64, 64))
    return root


def _damaged(clean, tmp_path):
    """A copy whose agentview MP4 has 3000 random bytes in the middle (header and index intact)."""
    import shutil

    root = shutil.copytree(clean, tmp_path / "damaged")
    path = LeRobotDataset(root).video_path(0, AGENTVIEW)
    raw = bytearray(path.read_bytes())
    mid = len(raw) // 2
    raw[mid : mid + 3000] = np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(raw))
    return root, path


def test_a_video_damaged_in_the_middle_is_found_and_named(clean, tmp_path):
    root, path = _damaged(clean, tmp_path)
    ds = LeRobotDataset(root)  # opens cleanly: the probe reads the header only
    bad = dc.find_undecodable(ds, cache=None)
    assert bad and all(b.path == str(path) for b in bad)
    hit = {b.episode for b in bad}
    for e in ds.episode_ids:  # the check agrees with what reading the episode does
        if e in hit:
            with pytest.raises(DatasetError, match=f"episode {e}: .*decode failed"):
                ds.frames(e, AGENTVIEW, np.arange(ds.length(e)))
        else:
            ds.frames(e, AGENTVIEW, np.arange(ds.length(e)))
    first = min(hit)
    with pytest.raises(DatasetError, match=rf"episode {first}: \d+ frames do not decode \(t=.*\({path}\)"):
        dc.check_decodable(ds, cache=None)
    assert dc.find_undecodable(LeRobotDataset(clean), cache=None) == []


def test_clean_files_are_decoded_once_and_again_after_a_change(clean, tmp_path, monkeypatch):
    cache = tmp_path / "cache.json"
    calls = []
    real = dc.decode_file
    monkeypatch.setattr(dc, "decode_file", lambda p: calls.append(p) or real(p))
    ds = LeRobotDataset(clean)
    dc.check_decodable(ds, cache)
    assert len(calls) == 2  # one MP4 per camera
    dc.check_decodable(ds, cache)
    assert len(calls) == 2  # remembered: same size and mtime
    path = ds.video_path(0, AGENTVIEW)
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    dc.check_decodable(ds, cache)
    assert calls[2:] == [path]  # only the touched file is decoded again


def test_failures_are_not_remembered_and_validate_lists_them(clean, tmp_path, capsys):
    root, path = _damaged(clean, tmp_path)
    cache = tmp_path / "cache.json"
    assert dc.find_undecodable(LeRobotDataset(root), cache)
    assert dc.find_undecodable(LeRobotDataset(root), cache)  # decoded (and found) again
    assert str(path.resolve()) not in cache.read_text()
    assert wam_data(["validate", str(root), "--decode"]) == 1
    assert "frames do not decode" in capsys.readouterr().err
    assert wam_data(["validate", str(root), "--decode", "--skip-bad"]) == 0
    assert "bad episode" in capsys.readouterr().out


def test_wam_train_refuses_the_damaged_dataset_at_start_up(clean, tmp_path, capsys):
    from wam.training.cli import main as wam_train

    root, path = _damaged(clean, tmp_path)
    recipe = os.path.join(os.path.dirname(__file__), "..", "recipes", "tiny", "action_only.yaml")
    rc = wam_train([recipe, f"data.path={root}", f"output_dir={tmp_path / 'run'}", "max_steps=2",
                    "num_workers=0", "logging.tensorboard=false"])
    err = capsys.readouterr().err
    assert rc == 2 and "wam-train: bad dataset: episode" in err and str(path) in err
    assert not (tmp_path / "run" / "checkpoint-2").exists()
