"""openpi's wire format: msgpack frames with NumPy arrays, and the LIBERO observation / reply dicts.

Frames are msgpack maps. An array travels as the map ``{b"__ndarray__": True, b"data": raw bytes,
b"dtype": dtype.str, b"shape": [...]}`` and a NumPy scalar as ``{b"__npgeneric__": True, b"data": value,
b"dtype": dtype.str}``: byte for byte what ``openpi_client.msgpack_numpy`` ([openpi]) writes and reads, so
either side can be openpi's. Nothing is pickled: object, void and complex arrays are refused when packing
and when unpacking, and a decoded array whose byte count does not match its dtype and shape is a
:class:`WireError` (never a silent reinterpretation).

Request and reply (openpi's LIBERO client; keys in :data:`IMAGE_KEYS` and the constants below)::

    request  {"observation/image": (H, W, 3) uint8, "observation/wrist_image": (H, W, 3) uint8,
              "observation/state": (8,) float, "prompt": str}            # images upright
    reply    {"actions": (H, 7) float32, "server_timing": {"infer_ms": float, "prev_total_ms": float}}

Our extensions, sent only to a server whose metadata holds ``"wam_protocol"`` (openpi servers never see
them): ``"observation/step"`` (int, the control step), ``"observation/environment_state"`` ((K, F)
float32, the privileged scene state) with ``"observation/environment_objects"`` (K names), for policies
that declare ``environment_state = True``; ``"observation/goal_progress"`` ((J,) float32, each goal
conjunct's latched progress) for policies that declare ``goal_progress = True``; and the control message
``{"reset": True, "prompt": str}``, answered with ``{"reset": True, "server_timing": {"reset_ms": float}}``.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
from PIL import Image

from wam.core.policy_interface import STATE_DIM, Observation

#: Our camera names -> openpi's LIBERO observation keys.
IMAGE_KEYS: dict[str, str] = {"agentview": "observation/image", "wrist": "observation/wrist_image"}
STATE_KEY = "observation/state"
PROMPT_KEY = "prompt"
STEP_KEY = "observation/step"
ENV_STATE_KEY = "observation/environment_state"
ENV_OBJECTS_KEY = "observation/environment_objects"
GOAL_PROGRESS_KEY = "observation/goal_progress"
RESET_KEY = "reset"
ACTIONS_KEY = "actions"
TIMING_KEY = "server_timing"
#: Version of our extensions, announced in the server metadata (absent on openpi's own servers).
PROTOCOL_KEY = "wam_protocol"
PROTOCOL_VERSION = 1
#: Default limit on one frame, both directions (bytes). Two 224 x 224 views are ~0.3 MB.
DEFAULT_MAX_FRAME_BYTES = 16 * 2**20

_ARRAY = b"__ndarray__"
_GENERIC = b"__npgeneric__"
_REFUSED_KINDS = "OVc"  # object (pickle), void / structured, complex: openpi refuses the same


class WireError(ValueError):
    """A frame that is not valid msgpack-numpy, or a value that cannot be sent."""


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in _REFUSED_KINDS:
        raise WireError(f"cannot send an array of dtype {obj.dtype} (object, void and complex are refused)")
    if isinstance(obj, np.ndarray):
        return {_ARRAY: True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {_GENERIC: True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise WireError(f"cannot send a value of type {type(obj).__name__} (msgpack types and NumPy arrays only)")


def _dtype(spec: Any) -> np.dtype:
    if not isinstance(spec, str | bytes):
        raise WireError(f"array dtype must be a string, got {type(spec).__name__}")
    try:
        dtype = np.dtype(spec.decode() if isinstance(spec, bytes) else spec)
    except (TypeError, ValueError) as e:
        raise WireError(f"unknown array dtype {spec!r}: {e}") from None
    if dtype.kind in _REFUSED_KINDS:
        raise WireError(f"refused array dtype {dtype} (object, void and complex are never decoded)")
    return dtype


def _unpack_hook(obj: dict) -> Any:
    if _ARRAY in obj:
        dtype = _dtype(obj.get(b"dtype"))
        data, shape = obj.get(b"data"), obj.get(b"shape")
        if not isinstance(data, bytes):
            raise WireError("array data must be raw bytes")
        if not isinstance(shape, list | tuple) or not all(isinstance(n, int) and n >= 0 for n in shape):
            raise WireError(f"array shape must be a list of non-negative ints, got {shape!r}")
        expected = dtype.itemsize * int(np.prod(shape, dtype=np.int64))
        if len(data) != expected:
            raise WireError(
                f"array of dtype {dtype} and shape {tuple(shape)} needs {expected} bytes, got {len(data)}"
            )
        return np.frombuffer(data, dtype=dtype).reshape(shape)
    if _GENERIC in obj:
        dtype = _dtype(obj.get(b"dtype"))
        try:
            return dtype.type(obj.get(b"data"))
        except (TypeError, ValueError, OverflowError) as e:
            raise WireError(f"bad NumPy scalar of dtype {dtype}: {e}") from None
    return obj


def packb(obj: Any) -> bytes:
    """One frame: ``obj`` (dicts, lists, str, numbers, NumPy arrays / scalars) as msgpack bytes."""
    try:
        return msgpack.packb(obj, default=_pack_default)
    except WireError:
        raise
    except (TypeError, ValueError, OverflowError) as e:
        raise WireError(f"cannot pack the message: {e}") from None


def unpackb(data: bytes) -> Any:
    """Decode one frame; :class:`WireError` names what is malformed. Arrays come back read-only."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"a frame must be binary, got {type(data).__name__}")
    try:
        return msgpack.unpackb(data, object_hook=_unpack_hook, raw=False)
    except WireError:
        raise
    except (msgpack.UnpackException, ValueError, TypeError) as e:
        raise WireError(f"not a msgpack frame ({type(e).__name__}: {e})") from None


def resize_with_pad(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """``(h, w, 3) uint8 -> (height, width, 3) uint8``: scale to fit (bilinear, aspect kept), pad with black.

    The resize openpi's LIBERO client applies (``openpi_client.image_tools.resize_with_pad``, itself
    TensorFlow's ``resize_with_pad``), so a server trained on openpi-preprocessed images sees the same.
    An image already of the target size is returned unchanged.
    """
    h, w = image.shape[:2]
    if (h, w) == (height, width):
        return image
    scale = max(w / width, h / height)
    new_h, new_w = int(h / scale), int(w / scale)
    resized = Image.fromarray(image).resize((new_w, new_h), resample=Image.BILINEAR)
    canvas = Image.new(resized.mode, (width, height), 0)
    canvas.paste(resized, ((width - new_w) // 2, (height - new_h) // 2))
    return np.asarray(canvas)


# ------------------------------------------------------------------------------ observations
class RequestError(ValueError):
    """An observation dict that does not hold what the served policy needs (the key is named)."""


def encode_observation(
    obs: Observation,
    cameras: tuple[str, ...],
    image_size: tuple[int, int] | None,
    extensions: bool = False,
    environment_state: bool = False,
    goal_progress: bool = False,
) -> dict:
    """The request dict for ``obs``: the ``cameras`` views resized to ``image_size`` (None: as rendered).

    ``extensions`` adds ``observation/step``; ``environment_state`` adds the privileged scene state and
    ``goal_progress`` the goal conjuncts' progress (a :class:`RequestError` if ``obs`` has none).
    """
    msg: dict[str, Any] = {}
    for cam in cameras:
        if cam not in obs.images:
            raise RequestError(f"the observation has no {cam!r} image; the server needs {cameras}")
        img = np.asarray(obs.images[cam])
        if image_size is not None:
            img = resize_with_pad(img, *image_size)
        msg[IMAGE_KEYS[cam]] = np.ascontiguousarray(img, dtype=np.uint8)
    msg[STATE_KEY] = np.asarray(obs.state, dtype=np.float32)
    msg[PROMPT_KEY] = str(obs.task)
    if extensions:
        msg[STEP_KEY] = int(obs.step)
    if environment_state:
        if obs.environment_state is None:
            raise RequestError(
                f"the served policy reads {ENV_STATE_KEY}, but the observation carries no environment "
                "state (the runner fills it for policies with environment_state = True)"
            )
        msg[ENV_STATE_KEY] = np.asarray(obs.environment_state, dtype=np.float32)
        msg[ENV_OBJECTS_KEY] = [str(name) for name in obs.environment_objects]
    if goal_progress:
        if obs.goal_progress is None:
            raise RequestError(
                f"the served policy reads {GOAL_PROGRESS_KEY}, but the observation carries none (the runner "
                "fills it for policies with goal_progress = True)"
            )
        msg[GOAL_PROGRESS_KEY] = np.asarray(obs.goal_progress, dtype=np.float32)
    return msg


def _array(msg: dict, key: str) -> np.ndarray:
    value = msg.get(key)
    if not isinstance(value, np.ndarray):
        got = "missing" if key not in msg else f"a {type(value).__name__}"
        raise RequestError(f"{key!r} must be an array, got {got}")
    return value


def decode_observation(
    msg: Any, cameras: tuple[str, ...], environment_state: bool = False, goal_progress: bool = False
) -> Observation:
    """The :class:`Observation` in request ``msg`` (only the ``cameras`` a policy reads are required).

    Images must be ``(H, W, 3) uint8``; the state ``(8,)`` of any real dtype (cast to float32); the prompt a
    string. ``environment_state`` requires the privileged keys, ``goal_progress`` a ``(J,)`` float array in
    [0, 1]. Without ``observation/step`` the step is 0.
    Every array of the result is a writable copy.
    """
    if not isinstance(msg, dict):
        raise RequestError(f"a request must be a map, got {type(msg).__name__}")
    images = {}
    for cam in cameras:
        img = _array(msg, IMAGE_KEYS[cam])
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise RequestError(
                f"{IMAGE_KEYS[cam]!r} must be an (H, W, 3) uint8 image, got {img.dtype} {img.shape}"
            )
        images[cam] = img.copy()  # decoded arrays view the read-only frame; policies get their own
    state = _array(msg, STATE_KEY)
    if state.shape != (STATE_DIM,) or state.dtype.kind not in "fiu":
        raise RequestError(
            f"{STATE_KEY!r} must be a ({STATE_DIM},) real array, got {state.dtype} {state.shape}"
        )
    prompt = msg.get(PROMPT_KEY)
    if not isinstance(prompt, str):
        raise RequestError(f"{PROMPT_KEY!r} must be a string, got {type(prompt).__name__}")
    step = msg.get(STEP_KEY, 0)
    if isinstance(step, np.integer):
        step = int(step)
    if not isinstance(step, int) or isinstance(step, bool):
        raise RequestError(f"{STEP_KEY!r} must be an int, got {type(step).__name__}")
    env_state, objects = None, ()
    if environment_state:
        env_state = _array(msg, ENV_STATE_KEY)
        if env_state.ndim != 2 or env_state.dtype.kind != "f":
            raise RequestError(
                f"{ENV_STATE_KEY!r} must be a (K, F) float array, got {env_state.dtype} {env_state.shape}"
            )
        names = msg.get(ENV_OBJECTS_KEY)
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise RequestError(f"{ENV_OBJECTS_KEY!r} must be a list of object names")
        if len(names) != env_state.shape[0]:
            raise RequestError(
                f"{ENV_OBJECTS_KEY!r} names {len(names)} objects but {ENV_STATE_KEY!r} has "
                f"{env_state.shape[0]} rows"
            )
        env_state, objects = env_state.astype(np.float32), tuple(names)
    progress = None
    if goal_progress:
        progress = _array(msg, GOAL_PROGRESS_KEY)
        if progress.ndim != 1 or progress.dtype.kind != "f" or not np.all((progress >= 0) & (progress <= 1)):
            raise RequestError(
                f"{GOAL_PROGRESS_KEY!r} must be a (J,) float array in [0, 1], got {progress.dtype} "
                f"{progress.shape}"
            )
        progress = progress.astype(np.float32)
    return Observation(
        images=images,
        state=state.astype(np.float32),
        task=prompt,
        step=step,
        environment_state=env_state,
        environment_objects=objects,
        goal_progress=progress,
    )
