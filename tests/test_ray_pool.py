"""eval.ray_pool and ``wam-eval run --backend ray`` on a local Ray cluster started here.

The cluster lives on the loopback address only (node address 127.0.0.1, no dashboard): Ray reads
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` when it is imported and then never looks up the machine's
network address. Ray is the optional extra ``.[ray]`` (``make test`` installs it with ``.[dev]``).
"""

import json
import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import pytest

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # before Ray is imported
ray = pytest.importorskip("ray")

from eval.pool import WorkerError  # noqa: E402
from eval.ray_pool import imap_unordered  # noqa: E402
from eval.runner import EvalConfig, evaluate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"


@pytest.fixture(scope="module")
def cluster():
    """A two-CPU local Ray instance; yields its GCS address (127.0.0.1:PORT) for other drivers."""
    ctx = ray.init(
        num_cpus=2,
        include_dashboard=False,
        object_store_memory=100 * 2**20,
        configure_logging=False,
        runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([str(ROOT), str(TESTS)])}},
    )
    try:
        address = ctx.address_info["gcs_address"]
        assert address.startswith("127.0.0.1:")
        assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
        yield address
    finally:
        ray.shutdown()


class Worker:
    """Squares items; remembers its process and how many items it did (per-worker state)."""

    def __init__(self, fail_on=None, fail_setup=False):
        if fail_setup:
            raise RuntimeError("no GPU here")
        self.fail_on, self.done = fail_on, 0

    def __call__(self, item):
        if item == self.fail_on:
            raise ValueError(f"cannot do {item}")
        self.done += 1
        return item * item, os.getpid(), self.done


def test_every_item_once_on_ray_workers(cluster):
    items = list(range(9))
    out = dict(imap_unordered(items, Worker, workers=2))
    assert sorted(out) == items and all(out[i][0] == i * i for i in items)
    pids = {r[1] for r in out.values()}
    assert os.getpid() not in pids and len(pids) == 2
    assert sum(max(r[2] for r in out.values() if r[1] == p) for p in pids) == 9  # each kept its count


@pytest.mark.slow  # ~30 s of Ray start-up and worker deaths; the default run keeps the basic Ray round trip
def test_failures_are_named(cluster):
    with pytest.raises(WorkerError, match=r"(?s)item 3 failed.*ValueError: cannot do 3"):
        list(imap_unordered([1, 2, 3, 4], partial(Worker, fail_on=3), workers=2))
    with pytest.raises(WorkerError, match="(?s)died.*no GPU here"):
        list(imap_unordered([1, 2], partial(Worker, fail_setup=True), workers=1))
    with pytest.raises(ValueError, match=r"has 2 CPU\(s\) but 3 worker\(s\) x 1 need 3"):
        list(imap_unordered([1, 2, 3], Worker, workers=3))
    with pytest.raises(ValueError, match=r"has 0 GPU\(s\)"):
        list(imap_unordered([1], Worker, workers=1, gpus_per_worker=0.5))


def cfg(tmp_path, **kw) -> EvalConfig:
    base = dict(
        policy="oracle", suites=("libero_spatial",), tasks=(0,), trials=2, out=str(tmp_path), max_steps=40
    )
    base.update(kw)
    return EvalConfig(**base)


def episodes(doc):
    return doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"]


def key(doc):
    return [
        (e["trial"], e["max_stages"], e["episode_progress"], e["steps"], e["success"]) for e in episodes(doc)
    ]


@pytest.mark.slow  # ~80 s: two full evaluations (Ray and the process pool) on the simulator
def test_ray_backend_matches_the_process_pool_and_resumes_from_another_driver(tmp_path, cluster):
    local = evaluate(cfg(tmp_path / "local", workers=2), show_progress=False)
    first = evaluate(cfg(tmp_path / "ray", trials=1, backend="ray", workers=2), show_progress=False)
    # a second driver (the CLI, another process) joins the same cluster by address and resumes the run
    cmd = [sys.executable, "-m", "eval.cli", "run", "--policy", "oracle", "--suites", "libero_spatial"]
    cmd += ["--tasks", "0", "--trials", "2", "--max-steps", "40", "--workers", "2", "--quiet"]
    cmd += ["--backend", "ray", "--address", cluster, "--out", str(tmp_path / "ray")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((tmp_path / "ray" / "metrics.json").read_text())
    assert key(doc) == key(local)  # bit-identical episodes, whatever the backend
    assert episodes(doc)[0] == episodes(first)[0]  # the first driver's episode was kept, not re-run
    assert any(e[1][0] >= 1 for e in key(doc))  # the oracle got somewhere in 40 steps: non-trivial
    assert doc["config"]["backend"] == "ray" and doc["config"]["address"] == cluster


def test_ray_backend_bad_input():
    with pytest.raises(ValueError, match="belong to backend 'ray'"):
        cfg(Path("unused"), address="127.0.0.1:1").validated()
    with pytest.raises(ValueError, match="backend must be one of"):
        cfg(Path("unused"), backend="slurm").validated()
