"""Round trip with LeRobot's own dataset code (the standalone ``lerobot-dataset`` package, v3.0 format).

``lerobot-dataset`` cannot live in this venv (see README, Data): it imports torchvision, whose only
PyPI build matching torch 2.13.0 is a CUDA build that does not load beside the CPU torch, and it
pins numpy < 2.3 and opencv-python-headless. So this test drives it in a separate interpreter: set
``WAM_LEROBOT_PYTHON`` to a python with ``lerobot-dataset`` installed (beside torch==2.13.0), e.g.::

    make .venv-lerobot/.installed  # what `make test` does before the suite
    WAM_LEROBOT_PYTHON=$PWD/.venv-lerobot/bin/python .venv/bin/pytest tests/test_data_lerobot_compat.py

The harness stubs the ``torchvision`` import (only its image transforms are referenced at import
time) and decodes video with PyAV at the timestamps LeRobot computes (its pyav backend goes
through torchvision.io, its torchcodec backend through a CUDA-only wheel); everything else —
metadata, path templates, parquet loading, episode offsets, timestamp arithmetic, task lookup, and
in the other direction LeRobot's writer and AV1 encoder — is LeRobot's unchanged code.
"""

import json
import os
import subprocess

import numpy as np
import pytest

from data.features import AGENTVIEW, STATE, WRIST
from data.reader import LeRobotDataset
from data.synthetic import decode_code, write_synthetic_dataset

PY = os.environ.get("WAM_LEROBOT_PYTHON")
pytestmark = pytest.mark.skipif(not PY, reason="set WAM_LEROBOT_PYTHON to a python with lerobot-dataset")

HARNESS = r'''
import importlib.machinery, json, sys, types
from pathlib import Path
import numpy as np

# --- stub torchvision (import-time references only) -------------------------------------------
tv = types.ModuleType("torchvision"); tv.__path__ = []
tr = types.ModuleType("torchvision.transforms"); tr.__path__ = []
v2 = types.ModuleType("torchvision.transforms.v2"); v2.__path__ = []
import torch
class Transform(torch.nn.Module):
    pass
v2.Transform = Transform; v2.functional = types.ModuleType("torchvision.transforms.v2.functional")
tr.v2 = v2; tr.ToTensor = object; tv.transforms = tr
for name, mod in {"torchvision": tv, "torchvision.transforms": tr, "torchvision.transforms.v2": v2,
                  "torchvision.transforms.v2.functional": v2.functional}.items():
    mod.__spec__ = importlib.machinery.ModuleSpec(name, None, is_package=True)
    sys.modules[name] = mod

import av
import ledataset.datasets.lerobot_dataset as lds
import ledataset.datasets.video_utils as vu

def pyav_decode(video_path, timestamps, tolerance_s, backend=None):
    """Frames at LeRobot's query timestamps, (N, 3, H, W) float32 in [0, 1], within its tolerance."""
    out = []
    with av.open(str(video_path)) as c:
        s = c.streams.video[0]
        frames = [(float(f.pts * s.time_base), f.to_ndarray(format="rgb24")) for f in c.decode(s)]
    ts = np.array([t for t, _ in frames])
    for q in timestamps:
        i = int(np.argmin(np.abs(ts - q)))
        assert abs(ts[i] - q) < tolerance_s, (q, ts[i], video_path)
        out.append(torch.from_numpy(frames[i][1]).permute(2, 0, 1).float() / 255)
    return torch.stack(out)

vu.decode_video_frames = pyav_decode
lds.decode_video_frames = pyav_decode

def patch(img):
    """Mean colour of the centre patch that ``data.synthetic.decode_code`` reads (64 x 64 frames)."""
    return (img * 255).round().byte().permute(1, 2, 0).numpy()[28:36, 16:48].reshape(-1, 3).mean(0).tolist()

mode, root = sys.argv[1], Path(sys.argv[2])
if mode == "read":
    ds = lds.LeRobotDataset("local/wam", root=root, video_backend="pyav")
    meta = ds.meta
    res = {"total_episodes": meta.total_episodes, "total_frames": meta.total_frames, "fps": meta.fps,
           "video_keys": meta.video_keys, "stats_keys": sorted(meta.stats), "items": []}
    for i in range(len(ds)):
        it = ds[i]
        res["items"].append({
            "episode_index": int(it["episode_index"]), "frame_index": int(it["frame_index"]),
            "index": int(it["index"]), "task": it["task"],
            "state": it["observation.state"].tolist(), "action": it["action"].tolist(),
            "image": patch(it["observation.images.image"]),
            "wrist": patch(it["observation.images.wrist_image"]),
        })
    print(json.dumps(res))
elif mode == "write":
    spec = json.loads(sys.argv[3])
    cam = {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]}
    feats = {"observation.images.image": cam, "observation.images.wrist_image": dict(cam),
             "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
             "action": {"dtype": "float32", "shape": (7,), "names": None}}
    ds = lds.LeRobotDataset.create("local/by_lerobot", fps=20, root=root, features=feats, use_videos=True)
    data = np.load(spec["npz"])
    for e, n in enumerate(spec["lengths"]):
        for t in range(n):
            ds.add_frame({"observation.images.image": data[f"img_{e}"][t],
                          "observation.images.wrist_image": data[f"wrist_{e}"][t],
                          "observation.state": data[f"state_{e}"][t], "action": data[f"action_{e}"][t],
                          "task": f"task {e % 2}"})
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    print(json.dumps({"ok": True}))
'''


def _run(tmp_path, *args) -> dict:
    script = tmp_path / "harness.py"
    script.write_text(HARNESS)
    proc = subprocess.run([PY, str(script), *map(str, args)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_lerobot_reads_our_dataset(tmp_path):
    root = tmp_path / "ours"
    eps = write_synthetic_dataset(root, [17, 25, 12], size=(64, 64), video_mb=0.004)  # several MP4 files
    res = _run(tmp_path, "read", root)
    assert res["total_episodes"] == 3 and res["total_frames"] == 54 and res["fps"] == 20
    assert res["video_keys"] == [AGENTVIEW, WRIST] and {STATE, "action"} <= set(res["stats_keys"])
    items = res["items"]
    assert len(items) == 54
    k = 0
    for e, ep in enumerate(eps):
        for t in range(ep.length):
            it = items[k]
            assert (it["episode_index"], it["frame_index"], it["index"]) == (e, t, k)
            assert it["task"] == ep.task
            np.testing.assert_array_equal(np.float32(it["state"]), ep.columns[STATE][t])
            np.testing.assert_array_equal(np.float32(it["action"]), ep.columns["action"][t])
            patch = np.array(it["image"])[None, None].repeat(64, 0).repeat(64, 1)
            assert decode_code(patch) == (t, e)  # LeRobot's timestamps pick the right frame
            assert decode_code(np.array(it["wrist"])[None, None].repeat(64, 0).repeat(64, 1), view=1) == (
                t,
                e,
            )
            k += 1


def test_we_read_a_dataset_written_by_lerobot(tmp_path):
    from data.synthetic import synthetic_episode

    lengths = [14, 21]
    eps = [synthetic_episode(e, n, (64, 64)) for e, n in enumerate(lengths)]
    arrays = {}
    for e, ep in enumerate(eps):
        arrays.update(
            {
                f"img_{e}": ep.frames[AGENTVIEW],
                f"wrist_{e}": ep.frames[WRIST],
                f"state_{e}": ep.columns[STATE],
                f"action_{e}": ep.columns["action"],
            }
        )
    np.savez(tmp_path / "eps.npz", **arrays)
    root = tmp_path / "theirs"
    _run(tmp_path, "write", root, json.dumps({"npz": str(tmp_path / "eps.npz"), "lengths": lengths}))
    ds = LeRobotDataset(root)  # LeRobot's AV1 videos, tasks.parquet, episodes metadata, stats
    assert [ds.length(e) for e in ds.episode_ids] == lengths
    assert ds.info["features"][AGENTVIEW]["info"]["video.codec"] == "av1"
    for e, ep in enumerate(eps):
        assert ds.task(e) == f"task {e % 2}"
        np.testing.assert_array_equal(ds.column(STATE, e), ep.columns[STATE])
        got = ds.frames(e, AGENTVIEW, np.arange(ep.length))
        assert [decode_code(f) for f in got] == [(t, e) for t in range(ep.length)]
        assert np.abs(got.astype(int) - ep.frames[AGENTVIEW].astype(int)).mean() < 6
    assert ds.stats[STATE].count == sum(lengths)  # recomputed: LeRobot 0.4.4 wrote no q01/q99
