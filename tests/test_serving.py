"""eval.serving: wam-serve and RemotePolicy over real websockets on 127.0.0.1 (no simulator).

Every request loop here is bounded in count, and every wait in time.
"""

import http.client
import socket
import threading
import time

import numpy as np
import pytest
from _serving_helpers import Echo, RawServer, tiny_checkpoint
from websockets.sync.client import connect

from eval.serving import wire
from eval.serving.cli import main as serve_main
from eval.serving.client import (
    BadReply,
    MalformedReply,
    RemotePolicy,
    RemotePolicyError,
    ServerConnectionLost,
    ServerError,
    ServerMetadataError,
    ServerUnreachable,
    parse_url,
)
from eval.serving.server import PolicyServer, PortInUseError, ServeError, ServerThread
from wam.core.policy_interface import Observation
from wam.core.policy_types import load_checkpoint_policy


def serve(spec="_serving_helpers:echo", **kw) -> ServerThread:
    return ServerThread(PolicyServer(spec, port=0, **kw))


def observation(step=0, task="put the bowl on the plate", size=32, seed=0):
    rng = np.random.default_rng(seed)
    images = {c: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for c in ("agentview", "wrist")}
    return Observation(images=images, state=rng.uniform(-1, 1, 8).astype(np.float32), task=task, step=step)


def raw_connect(url):
    return connect(url, open_timeout=5, compression=None, proxy=None, max_size=None, legacy=True)


def test_metadata_healthz_and_exact_actions():
    with serve() as srv:
        client = RemotePolicy(srv.url, connect_timeout=5)
        meta = client.metadata
        assert meta["server"] == "wam-serve" and meta[wire.PROTOCOL_KEY] == wire.PROTOCOL_VERSION
        assert meta["action_dim"] == 7 and meta["action_horizon"] == 4 and meta["state_dim"] == 8
        assert meta["cameras"] == ["agentview", "wrist"] and meta["image_size"] == [32, 32]
        assert client.cameras == ("agentview", "wrist") and client.image_size == (32, 32)
        assert client.horizon == 4 and client.environment_state is False
        reference = Echo()
        client.reset("put the bowl on the plate")
        reference.reset("put the bowl on the plate")
        for step in range(3):  # bounded
            o = observation(step * 4, seed=step)
            got = client.infer(o)
            assert got.dtype == np.float32 and np.array_equal(got, reference.infer(o))
        assert client.last_timing["infer_ms"] >= 0 and client.last_timing["roundtrip_ms"] > 0
        timing = client.take_timing()
        assert len(timing["infer_ms"]) == len(timing["roundtrip_ms"]) == 3
        assert all(r >= i for i, r in zip(timing["infer_ms"], timing["roundtrip_ms"], strict=True))
        assert client.take_timing() == {"infer_ms": [], "roundtrip_ms": []}
        client.close()
        conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=5)
        conn.request("GET", "/healthz")
        reply = conn.getresponse()
        assert reply.status == 200 and reply.read() == b"OK\n"


def test_reset_message_and_new_prompt_reset_the_policy():
    with serve() as srv:
        policy = srv.server.policies[0]
        client = RemotePolicy(srv.url, connect_timeout=5)
        client.reset("task a")
        client.reset("task a")  # an explicit reset, same prompt: resets again
        assert policy.resets == ["task a", "task a"]
        client.infer(observation(task="task a"))
        assert policy.resets == ["task a", "task a"]  # same prompt: no extra reset
        client.close()
        # a plain openpi-style client (no reset message): the first observation and each new prompt reset
        with raw_connect(srv.url) as ws:
            wire.unpackb(ws.recv(timeout=5))
            for task in ("task b", "task b", "task c"):
                msg = wire.encode_observation(observation(task=task), ("agentview", "wrist"), None)
                ws.send(wire.packb(msg))
                reply = wire.unpackb(ws.recv(timeout=5))
                assert reply["actions"].shape == (4, 7)
        assert policy.resets[2:] == ["task b", "task c"]
        assert "prev_total_ms" in reply["server_timing"]  # from the second request on


def test_bad_requests_get_a_text_frame_then_close_and_the_server_lives_on():
    with serve() as srv:
        cases = [
            (b"\xc1\x00", "bad request: not a msgpack frame"),
            ("hello", "bad request: expected a binary msgpack frame"),
            (wire.packb({"prompt": "x"}), "bad request: 'observation/image' must be an array, got missing"),
            (wire.packb({"reset": True}), "a reset message needs a string 'prompt'"),
        ]
        for frame, expected in cases:
            with raw_connect(srv.url) as ws:
                wire.unpackb(ws.recv(timeout=5))
                ws.send(frame)
                text = ws.recv(timeout=5)
                assert isinstance(text, str) and expected in text
                with pytest.raises(Exception) as closed:
                    ws.recv(timeout=5)
                assert getattr(closed.value, "rcvd", None) is not None and closed.value.rcvd.code == 1008
        client = RemotePolicy(srv.url, connect_timeout=5)  # still serving
        client.reset("t")
        assert client.infer(observation()).shape == (4, 7)


def test_policy_failure_and_wrong_shape_are_named_errors():
    with serve("_serving_helpers:raises") as srv:
        client = RemotePolicy(srv.url, connect_timeout=5)
        client.reset("t")
        with pytest.raises(
            ServerError, match="(?s)failed: policy '_serving_helpers:raises' failed.*model exploded"
        ):
            client.infer(observation())
        client.reset("t")  # reconnects after the server closed the connection
        assert client._ws is not None
    with serve("_serving_helpers:wrong_shape") as srv:
        client = RemotePolicy(srv.url, connect_timeout=5)
        client.reset("t")
        with pytest.raises(BadReply, match=r"actions of shape \(4, 6\); expected \(H, 7\)"):
            client.infer(observation())


def test_malformed_replies_from_a_server_are_named():
    # an openpi-style server (no wam_protocol): reset only pings, the first request gets the frame below
    for reply, error, match in [
        (b"\xc1", MalformedReply, "malformed frame: not a msgpack frame"),
        (wire.packb([1, 2]), MalformedReply, "replied with a list, not a map"),
        (wire.packb({"action": np.zeros((2, 7))}), BadReply, "without an 'actions' array"),
        (wire.packb({"actions": np.zeros((3, 7))}), BadReply, "declared action_horizon 2 but replied with 3"),
    ]:
        meta = wire.packb({"action_horizon": 2})
        with RawServer([meta, reply]) as raw:
            client = RemotePolicy(raw.url, connect_timeout=5)
            assert client.cameras == ("agentview", "wrist") and client.image_size == (256, 256)
            client.reset("t")
            with pytest.raises(error, match=match):
                client.infer(observation(size=256))


def test_frames_over_the_limit_are_refused():
    with serve(max_frame_bytes=4096) as srv:
        client = RemotePolicy(srv.url, connect_timeout=5)
        client.reset("t")
        with pytest.raises(RemotePolicyError, match="frame has .* bytes, over the server's limit of 4096"):
            client.infer(observation())  # two 32 x 32 images: > 4 KiB
        client.close()
        with raw_connect(srv.url) as ws:  # a client that does not check: the server closes with 1009
            wire.unpackb(ws.recv(timeout=5))
            ws.send(wire.packb({"blob": np.zeros(8192, np.uint8)}))
            with pytest.raises(Exception) as closed:
                ws.recv(timeout=5)
            assert closed.value.rcvd.code == 1009


def test_slots_bound_concurrent_connections():
    with serve("_serving_helpers:slow", slots=2, slot_wait_s=0.5) as srv:
        a, b = RemotePolicy(srv.url, connect_timeout=5), RemotePolicy(srv.url, connect_timeout=5)
        with pytest.raises(ServerError, match="busy: its 2 policy slot"):
            RemotePolicy(srv.url, connect_timeout=5)
        a.reset("task a")
        b.reset("task b")
        out = {}
        threads = [
            threading.Thread(target=lambda p=p, k=k: out.update({k: p.infer(observation(task=k))}))
            for p, k in ((a, "task a"), (b, "task b"))
        ]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        for t in threads:
            t.join(10)
        assert set(out) == {"task a", "task b"}
        assert time.monotonic() - t0 < 0.95  # two 0.5 s calls ran at the same time, one per slot
        assert sorted(p.resets for p in srv.server.policies) == [["task a"], ["task b"]]
        a.close()
        time.sleep(0.2)
        RemotePolicy(srv.url, connect_timeout=5).close()  # a freed slot is taken again


def test_wam_slots_share_the_weights_and_keep_their_own_episodes(tmp_path):
    ckpt = str(tiny_checkpoint(tmp_path / "ckpt"))
    with serve(ckpt, slots=2) as srv:
        first, second = srv.server.policies
        assert second.model is first.model and second.session is not first.session
        # a served checkpoint's identity is its weights', whatever the URL's transport options
        from eval.policy_specs import policy_identity

        served = policy_identity(f"{srv.url}?connect_timeout=7")
        assert served == policy_identity(srv.url) == {"kind": "server", "served": policy_identity(ckpt)}
        assert served["served"]["sha256"].startswith("sha256:")
        clients = [RemotePolicy(srv.url, connect_timeout=5) for _ in range(2)]
        size = srv.server.image_size[0]
        tasks = ("put the bowl on the plate", "open the drawer")
        for client, task in zip(clients, tasks, strict=True):
            client.reset(task)
        got = {t: [] for t in tasks}

        def run(client, task):
            for step in range(2):  # bounded
                got[task].append(client.infer(observation(step, task=task, size=size, seed=step)))

        threads = [threading.Thread(target=run, args=pair) for pair in zip(clients, tasks, strict=True)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
    for task in tasks:  # each connection's episode equals the same episode run alone in-process
        reference = load_checkpoint_policy(ckpt, device="cpu")
        reference.reset(task)
        for step in range(2):
            expected = reference.infer(observation(step, task=task, size=size, seed=step))
            np.testing.assert_allclose(got[task][step], expected, rtol=1e-5, atol=1e-6)


def test_client_reconnects_after_a_server_restart_between_episodes():
    with serve() as srv:
        port = srv.port
        client = RemotePolicy(srv.url, connect_timeout=5)
        client.reset("t")
        client.infer(observation())
    with ServerThread(PolicyServer("_serving_helpers:echo", port=port)):
        client.reset("t")  # the old connection is dead: the reset reconnects
        assert client.infer(observation()).shape == (4, 7)
    with pytest.raises(ServerConnectionLost, match="lost mid-request"):
        client.infer(observation())  # the server went away (close code 1001): named


def test_changed_metadata_on_reconnect_is_refused():
    with serve() as srv:
        port = srv.port
        client = RemotePolicy(srv.url, connect_timeout=5)
    with (
        ServerThread(PolicyServer("_serving_helpers:echo_blind", port=port)),
        pytest.raises(ServerMetadataError, match="different metadata .*cameras.*another policy"),
    ):
        client.reset("t")


def test_unreachable_server_is_a_bounded_named_error():
    port = _closed_port()
    t0 = time.monotonic()
    with pytest.raises(ServerUnreachable, match=f"no policy server at ws://127.0.0.1:{port} within 1 s"):
        RemotePolicy(f"ws://127.0.0.1:{port}?connect_timeout=1")
    assert time.monotonic() - t0 < 5


def test_metadata_the_runner_cannot_execute_is_refused():
    for meta, match in [
        ({"action_dim": 14}, "declares action_dim 14; the LIBERO runner executes 7-D"),
        ({"action_horizon": 0}, "action_horizon 0"),
        ({"state_dim": 32}, "state_dim 32"),
        ({"cameras": ["left"]}, "cameras"),
        ({"image_size": [0, 3]}, "image_size"),
    ]:
        with RawServer([wire.packb(meta)]) as raw, pytest.raises(ServerMetadataError, match=match):
            RemotePolicy(raw.url, connect_timeout=5)
    with serve("_serving_helpers:six_dim") as srv, pytest.raises(ServerMetadataError, match="action_dim 6"):
        RemotePolicy(srv.url, connect_timeout=5)


def test_privileged_state_travels_as_our_extension():
    with serve("_serving_helpers:privileged") as srv:
        client = RemotePolicy(srv.url, connect_timeout=5)
        assert client.environment_state is True and client.cameras == ()
        client.reset("t")
        state = np.arange(26, dtype=np.float32).reshape(2, 13)
        o = Observation(
            images={},
            state=np.zeros(8, np.float32),
            task="t",
            environment_state=state,
            environment_objects=("bowl", "plate"),
        )
        chunk = client.infer(o)
        assert chunk[0, 0] == pytest.approx(state.sum() / 1000) and chunk[0, 1] == pytest.approx(0.02)
        with pytest.raises(RemotePolicyError, match="carries no environment state"):
            client.infer(Observation(images={}, state=np.zeros(8, np.float32), task="t"))


def test_goal_progress_travels_as_our_extension():
    with serve("_serving_helpers:goal_reader") as srv:
        client = RemotePolicy(srv.url, connect_timeout=5)
        assert client.goal_progress is True and client.environment_state is False
        client.reset("t")
        o = Observation(images={}, state=np.zeros(8, np.float32), task="t",
                        goal_progress=np.array([0.25, 1.0], np.float32))
        np.testing.assert_array_equal(client.infer(o)[0, :3], [0.25, 1.0, 0.0])
        with pytest.raises(RemotePolicyError, match="goal_progress.*carries none"):
            client.infer(Observation(images={}, state=np.zeros(8, np.float32), task="t"))


def test_bad_server_setups_are_refused_before_listening(capsys):
    with pytest.raises(ServeError, match="reads the live simulator"):
        PolicyServer("oracle", port=0)
    with pytest.raises(ValueError, match="policy 'nope'"):
        PolicyServer("nope", port=0)
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen(1)
        port = held.getsockname()[1]
        with pytest.raises(PortInUseError, match=f"127.0.0.1:{port} is already in use"):
            ServerThread(PolicyServer("zero", port=port)).start()
        assert serve_main(["--policy", "zero", "--port", str(port)]) == 2
    assert f"127.0.0.1:{port} is already in use" in capsys.readouterr().err


def test_url_options():
    assert parse_url("ws://127.0.0.1:9/x?request_timeout=2&a=b") == (
        "ws://127.0.0.1:9/x?a=b",
        {"request_timeout": 2.0},
    )
    for bad in ("http://127.0.0.1:9", "ws://127.0.0.1:9?connect_timeout=-1", "ws://127.0.0.1:x"):
        with pytest.raises(ValueError):
            parse_url(bad)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_act_checkpoint_serves_what_it_infers_in_process(tmp_path):
    """ACTSmooth over the wire: the privileged state goes out, the bootstrap chunk comes back (a hold, then
    the model's actions), equal to the same checkpoint in process."""
    from wam.policies.act.tiny import write_tiny_checkpoint
    from wam.policies.privileged_state_tiny import TASK

    obs = write_tiny_checkpoint(tmp_path / "act")
    with serve(str(tmp_path / "act")) as srv:
        client = RemotePolicy(srv.url, connect_timeout=5)
        assert client.environment_state is True and client.cameras == () and client.horizon == 8
        client.reset(TASK)
        remote = client.infer(obs)
    local = load_checkpoint_policy(tmp_path / "act")
    local.reset(TASK)
    np.testing.assert_allclose(remote, local.infer(obs), rtol=1e-5, atol=1e-6)
    assert not remote[0, :6].any()
