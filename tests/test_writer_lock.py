"""wam.core.writer_lock: one writer per folder, the holder named, released when its holder dies."""

from __future__ import annotations

import json
import signal

import pytest
from _lock_helpers import hold

from wam.core.writer_lock import LOCK_NAME, FolderLocked, WriterLock


def test_a_second_process_is_refused_naming_the_holder_until_it_ends(tmp_path):
    folder = tmp_path / "run"
    proc = hold(folder, "wam-eval")
    with pytest.raises(FolderLocked, match=rf"{folder} is being written by another process \(wam-eval, pid "
                                           rf"{proc.pid} on .*since 20"):
        WriterLock(folder, "me").acquire()
    proc.send_signal(signal.SIGKILL)  # however the holder ends, the lock goes with it
    proc.wait()
    with WriterLock(folder, "me") as lock:
        holder = json.loads((folder / LOCK_NAME).read_text())
        assert holder["what"] == "me" and lock.path == folder / LOCK_NAME
    with WriterLock(folder, "me again"):  # released on exit: the next writer may come
        pass


def test_the_folder_is_created_unless_asked_not_to(tmp_path):
    with WriterLock(tmp_path / "new" / "run", "w"):
        assert (tmp_path / "new" / "run").is_dir()
    with pytest.raises(FileNotFoundError, match="no such folder"):
        WriterLock(tmp_path / "absent", "w", create=False).acquire()
