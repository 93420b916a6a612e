"""Evaluate a policy on LIBERO: the thin entry point of ``wam-eval`` (see ``eval/cli.py``).

Named ``evaluate.py``, not ``eval.py``: a ``scripts/eval.py`` would shadow the ``eval`` package for
every script run from this folder (``python scripts/demo.py`` puts ``scripts/`` first on sys.path).
"""

import sys

from eval.cli import main

if __name__ == "__main__":
    sys.exit(main())
