"""Streaming safetensors writer and the atomic output folder.

``safetensors.torch.save_file`` needs every tensor in memory at once; a merge produces tensors one
at a time, so :class:`StreamingSafetensorsWriter` writes the header first (offsets follow from the
known names, dtypes and shapes) and then each tensor's bytes as it arrives: memory stays at one
tensor. The files are the standard format (8-byte little-endian header length, JSON header padded
with spaces to a multiple of 8, then the tensors back to back) and load with ``safe_open``.

:func:`staged_folder` builds the output in a hidden sibling folder and renames it into place only
when everything is written, so a crash never leaves a half-written checkpoint under the final name,
and an existing folder is replaced only when ``overwrite`` is set.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

import torch

from wam.core.fileio import publish_dir
from wam.merge.candidates import TensorInfo, dtype_tag


class StreamingSafetensorsWriter:
    """Write ``infos`` (in this order) to ``path``; call :meth:`write` once per tensor, in order."""

    def __init__(self, path: str | Path, infos: Sequence[TensorInfo], metadata: dict[str, str] | None = None):
        self.path = Path(path)
        self.infos = list(infos)
        header: dict[str, object] = {"__metadata__": dict(metadata)} if metadata else {}
        offset = 0
        for info in self.infos:
            header[info.name] = {"dtype": info.dtype, "shape": list(info.shape),
                                 "data_offsets": [offset, offset + info.nbytes]}
            offset += info.nbytes
        raw = json.dumps(header, separators=(",", ":")).encode()
        raw += b" " * (-(8 + len(raw)) % 8)
        self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._file.write(struct.pack("<Q", len(raw)) + raw)
        self._next = 0

    def write(self, name: str, tensor: torch.Tensor) -> None:
        """Append ``tensor``; it must be the next tensor of the header, with its dtype and shape."""
        info = self.infos[self._next]
        if name != info.name or tuple(tensor.shape) != info.shape or dtype_tag(tensor.dtype) != info.dtype:
            raise ValueError(
                f"{self.path}: expected tensor {info.name!r} {list(info.shape)} {info.dtype}, got "
                f"{name!r} {list(tensor.shape)} {dtype_tag(tensor.dtype)}"
            )
        data = tensor.detach().to("cpu").contiguous().reshape(-1).view(torch.uint8).numpy()
        self._file.write(memoryview(data))
        self._next += 1

    def abort(self) -> None:
        """Close the file without the completeness check (the caller is failing; the file is discarded)."""
        self._file.close()

    def close(self) -> None:
        """Flush to disk; raises if some tensors of the header were never written."""
        try:
            if self._next != len(self.infos):
                raise ValueError(f"{self.path}: {len(self.infos) - self._next} tensors were never written")
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()


def check_output_folder(out: str | Path, overwrite: bool, inputs: Sequence[str | Path] = ()) -> Path:
    """Refuse an existing ``out`` unless ``overwrite``, and refuse, even with ``overwrite``, an ``out`` that
    is, contains or lies inside an input folder (replacing it would delete the inputs: ``--out runs/a`` with
    candidates ``runs/a/checkpoint-*`` would remove the whole run)."""
    out = Path(out)
    mine = out.resolve()
    for f in inputs:
        theirs = Path(f).resolve()
        if mine == theirs:
            raise FileExistsError(f"output folder {out} is one of the input checkpoints ({f})")
        if mine in theirs.parents:
            raise FileExistsError(
                f"output folder {out} contains the input checkpoint {f}; replacing it would delete the "
                "input: write the merge elsewhere"
            )
        if theirs in mine.parents:
            raise FileExistsError(f"output folder {out} lies inside the input checkpoint {f}")
    if out.exists() and not overwrite:
        raise FileExistsError(f"output folder {out} already exists (pass --overwrite to replace it)")
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"output path {out} exists and is not a folder")
    return out


@contextmanager
def staged_folder(out: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty hidden folder next to ``out``; on success it replaces ``out`` atomically.

    On any exception the staged folder is removed and ``out`` is left as it was.
    """
    out = check_output_folder(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = out.parent / f".{out.name}.partial-{os.getpid()}"
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir()
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    publish_dir(stage, out)

