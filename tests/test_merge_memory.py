"""Peak memory of a merge does not grow with the number of candidates (wam/merge/candidates.py).

Merges run in a fresh process, each reporting its peak RSS (VmHWM, reset before each merge) over
the RSS just before it: 8 candidates must cost what 2 cost, and less than two candidates' size.
(The full measurement with timings: benchmarks/merge_scaling.py.)
"""

import json
import subprocess
import sys

import torch
from safetensors.torch import save_file

MB = 16
WORKER = """
import json, sys, torch
torch.set_num_threads(1)
from wam.merge import run_merge

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024

peaks = []
for folders, out in zip(sys.argv[1::2], sys.argv[2::2]):
    folders = folders.split(",")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset VmHWM to the current RSS
    base = status("VmRSS")
    run_merge(folders, out, weights=[1 / len(folders)] * len(folders), group_bytes=2 << 20)
    peaks.append(status("VmHWM") - base)
print(json.dumps(peaks))
"""


def _merge_peaks(*jobs) -> list[float]:
    """Peak RSS over the RSS just before, MiB, of each ``(folders, out)`` merge, one after the other."""
    args = [a for folders, out in jobs for a in (",".join(map(str, folders)), str(out))]
    res = subprocess.run([sys.executable, "-c", WORKER, *args], check=True, capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_peak_memory_is_flat_in_the_number_of_candidates(tmp_path):
    folders = []
    for i in range(8):
        f = tmp_path / f"c{i}"
        f.mkdir()
        g = torch.Generator().manual_seed(i)
        rows = MB * 2**20 // 4 // 16 // 512
        save_file({f"w{k}": torch.randn(rows, 512, generator=g) for k in range(16)}, f / "model.safetensors")
        (f / "model_config.json").write_text(json.dumps({"model_type": "bench"}))
        folders.append(f)
    # a first merge pays one-off costs (code pages, allocator arenas): warm up, then measure both
    _, eight, two = _merge_peaks((folders[:2], tmp_path / "warm"), (folders, tmp_path / "m8"),
                                 (folders[:2], tmp_path / "m2"))
    assert eight <= two + MB / 4, (two, eight)  # flat, up to allocator noise (~3 MiB seen)
    assert eight < 2 * MB, (two, eight)  # 8 candidates in less than the memory of two
