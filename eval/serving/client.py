"""``RemotePolicy``: a policy served over openpi's websocket protocol (``wam-eval --policy ws://HOST:PORT``).

The spec is a URL, ``ws://HOST:PORT[/PATH][?connect_timeout=S&request_timeout=S]`` (``wss://`` for TLS),
so each runner worker builds its own client from a plain string. The server may be ``wam-serve`` or any
openpi policy server ([openpi]):

* **Metadata** (read on connect, checked by :func:`check_metadata` before any episode runs): a server
  that declares ``action_dim`` other than 7, ``state_dim`` other than 8, an ``action_horizon`` below 1,
  unknown ``cameras`` or a bad ``image_size`` is refused with :class:`ServerMetadataError`.
  ``wam-serve`` announces ``wam_protocol``, its ``cameras``, ``image_size``, ``action_horizon`` and
  whether its policy reads the privileged ``environment_state``; the client takes them on as its own
  ``cameras`` / ``image_size`` / ``horizon`` / ``environment_state`` / ``requires_whole_chunks``
  attributes, so the runner renders what the server needs. An openpi server's metadata declares none of
  these: the client then renders both cameras at 256 x 256 and sends them at 224 x 224, the set-up of
  openpi's LIBERO example.
* **Images** are resized on the client (:func:`~eval.serving.wire.resize_with_pad`) to the size the
  server asks for, whatever the runner rendered (``--image-size``).
* **Episodes**: ``reset(task)`` (re)connects if needed and, on ``wam-serve``, sends a ``reset`` message;
  on an openpi server (stateless per request) it only checks the connection with a ping.
* **Timing**: ``infer`` blocks for the whole round trip, so a runner that times each ``infer`` call
  ([LIBERO-LQ]'s ``--latency measured``) sees the real network latency. After each call
  :attr:`RemotePolicy.last_timing` holds ``{"infer_ms": server-side policy time or None,
  "roundtrip_ms": the whole call on the client (resize, pack, send, wait, unpack)}``, and
  :meth:`RemotePolicy.take_timing` returns (and forgets) every call since the last episode reset.
* **Faults** raise a :class:`RemotePolicyError` subclass naming the server and what happened: the server
  unreachable within ``connect_timeout`` (:class:`ServerUnreachable`), the connection lost or closed
  mid-request (:class:`ServerConnectionLost`, with the close code: 1009 = a frame over the size limit),
  no reply within ``request_timeout`` (:class:`ServerTimeout`), an error text frame from the server
  (:class:`ServerError`), an undecodable frame (:class:`MalformedReply`) or a reply without ``(H, 7)``
  ``actions`` (:class:`BadReply`). The connection is then dropped; the next ``reset`` reconnects, so
  the runner records the failed episode with the error and carries on with the next one.

A remote policy exposes no velocity function: real-time chunking cannot guide it.
"""

from __future__ import annotations

import contextlib
import time
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
from websockets.sync.client import ClientConnection, connect

from eval.serving import wire
from wam.core.policy_interface import ACTION_DIM, CAMERAS, STATE_DIM, Observation

DEFAULT_CONNECT_TIMEOUT_S = 30.0
DEFAULT_REQUEST_TIMEOUT_S = 300.0
#: openpi's LIBERO example: render at 256 x 256, send 224 x 224 (used when the metadata says nothing).
OPENPI_RENDER_SIZE = (256, 256)
OPENPI_IMAGE_SIZE = (224, 224)
_RETRY_S = 0.2
#: Metadata that may change when a server restarts without it serving another policy.
_SERVER_SETTINGS = ("slots", "max_frame_bytes")


class RemotePolicyError(RuntimeError):
    """A remote policy call failed; the message names the server."""


class ServerUnreachable(RemotePolicyError, ConnectionError):
    """No websocket connection within the bounded wait."""


class ServerConnectionLost(RemotePolicyError):
    """The connection closed or dropped while a request was outstanding."""


class ServerTimeout(RemotePolicyError):
    """No reply within ``request_timeout``."""


class ServerError(RemotePolicyError):
    """The server answered with an error text frame (openpi's convention), then closed."""


class MalformedReply(RemotePolicyError):
    """A reply frame that is not msgpack-numpy, or not a map."""


class BadReply(RemotePolicyError):
    """A reply without ``actions`` of shape ``(H, 7)`` (or not of the declared horizon)."""


class ServerMetadataError(ValueError):
    """Server metadata this runner cannot work with (wrong action / state dimension, bad sizes)."""


def is_remote_spec(spec: str) -> bool:
    return str(spec).startswith(("ws://", "wss://"))


def parse_url(spec: str) -> tuple[str, dict[str, float]]:
    """``ws://...?connect_timeout=S&request_timeout=S`` -> ``(URL without our options, options)``."""
    parts = urlsplit(spec)
    if parts.scheme not in ("ws", "wss") or not parts.hostname:
        raise ValueError(f"policy {spec!r}: a remote policy is ws://HOST:PORT (or wss://)")
    try:
        parts.port  # noqa: B018 -- raises on a malformed port
    except ValueError as e:
        raise ValueError(f"policy {spec!r}: bad port ({e})") from None
    options: dict[str, float] = {}
    rest = []
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key in ("connect_timeout", "request_timeout"):
            try:
                options[key] = float(value)
            except ValueError:
                raise ValueError(f"policy {spec!r}: {key} must be seconds, got {value!r}") from None
            if not options[key] > 0:
                raise ValueError(f"policy {spec!r}: {key} must be > 0, got {value}")
        else:
            rest.append((key, value))
    url = urlunsplit((parts.scheme, parts.netloc, parts.path, urlencode(rest), ""))
    return url, options


def _size(value, what: str, url: str) -> tuple[int, int]:
    ok = isinstance(value, list | tuple) and len(value) == 2
    if not ok or not all(isinstance(v, int) and v > 0 for v in value):
        raise ServerMetadataError(f"server {url}: metadata {what} must be [height, width], got {value!r}")
    return int(value[0]), int(value[1])


def check_metadata(meta, url: str) -> dict:
    """Validate server metadata against what the runner can execute; returns it. Absent keys pass."""
    if not isinstance(meta, dict):
        raise ServerMetadataError(f"server {url}: metadata must be a map, got {type(meta).__name__}")
    dim = meta.get("action_dim")
    if dim is not None and dim != ACTION_DIM:
        raise ServerMetadataError(
            f"server {url} declares action_dim {dim!r}; the LIBERO runner executes {ACTION_DIM}-D actions "
            "(3 position deltas, 3 rotation deltas, 1 gripper)"
        )
    sdim = meta.get("state_dim")
    if sdim is not None and sdim != STATE_DIM:
        raise ServerMetadataError(
            f"server {url} declares state_dim {sdim!r}; the LIBERO runner sends the {STATE_DIM}-D state"
        )
    horizon = meta.get("action_horizon")
    if horizon is not None and (not isinstance(horizon, int) or isinstance(horizon, bool) or horizon < 1):
        raise ServerMetadataError(
            f"server {url} declares action_horizon {horizon!r}; the runner needs chunks of >= 1 action"
        )
    cams = meta.get("cameras")
    if cams is not None and (not isinstance(cams, list | tuple) or not set(cams) <= set(CAMERAS)):
        raise ServerMetadataError(f"server {url} declares cameras {cams!r}; known: {list(CAMERAS)}")
    if meta.get("image_size") is not None:
        _size(meta["image_size"], "image_size", url)
    tasks = meta.get("tasks")
    if tasks is not None and not (
        isinstance(tasks, list)
        and all(isinstance(t, list | tuple) and len(t) >= 2 and isinstance(t[1], int) for t in tasks)
    ):
        raise ServerMetadataError(f"server {url}: metadata tasks must be [[suite, task_id, ...], ...]")
    return meta


class RemotePolicy:
    """A :class:`wam.core.policy_interface.Policy` whose ``infer`` is a request to a policy server (module
    docstring)."""

    def __init__(
        self,
        spec: str,
        connect_timeout: float | None = None,
        request_timeout: float | None = None,
    ):
        self.url, options = parse_url(spec)
        self.connect_timeout = float(
            connect_timeout or options.get("connect_timeout", DEFAULT_CONNECT_TIMEOUT_S)
        )
        self.request_timeout = float(
            request_timeout or options.get("request_timeout", DEFAULT_REQUEST_TIMEOUT_S)
        )
        self._ws: ClientConnection | None = None
        self.metadata: dict = {}
        self._connect()
        meta = self.metadata
        self.extensions = wire.PROTOCOL_KEY in meta
        cams = meta.get("cameras")
        self.cameras: tuple[str, ...] = tuple(cams) if cams is not None else CAMERAS
        if meta.get("image_size") is not None:
            self.send_size: tuple[int, int] = _size(meta["image_size"], "image_size", self.url)
            self.image_size: tuple[int, int] = self.send_size  # render what is sent: no resize
        else:
            self.send_size, self.image_size = OPENPI_IMAGE_SIZE, OPENPI_RENDER_SIZE
        self.environment_state = bool(meta.get("environment_state", False))
        self.goal_progress = bool(meta.get("goal_progress", False))  # the runner then fills it
        if meta.get("action_horizon") is not None:
            self.horizon = int(meta["action_horizon"])
        if meta.get("requires_whole_chunks"):
            self.requires_whole_chunks = True
        self.last_timing: dict | None = None
        self._calls: list[tuple[float | None, float]] = []

    # ------------------------------------------------------------------ connection
    def _connect(self) -> None:
        """Open the connection and read the metadata, retrying refused connections until the deadline."""
        deadline = time.monotonic() + self.connect_timeout
        last: Exception | None = None
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ServerUnreachable(
                    f"no policy server at {self.url} within {self.connect_timeout:g} s ({last})"
                )
            try:
                ws = connect(
                    self.url,
                    open_timeout=left,
                    compression=None,
                    max_size=wire.DEFAULT_MAX_FRAME_BYTES,  # replies and metadata are small
                    ping_interval=None,  # a server busy in a long infer may not answer pings
                    close_timeout=2,
                    proxy=None,  # never route to the server through a proxy
                    legacy=True,  # a plain connection object (this client reconnects itself)
                )
            except (OSError, TimeoutError, InvalidHandshake) as e:
                last = e
                time.sleep(min(_RETRY_S, max(0.0, deadline - time.monotonic())))
                continue
            except InvalidURI as e:
                raise ValueError(f"policy {self.url!r}: {e}") from None
            break
        try:
            raw = ws.recv(timeout=max(1.0, deadline - time.monotonic()))
        except TimeoutError:
            ws.close()
            raise ServerUnreachable(f"server {self.url} accepted but sent no metadata in time") from None
        except ConnectionClosed as e:
            raise ServerUnreachable(
                f"server {self.url} closed the connection before its metadata ({_closed(e)})"
            ) from None
        if isinstance(raw, str):
            ws.close()
            raise ServerError(f"server {self.url} refused the connection: {raw}")
        try:
            meta = check_metadata(wire.unpackb(raw), self.url)
        except wire.WireError as e:
            ws.close()
            raise MalformedReply(f"server {self.url}: malformed metadata frame: {e}") from None
        except ServerMetadataError:
            ws.close()
            raise
        changed = sorted(
            k
            for k in set(meta) | set(self.metadata)
            if k not in _SERVER_SETTINGS and meta.get(k) != self.metadata.get(k)
        )
        if self.metadata and changed:
            ws.close()
            raise ServerMetadataError(
                f"server {self.url} came back with different metadata ({', '.join(changed)} changed): "
                "it serves another policy now"
            )
        self.metadata, self._ws = meta, ws
        self.max_frame_bytes = int(meta.get("max_frame_bytes") or wire.DEFAULT_MAX_FRAME_BYTES)

    def _drop(self) -> None:
        if self._ws is not None:
            with contextlib.suppress(Exception):  # closing a broken connection may raise anything
                self._ws.close()
        self._ws = None

    def _request(self, frame: bytes) -> dict:
        """Send one packed request and return the decoded reply map (connecting first if needed)."""
        if self._ws is None:
            self._connect()
        ws = self._ws
        try:
            ws.send(frame)
            raw = ws.recv(timeout=self.request_timeout)
        except TimeoutError:
            self._drop()
            raise ServerTimeout(
                f"server {self.url} sent no reply within {self.request_timeout:g} s"
            ) from None
        except ConnectionClosed as e:
            self._drop()
            raise ServerConnectionLost(f"connection to {self.url} lost mid-request ({_closed(e)})") from None
        if isinstance(raw, str):  # openpi: an error goes back as a text frame, then the server closes
            self._drop()
            raise ServerError(f"server {self.url} failed: {raw}")
        try:
            reply = wire.unpackb(raw)
        except wire.WireError as e:
            self._drop()
            raise MalformedReply(f"server {self.url} sent a malformed frame: {e}") from None
        if not isinstance(reply, dict):
            self._drop()
            raise MalformedReply(f"server {self.url} replied with a {type(reply).__name__}, not a map")
        return reply

    # ------------------------------------------------------------------ Policy
    def reset(self, task: str) -> None:
        """Start an episode of ``task``: reconnect if the last one broke, reset the server's policy."""
        self._calls = []
        self.last_timing = None
        if self._ws is None:
            self._connect()
        if self.extensions:
            frame = wire.packb({wire.RESET_KEY: True, wire.PROMPT_KEY: str(task)})
            try:
                reply = self._request(frame)
            except ServerConnectionLost:  # the connection died between episodes: once more, afresh
                reply = self._request(frame)
            if not reply.get(wire.RESET_KEY):
                self._drop()
                raise BadReply(
                    f"server {self.url} did not acknowledge the reset (reply keys {sorted(reply)})"
                )
            return
        # An openpi server keeps no episode state: only make sure the connection is still alive.
        try:
            alive = self._ws.ping().wait(self.request_timeout)
        except ConnectionClosed:
            alive = False
        if not alive:
            self._drop()
            self._connect()

    def infer(self, obs: Observation) -> np.ndarray:
        """``(H, 7) float32`` from the server for ``obs`` (blocks for the whole round trip)."""
        t0 = time.perf_counter()
        try:
            msg = wire.encode_observation(
                obs, self.cameras, self.send_size, self.extensions, self.environment_state, self.goal_progress
            )
        except wire.RequestError as e:
            raise RemotePolicyError(f"cannot query {self.url}: {e}") from None
        frame = wire.packb(msg)
        if len(frame) > self.max_frame_bytes:
            raise RemotePolicyError(
                f"cannot query {self.url}: the observation frame has {len(frame)} bytes, over the server's "
                f"limit of {self.max_frame_bytes} (send smaller images or raise wam-serve --max-frame-mb)"
            )
        reply = self._request(frame)
        actions = reply.get(wire.ACTIONS_KEY)
        if not isinstance(actions, np.ndarray):
            self._drop()
            raise BadReply(f"server {self.url} replied without an 'actions' array (keys: {sorted(reply)})")
        if actions.ndim != 2 or actions.shape[0] < 1 or actions.shape[1] != ACTION_DIM:
            self._drop()
            raise BadReply(
                f"server {self.url} replied with actions of shape {actions.shape}; expected (H, {ACTION_DIM})"
            )
        horizon = getattr(self, "horizon", None)
        if horizon is not None and actions.shape[0] != horizon:
            self._drop()
            raise BadReply(
                f"server {self.url} declared action_horizon {horizon} but replied with "
                f"{actions.shape[0]} actions"
            )
        timing = reply.get(wire.TIMING_KEY)
        infer_ms = timing.get("infer_ms") if isinstance(timing, dict) else None
        roundtrip_ms = (time.perf_counter() - t0) * 1e3
        self.last_timing = {
            "infer_ms": float(infer_ms) if isinstance(infer_ms, int | float) else None,
            "roundtrip_ms": roundtrip_ms,
        }
        self._calls.append((self.last_timing["infer_ms"], roundtrip_ms))
        return np.array(actions, dtype=np.float32)

    def take_timing(self) -> dict:
        """Every call since the last ``reset``: ``{"infer_ms": [...], "roundtrip_ms": [...]}`` (ms).

        ``infer_ms`` holds None for a server that reports no ``server_timing``. Clears the record.
        """
        calls, self._calls = self._calls, []
        return {"infer_ms": [c[0] for c in calls], "roundtrip_ms": [c[1] for c in calls]}

    def close(self) -> None:
        self._drop()

    def __del__(self):
        with contextlib.suppress(Exception):
            self._drop()


def _closed(e: ConnectionClosed) -> str:
    frame = e.rcvd or e.sent
    if frame is None:
        return "no close frame: the connection dropped"
    reason = f": {frame.reason}" if frame.reason else ""
    return f"close code {int(frame.code)}{reason}"


def fetch_metadata(spec: str, connect_timeout: float | None = None) -> dict:
    """Connect to ``spec``, read and check its metadata, disconnect (the runner's up-front check)."""
    policy = RemotePolicy(spec, connect_timeout=connect_timeout)
    try:
        return policy.metadata
    finally:
        policy.close()
