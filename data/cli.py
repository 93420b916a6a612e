"""``wam-data``: dataset tools. Subcommands register themselves.

Every module in the :mod:`data.commands` package that defines ``register(subparsers)`` becomes a
subcommand: a new command is a new module there, with no edit of this file. ``register`` adds a
parser and sets ``func=callable(args) -> int`` as its default. (Tools of other layers have CLIs of
their own, e.g. ``wam-advantage label``, so ``data`` never imports model code.)
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

import data.commands
from data.lerobot_layout import DatasetError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wam-data", description="Dataset tools (LeRobot v3 layout).")
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(data.commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"data.commands.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; input it cannot take (a bad dataset, another dataset's schema, a folder another
    process writes) is a named error with exit status 2, not a traceback."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args.func(args) or 0)
    except (DatasetError, ValueError, FileNotFoundError, FileExistsError) as e:  # FolderLocked: a ValueError
        print(f"wam-data: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
