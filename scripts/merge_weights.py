"""Thin entry point of ``wam-merge`` (model arithmetic, [Chi0]): see ``wam/merge/cli.py``."""

import sys

from wam.merge.cli import main

if __name__ == "__main__":
    sys.exit(main())
