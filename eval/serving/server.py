"""``PolicyServer``: any policy the runner accepts, served over openpi's websocket protocol ([openpi]).

Per connection (openpi's ``WebsocketPolicyServer``, plus the extensions of :mod:`eval.serving.wire`):

1. the server takes a free *slot* (one policy instance; ``slots`` are built at start-up, so a bad
   ``--policy`` fails before anything listens) and sends its metadata (:meth:`PolicyServer.metadata`);
   with every slot held by other connections it waits ``slot_wait_s``, then sends a text frame saying
   so and closes (code 1013, try again later);
2. each binary frame is a request: an observation (the reply holds ``actions`` and ``server_timing``
   with ``infer_ms`` and, from the second request on, ``prev_total_ms``: the previous request's time
   from receipt to reply sent) or a ``reset`` message. The slot's policy is reset on a ``reset``
   message and whenever an observation's ``prompt`` differs from the previous one on this connection
   (so the first observation of a connection resets it): openpi's client never sends ``reset``, and a
   client that runs two episodes of one task on one connection without it keeps the policy's episode
   state (our client always resets). A request without ``observation/step`` (openpi's client sends
   none) is given the step that follows the previous chunk executed whole, 0 after a reset;
3. a request the server cannot serve -- malformed msgpack, a text frame, a missing or mis-shaped key
   (:class:`~eval.serving.wire.RequestError`), or the policy raising -- is answered with a text frame
   (the error, with the traceback for policy errors) and the connection is closed (1008 for a bad
   request, 1011 as openpi for a failure inside the policy), the openpi convention. Other connections
   are not affected, and the slot is returned once its running call ends.

Frames larger than ``max_frame_bytes`` are refused by the websocket layer (close code 1009), and
``GET /healthz`` answers ``200 OK``. ``policy.reset`` / ``policy.infer`` run in a worker thread, so the
server keeps answering health checks, pings and other connections while a slot computes; each slot is
used by one connection at a time. A policy with ``new_session()`` (the world-action model's
``WAMPolicy``) gives the extra slots sessions over its own weights, so N slots hold one model (their
calls may then run concurrently on it); any other policy is loaded once per slot. The reply's ``actions``
are the policy's chunk cast to float32, unchecked: the client validates shape and range, as the runner
does in-process.
"""

from __future__ import annotations

import asyncio
import errno
import http
import logging
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from websockets.asyncio.server import Request, Response, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.frames import CloseCode

from eval.serving import wire
from wam.core.policy_interface import ACTION_DIM, CAMERAS, STATE_DIM

log = logging.getLogger("wam.serve")

DEFAULT_PORT = 8000  # openpi's default
DEFAULT_IMAGE_SIZE = (128, 128)  # the runner's default render size (eval.runner.DEFAULT_IMAGE_SIZE)


class PortInUseError(OSError):
    """The address the server should listen on is taken."""


class ServeError(ValueError):
    """A policy that cannot be served (named), found before the server listens."""


@dataclass
class _Session:
    """Per-connection state: the slot's policy, the last prompt it was reset for, the last request time."""

    policy: object
    prompt: str | None = None
    prev_total_s: float | None = None
    next_step: int = 0  # the control step of a request without ``observation/step`` (see _observe)


def _health_check(connection: ServerConnection, request: Request) -> Response | None:
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


def _load_policies(spec: str, slots: int) -> list:
    """``slots`` policies for ``spec``: the first loaded, the others its ``new_session()`` (weights
    shared) when it has one, else loaded again."""
    from eval.policy_specs import load_policy

    first = load_policy(spec)
    if hasattr(first, "attach"):
        raise ServeError(
            f"policy {spec!r} reads the live simulator (it has attach()), so it cannot be served: "
            "it must run in the process that steps the environment"
        )
    spawn = getattr(first, "new_session", None)
    return [first] + [spawn() if callable(spawn) else load_policy(spec) for _ in range(slots - 1)]


class PolicyServer:
    """Serve ``spec`` (any ``--policy`` spec of :mod:`eval.policy_specs`) on ``ws://host:port``.

    Args:
        spec: the policy spec; ``slots`` instances are built now (a bad spec raises here).
        host, port: where to listen; ``port=0`` lets the OS choose (see :attr:`port` once running).
        slots: policy instances, i.e. connections served at the same time.
        image_size: ``(h, w)`` per camera announced to clients (default: the policy's ``image_size``,
            else the runner's default 128 x 128).
        max_frame_bytes: larger incoming frames are refused (the client is told the same limit).
        slot_wait_s: how long a new connection waits for a free slot before it is refused.
        make_policies: ``(spec, slots) -> [policy, ...]``
            (tests; default :func:`eval.policy_specs.load_policy`).
    """

    def __init__(
        self,
        spec: str,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        slots: int = 1,
        image_size: tuple[int, int] | None = None,
        max_frame_bytes: int = wire.DEFAULT_MAX_FRAME_BYTES,
        slot_wait_s: float = 10.0,
        make_policies: Callable[[str, int], list] = _load_policies,
    ):
        if slots < 1:
            raise ServeError(f"slots must be >= 1, got {slots}")
        if max_frame_bytes < 1024:
            raise ServeError(f"max_frame_bytes must be >= 1024, got {max_frame_bytes}")
        if image_size is not None and (len(image_size) != 2 or min(image_size) < 1):
            raise ServeError(f"image_size must be (height, width) with positive ints, got {image_size!r}")
        self.spec, self.host, self.port = spec, host, port
        self.max_frame_bytes, self.slot_wait_s = int(max_frame_bytes), float(slot_wait_s)
        self.policies = make_policies(spec, slots)
        first = self.policies[0]
        self.cameras = tuple(getattr(first, "cameras", CAMERAS))
        self.environment_state = bool(getattr(first, "environment_state", False))
        self.goal_progress = bool(getattr(first, "goal_progress", False))
        size = image_size or tuple(getattr(first, "image_size", DEFAULT_IMAGE_SIZE))
        self.image_size = (int(size[0]), int(size[1]))
        from eval.policy_specs import default_execution, policy_identity, trained_tasks, training_scenes

        self.identity = policy_identity(spec)  # what a client keys its runs on (weights, not the address)
        scenes = training_scenes(spec)
        self.provenance = scenes[0] if scenes is not None else None  # what the client's guard checks
        self.execution = default_execution(spec)
        trained = trained_tasks(spec) if not spec.startswith(("ws://", "wss://")) else None
        self.tasks = [list(t) for t in trained] if trained else None  # what a checkpoint was trained on
        self._free: asyncio.Queue | None = None

    def metadata(self) -> dict:
        """What a client receives on connect (openpi: any dict; ours announces the protocol and shapes)."""
        first = self.policies[0]
        horizon = getattr(first, "horizon", None)
        return {
            "server": "wam-serve",
            wire.PROTOCOL_KEY: wire.PROTOCOL_VERSION,
            "policy": self.spec,
            "policy_identity": self.identity,
            "action_dim": int(getattr(first, "action_dim", ACTION_DIM)),
            "action_horizon": int(horizon) if horizon is not None else None,
            "state_dim": STATE_DIM,
            "cameras": list(self.cameras),
            "image_keys": {cam: wire.IMAGE_KEYS[cam] for cam in self.cameras},
            "image_size": list(self.image_size),
            "environment_state": self.environment_state,
            "goal_progress": self.goal_progress,
            "requires_whole_chunks": bool(getattr(first, "requires_whole_chunks", False)),
            "slots": len(self.policies),
            "max_frame_bytes": self.max_frame_bytes,
            "tasks": self.tasks,
            "provenance": self.provenance,
            "execution": self.execution,
        }

    # ------------------------------------------------------------------ connections
    async def _handler(self, ws: ServerConnection) -> None:
        assert self._free is not None
        try:
            policy = await asyncio.wait_for(self._free.get(), timeout=self.slot_wait_s)
        except asyncio.TimeoutError:  # the builtin TimeoutError from Python 3.11 on
            n = len(self.policies)
            await self._refuse(
                ws,
                f"wam-serve is busy: its {n} policy slot(s) are all in use by other connections "
                f"(waited {self.slot_wait_s:.0f} s); start it with --slots greater than {n} to serve more "
                "clients at once",
                CloseCode.TRY_AGAIN_LATER,
            )
            return
        session = _Session(policy)
        log.info("connection from %s opened", ws.remote_address)
        try:
            await ws.send(wire.packb(self.metadata()))
            while True:
                try:
                    raw = await ws.recv()
                except ConnectionClosed:
                    break
                start = time.monotonic()
                try:
                    reply = await self._respond(session, raw)
                    frame = wire.packb(reply)
                except (wire.WireError, wire.RequestError) as e:
                    await self._refuse(ws, f"bad request: {e}", CloseCode.POLICY_VIOLATION)
                    break
                except Exception:
                    await self._refuse(
                        ws,
                        f"policy {self.spec!r} failed:\n{traceback.format_exc()}",
                        CloseCode.INTERNAL_ERROR,
                    )
                    break
                try:
                    await ws.send(frame)
                except ConnectionClosed:
                    break
                session.prev_total_s = time.monotonic() - start
        except ConnectionClosed:
            pass
        finally:
            log.info("connection from %s closed", ws.remote_address)
            self._free.put_nowait(policy)

    async def _refuse(self, ws: ServerConnection, text: str, code: CloseCode) -> None:
        log.warning("%s: %s", ws.remote_address, text.splitlines()[0])
        try:
            await ws.send(text)
            await ws.close(code=code, reason=text.splitlines()[0][:120])
        except ConnectionClosed:
            pass

    async def _respond(self, session: _Session, raw) -> dict:
        if isinstance(raw, str):
            raise wire.RequestError("expected a binary msgpack frame, got a text frame")
        msg = wire.unpackb(raw)
        if isinstance(msg, dict) and msg.get(wire.RESET_KEY):
            prompt = msg.get(wire.PROMPT_KEY)
            if not isinstance(prompt, str):
                raise wire.RequestError(f"a reset message needs a string {wire.PROMPT_KEY!r}")
            t0 = time.monotonic()
            await asyncio.to_thread(session.policy.reset, prompt)
            session.prompt, session.next_step = prompt, 0
            return {wire.RESET_KEY: True, wire.TIMING_KEY: {"reset_ms": (time.monotonic() - t0) * 1e3}}
        obs = wire.decode_observation(msg, self.cameras, self.environment_state, self.goal_progress)
        if obs.task != session.prompt:
            await asyncio.to_thread(session.policy.reset, obs.task)
            session.prompt = obs.task
            session.next_step = 0
        if wire.STEP_KEY not in msg:
            # openpi's client sends no step: take each chunk as executed whole, so the steps a policy with
            # episode state sees (the world-action model's context cache) increase by the chunk length
            obs = replace(obs, step=session.next_step)
        actions, infer_s = await asyncio.to_thread(_timed_infer, session.policy, obs)
        session.next_step = obs.step + len(actions)
        timing = {"infer_ms": infer_s * 1e3}
        if session.prev_total_s is not None:
            timing["prev_total_ms"] = session.prev_total_s * 1e3
        return {wire.ACTIONS_KEY: actions, wire.TIMING_KEY: timing}

    # ------------------------------------------------------------------ lifetime
    async def serve(
        self, stop: asyncio.Future, on_ready: Callable[[PolicyServer], None] | None = None
    ) -> None:
        """Listen until ``stop`` is done; ``on_ready(self)`` runs once listening (:attr:`port` set)."""
        self._free = asyncio.Queue()
        for policy in self.policies:
            self._free.put_nowait(policy)
        try:
            server = await serve(
                self._handler,
                self.host,
                self.port,
                compression=None,
                max_size=self.max_frame_bytes,
                process_request=_health_check,
            )
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise PortInUseError(
                    e.errno, f"{self.host}:{self.port} is already in use; choose another --port"
                ) from None
            raise
        async with server:
            self.port = server.sockets[0].getsockname()[1]
            if on_ready is not None:
                on_ready(self)
            await stop

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"


def _timed_infer(policy, obs) -> tuple[np.ndarray, float]:
    t0 = time.monotonic()
    out = policy.infer(obs)
    elapsed = time.monotonic() - t0
    return np.asarray(out, dtype=np.float32), elapsed


class ServerThread:
    """A :class:`PolicyServer` on its own event loop in a daemon thread (tests, benchmarks, notebooks).

    ``with ServerThread(PolicyServer("zero", port=0)) as srv: RemotePolicy(srv.url)``. Start-up errors
    (port in use) are raised by ``start``; ``stop`` closes every connection and waits for the thread.
    """

    def __init__(self, server: PolicyServer, start_timeout_s: float = 30.0):
        self.server = server
        self._timeout = start_timeout_s
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Future | None = None
        self._thread = threading.Thread(target=self._run, name="wam-serve", daemon=True)

    def _run(self) -> None:
        async def main():
            self._loop = asyncio.get_running_loop()
            self._stop = self._loop.create_future()
            await self.server.serve(self._stop, on_ready=lambda _: self._ready.set())

        try:
            asyncio.run(main())
        except BaseException as e:  # reported by start()
            self._error = e
            self._ready.set()

    def start(self) -> ServerThread:
        self._thread.start()
        if not self._ready.wait(self._timeout):
            raise TimeoutError(f"the policy server did not start within {self._timeout:.0f} s")
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(lambda: self._stop.done() or self._stop.set_result(None))
        self._thread.join(timeout=self._timeout)

    @property
    def url(self) -> str:
        return self.server.url

    @property
    def port(self) -> int:
        return self.server.port

    def __enter__(self) -> ServerThread:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
