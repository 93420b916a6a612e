"""A second process holding a folder's writer lock, for the one-writer tests."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path


def hold(folder: str | Path, what: str = "holder") -> subprocess.Popen:
    """Another process that holds ``folder``'s writer lock (as ``what``) until its stdin closes."""
    code = textwrap.dedent(f"""
        import sys
        from wam.core.writer_lock import WriterLock
        lock = WriterLock({str(folder)!r}, {what!r}).acquire()
        print("locked", flush=True)
        sys.stdin.read()
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc
