"""openpi's own client (``openpi-client`` 0.1.2) drives wam-serve: the protocol is openpi's, not just ours.

``openpi-client`` pins numpy < 2, so it cannot live beside LIBERO's numpy 2: the client side runs in a
side interpreter named by ``WAM_OPENPI_PYTHON`` (``make test`` builds ``.venv-openpi`` and sets it)::

    make .venv-openpi/.installed
    WAM_OPENPI_PYTHON=$PWD/.venv-openpi/bin/python .venv/bin/pytest tests/test_serving_openpi.py

The harness below is what a user of openpi writes for LIBERO (``examples/libero/main.py``): images
resized with ``image_tools.resize_with_pad``, the observation keys, ``client.infer(element)["actions"]``.
It saves what it sent, and the test checks the replies against the same policy run in-process.
"""

import json
import os
import subprocess

import numpy as np
import pytest
from _serving_helpers import Echo, free_port, start_wam_serve, tiny_checkpoint

from eval.serving.server import PolicyServer, ServerThread
from wam.core.policy_interface import Observation
from wam.core.policy_types import load_checkpoint_policy

PY = os.environ.get("WAM_OPENPI_PYTHON")
pytestmark = pytest.mark.skipif(not PY, reason="set WAM_OPENPI_PYTHON to a python with openpi-client")

HARNESS = r"""
import json, sys
import numpy as np
from openpi_client import image_tools
from openpi_client import websocket_client_policy as _websocket_client_policy

port, out, n, size = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
client = _websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=port)
meta = client.get_server_metadata()
rng = np.random.default_rng(0)
sent, replies = {}, []
for k in range(n):  # bounded
    img = rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
    wrist = rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
    element = {
        "observation/image": image_tools.convert_to_uint8(image_tools.resize_with_pad(img, size, size)),
        "observation/wrist_image": image_tools.convert_to_uint8(
            image_tools.resize_with_pad(wrist, size, size)
        ),
        "observation/state": rng.uniform(-1, 1, 8),  # float64, as openpi's LIBERO example builds it
        "prompt": "put the black bowl on the plate",
    }
    result = client.infer(element)
    replies.append({"actions": result["actions"].tolist(), "dtype": str(result["actions"].dtype),
                    "timing": result["server_timing"]})
    for key in ("observation/image", "observation/wrist_image", "observation/state"):
        sent[f"{k}/{key}"] = element[key]
np.savez(out + ".npz", **sent)
try:
    client.infer({"prompt": "no images"})
    error = None
except RuntimeError as e:
    error = str(e)
json.dump({"metadata": {k: v for k, v in meta.items()}, "replies": replies, "error": error}, open(out, "w"))
"""


def drive(tmp_path, port: int, n: int, size: int) -> tuple[dict, np.lib.npyio.NpzFile]:
    script = tmp_path / "harness.py"
    script.write_text(HARNESS)
    out = tmp_path / "openpi.json"
    proc = subprocess.run(
        [PY, str(script), str(port), str(out), str(n), str(size)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": ""},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text()), np.load(str(out) + ".npz")


def observations(sent, n: int, replies: list[dict]) -> list[Observation]:
    """The ``n`` observations openpi's client sent, at the control steps the server gives a request
    without ``observation/step``: each chunk taken as executed whole (0, len(chunk 0), ...)."""
    steps = np.cumsum([0] + [len(r["actions"]) for r in replies[: n - 1]])
    return [
        Observation(
            images={
                "agentview": sent[f"{k}/observation/image"],
                "wrist": sent[f"{k}/observation/wrist_image"],
            },
            state=sent[f"{k}/observation/state"].astype(np.float32),
            task="put the black bowl on the plate",
            step=int(steps[k]),
        )
        for k in range(n)
    ]


def test_openpi_client_gets_the_in_process_actions(tmp_path):
    port = free_port()
    server = start_wam_serve("_serving_helpers:echo", port)  # the wam-serve command itself
    try:
        doc, sent = drive(tmp_path, port, n=3, size=32)
    finally:
        server.terminate()
        assert server.wait(30) == 0  # SIGTERM: a clean exit
    meta = doc["metadata"]
    assert meta["action_dim"] == 7 and meta["image_size"] == [32, 32] and meta["server"] == "wam-serve"
    reference = Echo()
    reference.reset("put the black bowl on the plate")
    for obs, reply in zip(observations(sent, 3, doc["replies"]), doc["replies"], strict=True):
        assert reply["dtype"] == "float32" and reply["timing"]["infer_ms"] >= 0
        np.testing.assert_array_equal(np.array(reply["actions"], np.float32), reference.infer(obs))
    assert "prev_total_ms" in doc["replies"][1]["timing"]
    # a bad request: openpi's client raises on the error text frame, which names the missing key
    assert (
        "Error in inference server" in doc["error"] and "'observation/image' must be an array" in doc["error"]
    )


def test_openpi_client_drives_a_served_checkpoint(tmp_path):
    ckpt = tiny_checkpoint(tmp_path / "ckpt")
    with ServerThread(PolicyServer(str(ckpt), port=0)) as srv:
        size = srv.server.image_size[0]
        doc, sent = drive(tmp_path, srv.port, n=2, size=size)
    reference = load_checkpoint_policy(ckpt, device="cpu")
    reference.reset("put the black bowl on the plate")
    for obs, reply in zip(observations(sent, 2, doc["replies"]), doc["replies"], strict=True):
        np.testing.assert_allclose(np.array(reply["actions"]), reference.infer(obs), rtol=1e-5, atol=1e-6)
