"""wam-eval --policy ws://...: served episodes on the real simulator, faults and bad input.

The server is killed mid-episode, the connection is cut mid-request, the reply has the wrong shape:
each time the episode is recorded with a named error, the client reconnects for the next episode and
finished episodes are kept. Loopback only; every wait is bounded.
"""

import json
import threading

import numpy as np
import pytest
from _serving_helpers import CuttableProxy, env_with_tests_on_path, free_port, start_wam_serve, wait_for

from eval.runner import EvalConfig, evaluate
from eval.serving.server import PolicyServer, ServerThread
from eval.suites import task_spec

pytestmark = pytest.mark.sim


def cfg(tmp_path, policy, **kw) -> EvalConfig:
    base = dict(
        policy=policy, suites=("libero_spatial",), tasks=(0,), trials=2, out=str(tmp_path), max_steps=12
    )
    base.update(kw)
    return EvalConfig(**base)


def episodes(doc):
    return doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"]


def key(doc):
    return [
        (e["trial"], e["max_stages"], e["episode_progress"], e["steps"], e["n_queries"], e["success"])
        for e in episodes(doc)
    ]


def test_served_policy_gives_the_in_process_episodes_and_per_call_timing(tmp_path, capsys):
    local = evaluate(cfg(tmp_path / "local", "_serving_helpers:echo_blind"), show_progress=False)
    with ServerThread(PolicyServer("_serving_helpers:echo_blind", port=0)) as srv:
        url = srv.url
        remote = evaluate(cfg(tmp_path / "remote", url), show_progress=False)
    assert key(remote) == key(local) and remote["n_errors"] == 0
    assert (
        remote["config"]["policy"] == url
        and remote["config"]["served_policy"] == "_serving_helpers:echo_blind"
    )
    # the same address now serves another policy: resuming into that run folder is refused
    with (
        ServerThread(PolicyServer("_serving_helpers:hang_after", port=srv.port)),
        pytest.raises(
            ValueError,
            match=r"holds episodes of another policy: .* was kind=server, served=\{'kind': 'factory', "
            r"'target': '_serving_helpers:echo_blind'.* now",
        ),
    ):
        evaluate(cfg(tmp_path / "remote", url), show_progress=False)
    assert [e["steps"] for e in episodes(remote)] == [12, 12]
    for e in episodes(remote):
        assert len(e["timing"]["roundtrip_ms"]) == e["n_queries"] == 2  # 12 steps, 8-action chunks
        assert all(r >= i for i, r in zip(e["timing"]["infer_ms"], e["timing"]["roundtrip_ms"], strict=True))
    t = remote["timing"]
    assert t["n_calls"] == 4 and t["roundtrip_ms"]["p95"] >= t["roundtrip_ms"]["p50"] > 0
    assert "timing" not in local and "timing" not in episodes(local)[0]
    saved = json.loads((tmp_path / "remote" / "metrics.json").read_text())
    assert saved["timing"]["n_calls"] == 4


def test_images_are_rendered_and_resized_for_the_server(tmp_path):
    # the env renders both views at 48 x 48 (--image-size); the server asks for 32 x 32 and gets them
    with ServerThread(PolicyServer("_serving_helpers:echo", port=0)) as srv:
        doc = evaluate(
            cfg(tmp_path, srv.url, trials=1, max_steps=6, image_size=(48, 48)), show_progress=False
        )
        policy = srv.server.policies[0]
    assert doc["n_errors"] == 0 and episodes(doc)[0]["steps"] == 6 and policy.calls == 2
    assert policy.seen_shapes == {("agentview", (32, 32, 3)), ("wrist", (32, 32, 3))}
    assert policy.resets == [task_spec("libero_spatial", 0).language]  # the first observation's prompt


def test_server_killed_mid_episode(tmp_path):
    port, marker = free_port(), tmp_path / "hanging"
    url = f"ws://127.0.0.1:{port}?connect_timeout=60&request_timeout=60"
    first = start_wam_serve(
        "_serving_helpers:hang_after",
        port,
        env=env_with_tests_on_path(WAM_TEST_HANG_AFTER=2, WAM_TEST_MARKER=marker),
    )
    result, restarted = {}, []
    run = threading.Thread(
        target=lambda: result.update(doc=evaluate(cfg(tmp_path / "run", url), show_progress=False))
    )
    try:
        run.start()
        wait_for(marker.exists, 60, "the server did not reach its second request")
        first.kill()  # mid-episode: trial 0 is waiting for the reply to its second query
        first.wait(10)
        restarted.append(start_wam_serve("_serving_helpers:hang_after", port))
        run.join(120)
        assert not run.is_alive()
    finally:
        first.kill()
        for p in restarted:
            p.kill()
            p.wait(10)
    doc = result["doc"]
    eps = episodes(doc)
    assert "ServerConnectionLost" in eps[0]["error"] and "lost mid-request" in eps[0]["error"]
    assert eps[0]["steps"] == 4  # the first chunk (4 actions) ran before the server died
    assert eps[1]["error"] is None and eps[1]["steps"] == 12  # the client reconnected for trial 1
    assert doc["n_errors"] == 1


def test_connection_dropped_mid_request_then_reconnects(tmp_path, monkeypatch):
    monkeypatch.setenv("WAM_TEST_SLOW_S", "0.3")
    with ServerThread(PolicyServer("_serving_helpers:slow", port=0)) as srv, CuttableProxy(srv.port) as proxy:
        policy = srv.server.policies[0]
        result = {}
        url = f"ws://127.0.0.1:{proxy.port}?connect_timeout=30&request_timeout=30"
        run = threading.Thread(
            target=lambda: result.update(doc=evaluate(cfg(tmp_path, url), show_progress=False))
        )
        run.start()
        wait_for(lambda: policy.calls >= 1, 60, "no request reached the server")
        proxy.cut()  # while the second request of trial 0 is in flight
        run.join(120)
        assert not run.is_alive()
        eps = episodes(result["doc"])
        assert "ServerConnectionLost" in eps[0]["error"] and "connection dropped" in eps[0]["error"]
        assert eps[1]["error"] is None and eps[1]["steps"] == 12  # the client reconnected for trial 1
        # a rerun resumes: the failed episode runs again, the finished one is kept as it was
        again = episodes(evaluate(cfg(tmp_path, url), show_progress=False))
    assert again[0]["error"] is None and again[0]["steps"] == 12 and again[1] == eps[1]


def test_wrong_shaped_replies_are_recorded_per_episode(tmp_path):
    with ServerThread(PolicyServer("_serving_helpers:wrong_shape", port=0)) as srv:
        doc = evaluate(cfg(tmp_path, srv.url), show_progress=False)
    errors = [e["error"] for e in episodes(doc)]
    assert all("BadReply" in e and "actions of shape (4, 6); expected (H, 7)" in e for e in errors)
    assert doc["n_errors"] == 2 and [e["steps"] for e in episodes(doc)] == [0, 0]


def test_bad_servers_are_named_before_any_episode_runs(tmp_path):
    closed = free_port()
    with pytest.raises(ValueError, match=f"no policy server at ws://127.0.0.1:{closed} within 1 s"):
        evaluate(cfg(tmp_path / "a", f"ws://127.0.0.1:{closed}?connect_timeout=1"), show_progress=False)
    with (
        ServerThread(PolicyServer("_serving_helpers:six_dim", port=0)) as srv,
        pytest.raises(ValueError, match="declares action_dim 6"),
    ):
        evaluate(cfg(tmp_path / "b", srv.url), show_progress=False)
    with ServerThread(PolicyServer("_serving_helpers:echo_blind", port=0)) as srv:  # horizon 8
        with pytest.raises(
            ValueError, match=r"declares chunks of 8 \(action_horizon\): sync: execute=10 outside \[1, 8\]"
        ):
            evaluate(cfg(tmp_path / "c", srv.url, execution="sync:10"), show_progress=False)
        assert srv.server.policies[0].calls == 0
    assert not any((tmp_path / d / "metrics.json").exists() for d in "abc")


def test_privileged_state_policy_served_end_to_end(tmp_path):
    from _serving_helpers import state_policy_checkpoint

    from eval.libero_env import LiberoEnv
    from eval.serving.client import RemotePolicy
    from wam.core.policy_types import load_checkpoint_policy

    spec = task_spec("libero_spatial", 0)
    with LiberoEnv("libero_spatial", 0, cameras=(), environment_state=True) as env:
        obs = env.reset(0)
    ckpt = str(
        state_policy_checkpoint(
            tmp_path / "ckpt", obs.environment_objects, spec.language, "libero_spatial", 0
        )
    )
    local = load_checkpoint_policy(ckpt)
    with ServerThread(PolicyServer(ckpt, port=0)) as srv:
        client = RemotePolicy(srv.url, connect_timeout=5)
        assert client.environment_state is True and client.cameras == () and client.horizon == 8
        for p in (local, client):
            p.reset(spec.language)
        for _ in range(2):  # the scene state travels bit for bit: the same chunks as in-process
            np.testing.assert_array_equal(client.infer(obs), local.infer(obs))
        client.close()
        # through the runner: the env fills the scene state because the server's policy asks for it
        served = evaluate(
            cfg(tmp_path / "served", srv.url, trials=1, execution="sync:4"), show_progress=False
        )
        assert srv.server.policies[0].generator is not None
        with pytest.raises(ValueError, match="suite.*libero_goal.*not trained on; its server lists 1 task"):
            cfg(tmp_path / "goal", srv.url, suites=("libero_goal",)).validated()
    assert served["n_errors"] == 0 and episodes(served)[0]["n_queries"] == 3
    assert served["config"]["served_policy"] == ckpt
