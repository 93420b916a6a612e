"""LeRobot v3 writer/reader: round trip, chunked files, resume and crash recovery, bad input."""

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from data import lerobot_layout as layout
from data.features import AGENTVIEW, STATE, WRIST, FeatureNames, Schema, libero_features
from data.lerobot_layout import DatasetError
from data.reader import LeRobotDataset
from data.synthetic import decode_code, synthetic_episode, write_synthetic_dataset
from data.writer import DatasetWriter

LENGTHS = [23, 31, 17, 40, 26]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "rt"
    # tiny file limits so that episodes spread over several data / video files
    eps = write_synthetic_dataset(root, LENGTHS, data_mb=0.008, video_mb=0.005)
    return root, eps


def test_layout_files_and_metadata(dataset):
    root, eps = dataset
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["total_episodes"] == len(LENGTHS) and info["total_frames"] == sum(LENGTHS)
    assert info["features"][AGENTVIEW]["info"]["video.codec"] == "h264"
    assert {"timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(info["features"])
    assert (root / "meta/tasks.parquet").is_file() and (root / "meta/tasks.jsonl").is_file()
    assert len(list((root / "videos" / AGENTVIEW).glob("chunk-*/file-*.mp4"))) >= 2
    assert len(list((root / "data").glob("chunk-*/file-*.parquet"))) >= 2
    assert not (root / ".staging").exists()
    rows = layout.read_episodes(root).to_pylist()
    starts = np.cumsum([0, *LENGTHS])
    for e, r in enumerate(rows):
        assert (r["dataset_from_index"], r["dataset_to_index"]) == (starts[e], starts[e + 1])
        t0, t1 = r[f"videos/{WRIST}/from_timestamp"], r[f"videos/{WRIST}/to_timestamp"]
        assert round((t1 - t0) * 20) == LENGTHS[e]
        assert r["success"] == (e % 2 == 0)


def test_round_trip_values_and_frames(dataset):
    root, eps = dataset
    ds = LeRobotDataset(root)
    assert ds.episode_ids == list(range(len(LENGTHS))) and ds.num_frames == sum(LENGTHS)
    for e, ep in enumerate(eps):
        np.testing.assert_array_equal(ds.column(STATE, e), ep.columns[STATE])
        np.testing.assert_array_equal(ds.column("action", e), ep.columns["action"])
        assert ds.task(e) == ep.task
        for view, key in enumerate((AGENTVIEW, WRIST)):
            got = ds.frames(e, key, np.arange(ep.length))
            err = np.abs(got.astype(np.int16) - ep.frames[key].astype(np.int16))
            assert err.mean() < 3.0, (e, key, err.mean())
            assert [decode_code(f, view) for f in got] == [(t, e) for t in range(ep.length)]
        # random access in any order returns the requested frames, not neighbours
        idx = [ep.length - 1, 0, 5, 5, 2]
        got = ds.frames(e, AGENTVIEW, idx, size=(32, 48))
        assert got.shape == (5, 32, 48, 3)
        assert [decode_code(f)[0] for f in got] == idx


def test_resume_appends_and_matches_single_run(dataset, tmp_path):
    root_full, _ = dataset
    root = tmp_path / "resumed"
    eps = [synthetic_episode(i, n) for i, n in enumerate(LENGTHS)]
    schema = Schema(libero_features((64, 64)))
    with DatasetWriter(root, schema, data_mb=0.008, video_mb=0.005) as w:
        for ep in eps[:2]:
            w.add(ep)
    with pytest.raises(FileExistsError):
        DatasetWriter(root, schema, resume=False)
    with DatasetWriter(root, schema) as w:
        assert w.num_episodes == 2
        for ep in eps[2:]:
            w.add(ep)
    a, b = LeRobotDataset(root), LeRobotDataset(root_full)
    assert a.num_frames == b.num_frames
    for k in (STATE, "action"):
        np.testing.assert_array_equal(a.stats[k].q01, b.stats[k].q01)
        np.testing.assert_allclose(a.stats[k].mean, b.stats[k].mean, rtol=1e-12)
    assert [decode_code(f, 1) for f in a.frames(4, WRIST, [0, 25])] == [(0, 4), (25, 4)]


def test_crash_before_publish_and_during_publish_loses_nothing(tmp_path, monkeypatch):
    root = tmp_path / "crash"
    schema = Schema(libero_features((64, 64)))
    eps = [synthetic_episode(i, n) for i, n in enumerate([12, 15, 9, 11])]
    w = DatasetWriter(root, schema, publish_every=10)
    w.add(eps[0])
    w.add(eps[1])
    (root / ".staging" / "episode-000002.tmp").mkdir()  # a half-staged episode: must be discarded
    del w  # "crash": staged, never published
    assert not (root / "meta/episodes").exists()
    # crash in the middle of publishing: data and video files written, metadata not
    real = layout.write_json
    calls = {"n": 0}

    def failing(path, obj):
        calls["n"] += 1
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(layout, "write_json", failing)
    with pytest.raises(OSError, match="simulated"):
        DatasetWriter(root, schema)
    assert calls["n"] == 1
    monkeypatch.setattr(layout, "write_json", real)
    with DatasetWriter(root, schema) as w:  # recovery re-publishes idempotently
        assert w.num_episodes == 2
        w.add(eps[2])
        w.add(eps[3])
    ds = LeRobotDataset(root)
    assert [ds.length(e) for e in ds.episode_ids] == [12, 15, 9, 11]
    for e in range(4):
        codes = [decode_code(f) for f in ds.frames(e, AGENTVIEW, np.arange(ds.length(e)))]
        assert codes == [(t, e) for t in range(ds.length(e))]
        np.testing.assert_array_equal(ds.column("action", e), eps[e].columns["action"])


def test_writer_rejects_nan_and_unknown_features(tmp_path):
    schema = Schema(libero_features((64, 64)))
    ep = synthetic_episode(0, 10)
    ep.columns["action"][3, 2] = np.nan
    with DatasetWriter(tmp_path / "w", schema) as w:
        with pytest.raises(DatasetError, match=r"episode 0.*'action'.*NaN.*\[3\]"):
            w.add(ep)
        ep2 = synthetic_episode(0, 10)
        ep2.columns["observation.joints"] = np.zeros((10, 7), np.float32)
        with pytest.raises(DatasetError, match="unknown feature names.*observation.joints"):
            w.add(ep2)
        ep3 = synthetic_episode(0, 10)
        ep3.columns[STATE] = ep3.columns[STATE][:9]
        with pytest.raises(DatasetError, match="shape"):
            w.add(ep3)
        assert w.num_episodes == 0


@pytest.fixture
def copy(dataset, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(dataset[0], dst)
    return dst


def _episode_video(root, e, key=AGENTVIEW):
    return LeRobotDataset(root, check_videos=False).video_path(e, key)


def test_missing_video_names_episode_and_file(copy):
    path = _episode_video(copy, 3)
    path.unlink()
    with pytest.raises(DatasetError, match=rf"episode \d: video file missing: {path}") as err:
        LeRobotDataset(copy)
    assert err.value.path == str(path)
    ds = LeRobotDataset(copy, skip_bad=True)
    assert 3 in {b.episode for b in ds.bad} and 3 not in ds.episode_ids
    assert all(b.path == str(path) for b in ds.bad)
    ds.write_bad_report(copy / "report.json")
    assert json.loads((copy / "report.json").read_text())[0]["path"] == str(path)


def test_corrupt_video_names_file(copy):
    path = _episode_video(copy, 0, WRIST)
    path.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(DatasetError, match=rf"episode 0: cannot read video {path}"):
        LeRobotDataset(copy)
    assert 0 not in LeRobotDataset(copy, skip_bad=True).episode_ids


def test_length_mismatch_between_parquet_and_video(copy):
    ep_file = layout.episodes_files(copy)[0]
    t = pq.read_table(ep_file)
    lengths = t.column("length").to_pylist()
    lengths[1] += 3
    pq.write_table(t.set_column(t.column_names.index("length"), "length", pa.array(lengths)), ep_file)
    with pytest.raises(DatasetError, match="episode 1: .*data rows, meta/episodes says length 34"):
        LeRobotDataset(copy)
    ds = LeRobotDataset(copy, skip_bad=True)
    assert [b.episode for b in ds.bad] == [1]
    # a video segment shorter than the episode
    t = pq.read_table(ep_file)
    col = f"videos/{AGENTVIEW}/to_timestamp"
    ts = t.column(col).to_pylist()
    lengths[1] -= 3
    ts[2] -= 0.1
    t = t.set_column(t.column_names.index("length"), "length", pa.array(lengths))
    pq.write_table(t.set_column(t.column_names.index(col), col, pa.array(ts)), ep_file)
    with pytest.raises(DatasetError, match="episode 2: video segment has 15 frames, parquet has 17 rows"):
        LeRobotDataset(copy)


def test_nan_in_stored_state(copy):
    data_file = next(iter(sorted((copy / "data").glob("chunk-*/file-*.parquet"))))
    t = pq.read_table(data_file)
    state = t.column(STATE).combine_chunks()
    flat = state.flatten().to_numpy().copy()
    flat[8 * 4 + 1] = np.nan
    arr = pa.FixedSizeListArray.from_arrays(pa.array(flat), 8)
    pq.write_table(t.set_column(t.column_names.index(STATE), STATE, arr), data_file)
    with pytest.raises(DatasetError, match=rf"episode 0: NaN/inf in \['{STATE}'\] \({data_file}\)"):
        LeRobotDataset(copy)


def test_unknown_feature_names(dataset):
    root, _ = dataset
    with pytest.raises(DatasetError, match=r"info.json: unknown feature names \['observation.joint_state'\]"):
        LeRobotDataset(root, FeatureNames(state="observation.joint_state"))
    names = FeatureNames(views=(WRIST,))
    assert LeRobotDataset(root, names).names.views == (WRIST,)


def test_dataset_files_are_readable_by_other_users(tmp_path):
    """Every file of a written dataset (``meta/stats.json`` included) gets the mode a normally created file
    gets under the writer's umask (0644 under umask 022), not ``mkstemp``'s 0600: a shared dataset stays
    readable by others. The umask is fixed in a fresh interpreter, before anything is imported."""
    import subprocess
    import sys

    code = (
        "import os, sys; os.umask(0o022)\n"
        "from data.synthetic import write_synthetic_dataset\n"
        "write_synthetic_dataset(sys.argv[1], [5, 4])\n"
    )
    root = tmp_path / "shared"
    subprocess.run([sys.executable, "-c", code, str(root)], check=True)
    files = [p for p in root.rglob("*") if p.is_file()]
    assert root / layout.STATS in files and root / layout.INFO in files
    modes = {str(p.relative_to(root)): oct(p.stat().st_mode & 0o777) for p in files}
    assert set(modes.values()) == {"0o644"}, modes
