"""Round trip through wam-serve against in-process ``infer``, per policy and image size.

For each policy and image size, ``wam-serve`` runs in its own process on 127.0.0.1 (as deployed: a
policy server and an evaluation client) with ``--image-size S S``, so the client sends both views at
S x S; the same policy is also loaded here. Calls alternate, in-process then remote, on one fixed
observation (after warm-up), so drift of the shared machine hits both alike. Reported: the median
in-process ``infer``, the median client round trip (``RemotePolicy.infer``: resize, msgpack, send,
server, reply), the median server-side ``infer_ms``, the median per-call overhead (round trip minus
server infer) and the ratio round trip / in-process.

Policies: ``null`` (both views in, zeros out: the transport alone), ``tiny`` (the tiny world-action
model, joint variant, random weights), ``geometry`` (the model benchmarks' larger preset: [WAM-AC]'s
160 x 320 token geometry at a CPU-sized width) and ``state`` (the privileged-state flow policy at its
default size, random weights, a scene of 8 objects: no images travel, only the (8, 10) environment state,
so it is measured once). Both world-action models resize the views to their own input size themselves.
``busy`` / ``sleepy`` spin the CPU / sleep ``--spin-ms`` per call and return zeros: they separate what a
compute burst costs the round trip (thread wake-ups on a loaded CPU) from the transport.

    nice -n 10 .venv/bin/python benchmarks/serving_roundtrip.py --repeats 20
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from model_train_step import PRESETS

from data.normalize import FeatureStats, save_stats
from eval.policy_specs import load_policy
from eval.serving.client import RemotePolicy
from wam.core.checkpoint_folder import NORM_STATS
from wam.core.policy_interface import ENV_STATE_FIELDS, Observation
from wam.policies.world_action_model import WorldActionModel, get_config

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TASK = "put the black bowl on the plate"
STATE_OBJECTS = [f"object_{i}" for i in range(8)]


class NullPolicy:
    """Reads both views, returns a (24, 7) chunk of zeros: what serving costs with no model at all."""

    cameras = ("agentview", "wrist")
    image_size = (128, 128)

    def reset(self, task: str) -> None:
        pass

    def infer(self, obs: Observation) -> np.ndarray:
        assert all(img.ndim == 3 for img in obs.images.values())
        return np.zeros((24, 7), np.float32)


def make_null() -> NullPolicy:
    return NullPolicy()


class BusyPolicy(NullPolicy):
    """Spins the CPU for ``ms`` milliseconds per call (a model's compute, without the model)."""

    def __init__(self, ms: float):
        self.ms = ms

    def infer(self, obs: Observation) -> np.ndarray:
        t0 = time.perf_counter()
        while (time.perf_counter() - t0) * 1e3 < self.ms:
            pass
        return super().infer(obs)


class SleepyPolicy(BusyPolicy):
    """Sleeps ``ms`` milliseconds per call (a wait that leaves the CPU to others, e.g. a GPU kernel)."""

    def infer(self, obs: Observation) -> np.ndarray:
        time.sleep(self.ms / 1e3)
        return NullPolicy.infer(self, obs)


def make_busy(ms: str = "50") -> BusyPolicy:
    return BusyPolicy(float(ms))


def make_sleepy(ms: str = "50") -> SleepyPolicy:
    return SleepyPolicy(float(ms))


def _stats(dim: int) -> FeatureStats:
    lo, hi = np.full(dim, -1.0), np.full(dim, 1.0)
    return FeatureStats(mean=lo * 0, std=hi - lo, min=lo, max=hi, q01=lo, q99=hi, count=1)


def make_state_checkpoint(folder: Path) -> str:
    from wam.policies.privileged_state import SCENE_JOINTS, SCENE_POSITION
    from wam.policies.state_flow_policy.config import StateFlowConfig
    from wam.policies.state_flow_policy.model import StateFlowModel

    torch.manual_seed(0)
    cfg = StateFlowConfig().with_vocabulary(STATE_OBJECTS, [TASK], [("libero_spatial", 0, TASK)])
    StateFlowModel(cfg).save_pretrained(folder)
    stats = {
        "observation.state": _stats(8),
        "action": _stats(7),
        SCENE_POSITION: _stats(3),
        SCENE_JOINTS: _stats(3),
    }
    save_stats(stats, folder / NORM_STATS)
    return str(folder)


def make_checkpoint(preset: str, folder: Path) -> str:
    torch.manual_seed(0)
    model = WorldActionModel(get_config("tiny", "joint", **PRESETS[preset]))
    model.save_pretrained(folder)
    save_stats({"observation.state": _stats(8), "action": _stats(7)}, folder / NORM_STATS)
    return str(folder)


def start_server(spec: str, size: int, threads: int) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(HERE), env.get("PYTHONPATH", "")])
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "eval.serving.cli",
            "--policy",
            spec,
            "--port",
            "0",
            "--image-size",
            str(size),
            str(size),
            "--log-level",
            "WARNING",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )
    line = proc.stdout.readline()
    if " on ws://" not in line:
        proc.kill()
        raise RuntimeError(f"wam-serve did not start: {line!r}")
    return proc, line.split(" on ")[1].split()[0]


def observation(size: int) -> Observation:
    rng = np.random.default_rng(0)
    images = {c: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for c in ("agentview", "wrist")}
    scene = rng.normal(0, 0.2, (len(STATE_OBJECTS), len(ENV_STATE_FIELDS))).astype(np.float32)
    scene[:, 3:7] = [1, 0, 0, 0]  # identity orientations
    return Observation(
        images=images,
        state=np.zeros(8, np.float32),
        task=TASK,
        environment_state=scene,
        environment_objects=tuple(STATE_OBJECTS),
    )


def measure(spec: str, size: int, repeats: int, warmup: int, threads: int) -> dict:
    local = load_policy(spec)
    proc, url = start_server(spec, size, threads)
    try:
        remote = RemotePolicy(url, connect_timeout=60)
        obs = observation(size)
        local.reset(TASK)
        remote.reset(TASK)
        inproc, rt, srv = [], [], []
        for i in range(warmup + repeats):
            t0 = time.perf_counter()
            local.infer(obs)
            t1 = time.perf_counter()
            remote.infer(obs)
            if i >= warmup:
                inproc.append((t1 - t0) * 1e3)
                rt.append(remote.last_timing["roundtrip_ms"])
                srv.append(remote.last_timing["infer_ms"])
        remote.close()
    finally:
        proc.terminate()
        proc.wait(120)  # the server imported the model stack: its exit can take a while
    med = statistics.median
    return {
        "inproc": med(inproc),
        "roundtrip": med(rt),
        "server": med(srv),
        "overhead": med([r - s for r, s in zip(rt, srv, strict=True)]),
        "ratio": med(rt) / med(inproc),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch threads, here and in the server")
    ap.add_argument("--sizes", nargs="+", type=int, default=[128, 224])
    ap.add_argument(
        "--policies",
        nargs="+",
        default=["null", "tiny", "geometry", "state"],
        help="null tiny geometry state busy sleepy",
    )
    ap.add_argument("--spin-ms", type=float, default=50.0, help="per-call time of busy / sleepy")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"repeats={args.repeats} (median) warmup={args.warmup} threads={args.threads} clock=wall")
    print(
        f"{'policy':<9} {'image':>7} {'in-proc ms':>10} {'round trip ms':>13} {'server ms':>9} "
        f"{'overhead ms':>11} {'ratio':>6}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        specs = {
            "null": "serving_roundtrip:make_null",
            "busy": f"serving_roundtrip:make_busy:{args.spin_ms}",
            "sleepy": f"serving_roundtrip:make_sleepy:{args.spin_ms}",
        }
        for preset in ("tiny", "geometry"):
            if preset in args.policies:
                specs[preset] = make_checkpoint(preset, Path(tmp) / preset)
        if "state" in args.policies:
            specs["state"] = make_state_checkpoint(Path(tmp) / "state")
        for name in args.policies:
            for size in args.sizes[:1] if name == "state" else args.sizes:
                r = measure(specs[name], size, args.repeats, args.warmup, args.threads)
                image = "-" if name == "state" else f"{size}^2"
                print(
                    f"{name:<9} {image:>7} {r['inproc']:>10.2f} {r['roundtrip']:>13.2f} {r['server']:>9.2f} "
                    f"{r['overhead']:>11.2f} {r['ratio']:>6.2f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
