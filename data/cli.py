"""``wam-data``: dataset tools. Subcommands register themselves.

Every module in the :mod:`data.commands` package that defines ``register(subparsers)`` becomes a
subcommand, and so does every entry point in the ``wam.data_commands`` group (a callable taking
the subparsers object), so another package (the stage-advantage labeller, for example) adds
``wam-data advantage ...`` without editing this file. ``register`` adds a parser and sets
``func=callable(args) -> int`` as its default.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from importlib.metadata import entry_points

import data.commands

ENTRY_POINT_GROUP = "wam.data_commands"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wam-data", description="Dataset tools (LeRobot v3 layout).")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(data.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"data.commands.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        ep.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
