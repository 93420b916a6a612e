"""Atomic file and folder writes: the one home every writer of the project uses.

A reader never sees a torn file: :func:`atomic_write` writes into a temporary file in the target's own
folder (same filesystem, so the final ``os.replace`` is atomic), flushes and fsyncs it, gives it the
permissions of a normally created file (``0o666`` minus the process umask; ``tempfile.mkstemp`` alone
would leave ``0o600``, which other users of a shared dataset or run folder cannot read), renames it over
the target and fsyncs the folder. On any error the temporary file is removed and the target is left as it
was. :func:`publish_dir` does the same for a finished folder (checkpoints, merged models).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_umask()  # what open(path, "w") would give a new file


def atomic_write(path: str | Path, content: bytes | str | Callable[[Path], None]) -> Path:
    """Replace ``path`` atomically with ``content``.

    content: the bytes or text (UTF-8) to write, or a callable ``write(tmp_path)`` that writes the file
    itself (e.g. ``safetensors.save_file``, ``np.savez``, ``pyarrow.parquet.write_table``). The parent
    folder must exist. Returns ``path``.
    """
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    tmp = Path(tmp_name)
    try:
        if callable(content):
            os.close(fd)
            content(tmp)
        else:
            data = content.encode("utf-8") if isinstance(content, str) else bytes(content)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def write_json_atomic(path: str | Path, obj: object, indent: int | None = 2) -> Path:
    """Write ``obj`` as JSON to ``path`` through :func:`atomic_write`."""
    return atomic_write(path, json.dumps(obj, indent=indent) + "\n")


def publish_dir(tmp: str | Path, final: str | Path) -> None:
    """Move the finished folder ``tmp`` to ``final`` atomically, replacing an older folder of that name.

    ``tmp`` must be a sibling of ``final`` (same filesystem). Between the two renames a reader sees either
    the old folder (as ``.NAME.old``) or the new one, never a half-written one.
    """
    tmp, final = Path(tmp), Path(final)
    old = None
    if final.exists():
        old = final.with_name(f".{final.name}.old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(final, old)
    os.replace(tmp, final)
    fsync_dir(final.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def fsync_dir(path: str | Path) -> None:
    """Flush a folder's entries (a rename is durable only once its folder is synced); best effort."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
