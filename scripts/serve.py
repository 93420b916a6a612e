"""Serve a policy over openpi's websocket protocol: the thin entry point of ``wam-serve``.

See ``eval/serving/cli.py``; e.g. ``python scripts/serve.py --policy CHECKPOINT --port 8000``.
"""

import sys

from eval.serving.cli import main

if __name__ == "__main__":
    sys.exit(main())
