"""Policies (``_serving_helpers:NAME`` specs) and servers shared by the tests/test_serving_*.py modules.

Every address is the loopback one, and every wait is bounded.
"""

from __future__ import annotations

import asyncio
import os
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from websockets.asyncio.server import serve

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


class Echo:
    """A chunk computed from the observation, so a test can tell the server saw exactly what was sent.

    Row 0 = (state[0..3] / 10, mean of each image / 255, step / 1000, resets / 100), clipped to [-1, 1];
    later rows repeat it scaled by 1 / (i + 1). Counts resets and remembers the prompts.
    """

    def __init__(self, cameras=("agentview", "wrist"), horizon=4, image_size=(32, 32)):
        self.cameras = tuple(cameras)
        self.horizon = horizon
        self.image_size = image_size
        self.resets: list[str] = []
        self.calls = 0
        self.seen_shapes: set = set()  # image shapes received

    def reset(self, task):
        self.resets.append(task)

    def infer(self, obs):
        self.calls += 1
        row = np.zeros(7, np.float32)
        row[:3] = obs.state[:3] / 10
        for j, cam in enumerate(("agentview", "wrist")):
            if cam in obs.images:
                row[3 + j] = obs.images[cam].mean() / 255
                self.seen_shapes.add((cam, obs.images[cam].shape))
        row[5] = obs.step / 1000
        row[6] = len(self.resets) / 100
        return np.clip(np.stack([row / (i + 1) for i in range(self.horizon)]), -1, 1).astype(np.float32)


def echo():
    return Echo()


def echo_blind():
    return Echo(cameras=(), horizon=8)


class WrongShape(Echo):
    def infer(self, obs):
        return np.zeros((4, 6), np.float32)


def wrong_shape():
    return WrongShape(cameras=())


class Raises(Echo):
    def infer(self, obs):
        raise RuntimeError("model exploded")


def raises():
    return Raises(cameras=())


class SixDim(Echo):
    action_dim = 6


def six_dim():
    return SixDim(cameras=())


class Privileged(Echo):
    """Reads only the privileged scene state: row 0, column 0 = its sum / 1000."""

    environment_state = True

    def infer(self, obs):
        chunk = np.zeros((self.horizon, 7), np.float32)
        chunk[0, 0] = float(obs.environment_state.sum()) / 1000
        chunk[0, 1] = len(obs.environment_objects) / 100
        return chunk


def privileged():
    return Privileged(cameras=())


class GoalReader(Echo):
    """Reads the goal progress: row 0 = the progress values, the rest zero."""

    goal_progress = True

    def infer(self, obs):
        chunk = np.zeros((self.horizon, 7), np.float32)
        chunk[0, : len(obs.goal_progress)] = obs.goal_progress
        return chunk


def goal_reader():
    return GoalReader(cameras=())


class Slow(Echo):
    def infer(self, obs):
        time.sleep(float(os.environ.get("WAM_TEST_SLOW_S", "0.5")))
        return super().infer(obs)


def slow():
    return Slow(cameras=())


class HangAfter(Echo):
    """Zero-like chunks; from call ``WAM_TEST_HANG_AFTER`` on, writes ``WAM_TEST_MARKER`` and hangs.

    A server running it can be killed by the test at a known point of an episode (the marker says
    the episode is under way and the client is waiting for a reply).
    """

    def infer(self, obs):
        limit = int(os.environ.get("WAM_TEST_HANG_AFTER", "0"))
        if limit and self.calls + 1 >= limit:
            Path(os.environ["WAM_TEST_MARKER"]).write_text("hanging")
            time.sleep(60)
        self.calls += 1
        chunk = np.zeros((self.horizon, 7), np.float32)
        chunk[:, -1] = -1
        return chunk


def hang_after():
    return HangAfter(cameras=(), horizon=4)


def tiny_checkpoint(folder: Path, variant: str = "joint") -> Path:
    """A tiny world-action-model checkpoint folder (random weights, unit normalisation statistics)."""
    from _wam_helpers import tiny_model

    from data.normalize import FeatureStats, save_stats

    def stats(dim):
        lo, hi = np.full(dim, -1.0), np.full(dim, 1.0)
        return FeatureStats(mean=lo * 0, std=hi - lo, min=lo, max=hi, q01=lo, q99=hi, count=10)

    tiny_model(variant).save_pretrained(folder)
    save_stats({"observation.state": stats(8), "action": stats(7)}, folder / "norm_stats.json")
    return folder


# ------------------------------------------------------------------------------ processes and servers
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env_with_tests_on_path(**extra) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(TESTS), env.get("PYTHONPATH", "")])
    env.update({k: str(v) for k, v in extra.items()})
    return env


def start_wam_serve(spec: str, port: int, *args: str, env: dict | None = None, timeout: float = 60.0):
    """``wam-serve`` as a subprocess on 127.0.0.1:port; returns the process once it prints its line.

    Its log (stderr) goes to a temporary file, never to a pipe nobody reads (which could block it).
    """
    log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 -- lives as long as the server process
    proc = subprocess.Popen(
        [sys.executable, "-m", "eval.serving.cli", "--policy", spec, "--port", str(port), *args],
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
        env=env or env_with_tests_on_path(),
        cwd=ROOT,
    )
    deadline = time.monotonic() + timeout
    line = ""
    while (left := deadline - time.monotonic()) > 0:
        if select.select([proc.stdout], [], [], left)[0]:  # a bounded wait for the ready line
            line = proc.stdout.readline()
        if "serving" in line or proc.poll() is not None:
            break
    if "serving" not in line:
        proc.kill()
        log.seek(0)
        raise RuntimeError(f"wam-serve did not start: {line!r} {log.read()[-2000:]}")
    return proc


class RawServer:
    """A bare websocket server (the real ``websockets`` library) that answers with whatever frames the
    test gives: ``frames[0]`` on connect, then one frame per request. For replies no policy server sends."""

    def __init__(self, frames: list):
        self.frames = frames
        self.port = None
        self._ready = threading.Event()
        self._stop = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    async def _handler(self, ws):
        await ws.send(self.frames[0])
        for frame in self.frames[1:]:
            await ws.recv()
            await ws.send(frame)
        await ws.recv()

    async def _main(self):
        self._stop = asyncio.get_running_loop().create_future()
        self._loop = asyncio.get_running_loop()
        async with serve(self._handler, "127.0.0.1", 0, compression=None) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop

    def __enter__(self):
        self._thread.start()
        assert self._ready.wait(10)
        return self

    def __exit__(self, *exc):
        self._loop.call_soon_threadsafe(self._stop.set_result, None)
        self._thread.join(10)

    @property
    def url(self):
        return f"ws://127.0.0.1:{self.port}"


class CuttableProxy:
    """A TCP proxy on 127.0.0.1 in front of ``target_port``; :meth:`cut` drops every open connection
    abruptly (no websocket close frame: a network failure as the client sees it). New connections
    are accepted after a cut."""

    def __init__(self, target_port: int):
        self.target_port = target_port
        self.port = None
        self._writers: list = []
        self._ready = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    async def _pipe(self, reader, writer):
        try:
            while data := await reader.read(65536):
                writer.write(data)
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()

    async def _client(self, reader, writer):
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.target_port)
        self._writers += [writer, up_writer]
        await asyncio.gather(self._pipe(reader, up_writer), self._pipe(up_reader, writer))

    async def _main(self):
        self._loop = asyncio.get_running_loop()
        self._stop = self._loop.create_future()
        server = await asyncio.start_server(self._client, "127.0.0.1", 0)
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        async with server:
            await self._stop

    def _abort_all(self):
        for w in self._writers:
            w.transport.abort()
        self._writers.clear()

    def cut(self):
        self._loop.call_soon_threadsafe(self._abort_all)

    def __enter__(self):
        self._thread.start()
        assert self._ready.wait(10)
        return self

    def __exit__(self, *exc):
        self.cut()
        self._loop.call_soon_threadsafe(self._stop.set_result, None)
        self._thread.join(10)


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise TimeoutError(f"{what} within {timeout} s")


def state_policy_checkpoint(folder: Path, objects, instruction: str, suite: str, task_id: int) -> Path:
    """A small privileged-state flow policy checkpoint (random weights) for one task's scene."""
    import torch

    from data.normalize import FeatureStats, save_stats
    from wam.policies.privileged_state import SCENE_JOINTS, SCENE_POSITION
    from wam.policies.state_flow_policy.config import StateFlowConfig
    from wam.policies.state_flow_policy.model import StateFlowModel

    def stats(dim, lo=-1.0, hi=1.0):
        z = np.zeros(dim)
        return FeatureStats(z, z + 1, z + lo, z + hi, z + lo, z + hi, 10)

    cfg = StateFlowConfig(
        horizon=8, action_patch=2, dim=32, heads=2, encoder_layers=1, expert_layers=1, inference_steps=4
    ).with_vocabulary(list(objects), [instruction], [(suite, task_id, instruction)])
    torch.manual_seed(0)
    model = StateFlowModel(cfg)
    with torch.no_grad():  # non-zero head, so the chunks depend on the scene state
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    model.save_pretrained(folder)
    save_stats(
        {
            "observation.state": stats(8),
            "action": stats(7, -0.3, 0.3),
            SCENE_POSITION: stats(3),
            SCENE_JOINTS: stats(3, 0.0, 0.5),
        },
        folder / "norm_stats.json",
    )
    return folder
