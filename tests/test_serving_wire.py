"""eval.serving.wire: openpi's msgpack-numpy frames, never pickle, and the LIBERO observation dicts."""

import msgpack
import numpy as np
import pytest
from PIL import Image

from eval.serving import wire
from wam.core.policy_interface import Observation


def test_arrays_and_scalars_round_trip_in_openpis_layout():
    msg = {
        "observation/image": np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3),
        "observation/state": np.linspace(-1, 1, 8, dtype=np.float32),
        "prompt": "put the bowl on the plate",
        "scalar": np.float32(2.5),
        "float64": np.float64(0.5),  # a subclass of float: msgpack sends it as a plain float, as openpi
        "nested": {"ids": np.array([1, 2], dtype=np.int64), "none": None},
    }
    back = wire.unpackb(wire.packb(msg))
    for key in ("observation/image", "observation/state"):
        assert back[key].dtype == msg[key].dtype and np.array_equal(back[key], msg[key])
    assert back["prompt"] == msg["prompt"] and back["nested"]["none"] is None
    assert isinstance(back["scalar"], np.float32) and back["scalar"] == 2.5
    assert type(back["float64"]) is float and back["float64"] == 0.5
    assert np.array_equal(back["nested"]["ids"], [1, 2])
    # the map an array travels as is openpi_client.msgpack_numpy's, key for key
    raw = msgpack.unpackb(wire.packb({"a": np.zeros((2, 2), np.float32)}), raw=False)["a"]
    assert raw == {b"__ndarray__": True, b"data": bytes(16), b"dtype": "<f4", b"shape": [2, 2]}
    # a non-contiguous view is sent as its C-order values
    view = np.arange(12, dtype=np.int32).reshape(3, 4)[:, ::2]
    assert np.array_equal(wire.unpackb(wire.packb(view)), view)


def test_nothing_is_pickled_either_way():
    with pytest.raises(wire.WireError, match="object"):
        wire.packb({"x": np.array([{"a": 1}], dtype=object)})
    with pytest.raises(wire.WireError, match="complex"):
        wire.packb(np.zeros(2, dtype=np.complex64))
    with pytest.raises(wire.WireError, match="type set"):
        wire.packb({"x": {1, 2}})
    # a frame announcing an object array (what a pickle-based decoder would unpickle) is refused
    evil = msgpack.packb({b"__ndarray__": True, b"data": b"\x80\x04N.", b"dtype": "|O", b"shape": [1]})
    with pytest.raises(wire.WireError, match="refused array dtype object"):
        wire.unpackb(evil)


@pytest.mark.parametrize(
    "frame, match",
    [
        (b"\xc1", "not a msgpack frame"),  # a reserved byte
        (msgpack.packb({"a": 1}) + b"junk", "not a msgpack frame"),  # trailing bytes
        (
            msgpack.packb({b"__ndarray__": True, b"data": b"\0" * 7, b"dtype": "<f4", b"shape": [2]}),
            "needs 8 bytes, got 7",
        ),
        (
            msgpack.packb({b"__ndarray__": True, b"data": b"", b"dtype": "nope", b"shape": [0]}),
            "unknown array dtype",
        ),
        (
            msgpack.packb({b"__ndarray__": True, b"data": b"", b"dtype": "<f4", b"shape": [-1]}),
            "non-negative ints",
        ),
        ("text", "must be binary"),
    ],
)
def test_malformed_frames_are_named(frame, match):
    with pytest.raises(wire.WireError, match=match):
        wire.unpackb(frame)


def test_resize_with_pad_keeps_aspect_and_pads_black():
    img = np.full((100, 200, 3), 200, dtype=np.uint8)
    out = wire.resize_with_pad(img, 224, 224)
    assert out.shape == (224, 224, 3) and out.dtype == np.uint8
    assert (out[:56] == 0).all() and (out[168:] == 0).all()  # 112 rows of content, centred
    assert (out[56:168] == 200).all()
    square = np.random.default_rng(0).integers(0, 256, (256, 256, 3), dtype=np.uint8)
    expected = np.asarray(Image.fromarray(square).resize((224, 224), resample=Image.BILINEAR))
    assert np.array_equal(wire.resize_with_pad(square, 224, 224), expected)  # square: a plain bilinear resize
    assert wire.resize_with_pad(square, 256, 256) is square


def obs(**kw):
    base = dict(
        images={"agentview": np.full((8, 8, 3), 1, np.uint8), "wrist": np.full((8, 8, 3), 2, np.uint8)},
        state=np.arange(8, dtype=np.float32),
        task="open the drawer",
        step=17,
    )
    base.update(kw)
    return Observation(**base)


def test_observation_round_trip_with_and_without_extensions():
    o = obs(environment_state=np.ones((2, 13), np.float32), environment_objects=("bowl", "plate"))
    plain = wire.encode_observation(o, ("agentview", "wrist"), (16, 16))
    assert set(plain) == {"observation/image", "observation/wrist_image", "observation/state", "prompt"}
    assert plain["observation/image"].shape == (16, 16, 3)
    ext = wire.encode_observation(o, ("wrist",), None, extensions=True, environment_state=True)
    back = wire.decode_observation(wire.unpackb(wire.packb(ext)), ("wrist",), environment_state=True)
    assert back.step == 17 and back.task == "open the drawer" and set(back.images) == {"wrist"}
    assert np.array_equal(back.images["wrist"], o.images["wrist"]) and back.state.dtype == np.float32
    assert back.environment_objects == ("bowl", "plate") and back.environment_state.shape == (2, 13)
    assert wire.decode_observation(wire.unpackb(wire.packb(plain)), ()).step == 0  # openpi sends no step


@pytest.mark.parametrize(
    "change, needs_env, match",
    [
        (lambda m: m.pop("observation/state"), False, "'observation/state' must be an array, got missing"),
        (lambda m: m.update({"observation/state": np.zeros(7)}), False, r"\(8,\) real array"),
        (lambda m: m.update({"observation/image": np.zeros((4, 4, 3), np.float32)}), False, "uint8 image"),
        (lambda m: m.pop("prompt"), False, "'prompt' must be a string"),
        (lambda m: m.update({"observation/step": "3"}), False, "must be an int"),
        (lambda m: None, True, "'observation/environment_state' must be an array, got missing"),
        (
            lambda m: m.update(
                {
                    "observation/environment_state": np.zeros((3, 2), np.float32),
                    "observation/environment_objects": ["a"],
                }
            ),
            True,
            "names 1 objects but",
        ),
    ],
)
def test_bad_requests_name_the_key(change, needs_env, match):
    msg = wire.unpackb(wire.packb(wire.encode_observation(obs(), ("agentview", "wrist"), None)))
    change(msg)
    with pytest.raises(wire.RequestError, match=match):
        wire.decode_observation(msg, ("agentview", "wrist"), environment_state=needs_env)
    with pytest.raises(wire.RequestError, match="must be a map"):
        wire.decode_observation([1, 2], ())


def test_encoding_needs_what_the_server_reads():
    with pytest.raises(wire.RequestError, match="no 'wrist' image"):
        wire.encode_observation(obs(images={}), ("wrist",), None)
    with pytest.raises(wire.RequestError, match="carries no environment state"):
        wire.encode_observation(obs(), (), None, environment_state=True)


def test_goal_progress_round_trip_and_its_checks():
    o = obs(goal_progress=np.array([0.5, 0.0], np.float32))
    msg = wire.encode_observation(o, (), None, extensions=True, goal_progress=True)
    back = wire.decode_observation(wire.unpackb(wire.packb(msg)), (), goal_progress=True)
    np.testing.assert_array_equal(back.goal_progress, [0.5, 0.0])
    assert wire.decode_observation(msg, ()).goal_progress is None  # a policy that does not read it
    with pytest.raises(wire.RequestError, match="carries none"):
        wire.encode_observation(obs(), (), None, goal_progress=True)
    for bad in (np.array([1.5], np.float32), np.zeros((1, 2), np.float32), np.array([1], np.int64)):
        with pytest.raises(wire.RequestError, match="'observation/goal_progress' must be a \\(J,\\) float"):
            wire.decode_observation({**msg, wire.GOAL_PROGRESS_KEY: bad}, (), goal_progress=True)
