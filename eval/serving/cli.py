"""``wam-serve``: serve a policy over openpi's websocket protocol ([openpi]).

    wam-serve --policy runs/libero/joint/checkpoint-40000             # ws://127.0.0.1:8000
    wam-serve --policy zero --port 0                                  # the OS picks the port
    wam-serve --policy CKPT --host 0.0.0.0 --port 8000 --slots 4      # reachable from other machines

It listens on the loopback address unless told otherwise (``--host 0.0.0.0`` exposes it to the
network: the user's choice). Once listening it prints one line, ``wam-serve: serving SPEC on
ws://HOST:PORT ...``, to stdout. SIGINT / SIGTERM close every connection and exit 0; a bad spec or a
port in use exits 2 with the reason.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from collections.abc import Sequence

from eval.serving import wire
from eval.serving.server import DEFAULT_PORT, PolicyServer, PortInUseError, ServeError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="wam-serve", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--policy", required=True, help="checkpoint folder, module:factory or zero (as wam-eval)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: loopback only)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="0: let the OS choose")
    p.add_argument("--slots", type=int, default=1, help="policy instances = connections served at once")
    p.add_argument(
        "--image-size",
        nargs=2,
        type=int,
        default=None,
        metavar=("H", "W"),
        help="per-camera size clients send (default: the policy's image_size, else 128 128)",
    )
    p.add_argument(
        "--max-frame-mb",
        type=float,
        default=wire.DEFAULT_MAX_FRAME_BYTES / 2**20,
        help="refuse larger frames (MiB)",
    )
    p.add_argument(
        "--slot-wait",
        type=float,
        default=10.0,
        help="seconds a connection waits for a free slot before it is refused",
    )
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


async def _serve(server: PolicyServer) -> None:
    loop = asyncio.get_running_loop()
    stop = loop.create_future()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, lambda: stop.done() or stop.set_result(None))

    def ready(s: PolicyServer) -> None:
        print(f"wam-serve: serving {s.spec} on {s.url} (GET /healthz; {len(s.policies)} slot(s))", flush=True)

    await server.serve(stop, on_ready=ready)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
    try:
        server = PolicyServer(
            args.policy,
            host=args.host,
            port=args.port,
            slots=args.slots,
            image_size=tuple(args.image_size) if args.image_size else None,
            max_frame_bytes=int(args.max_frame_mb * 2**20),
            slot_wait_s=args.slot_wait,
        )
        asyncio.run(_serve(server))
    except (ServeError, ValueError, FileNotFoundError, PortInUseError) as e:
        print(f"wam-serve: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
