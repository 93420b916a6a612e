"""Streaming safetensors writer and the staged output folder (wam/merge/writer.py)."""

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file

from wam.merge.candidates import TensorInfo, dtype_tag
from wam.merge.writer import StreamingSafetensorsWriter, check_output_folder, staged_folder


def _infos(tensors):
    return [TensorInfo(k, dtype_tag(v.dtype), tuple(v.shape)) for k, v in tensors.items()]


def test_streamed_file_loads_back_bit_exact_with_metadata(tmp_path):
    g = torch.Generator().manual_seed(0)
    tensors = {
        "w32": torch.randn(3, 5, generator=g), "w16": torch.randn(7, generator=g).bfloat16(),
        "h": torch.randn(2, 3, generator=g).half(), "d": torch.randn((), generator=g, dtype=torch.float64),
        "i": torch.arange(5), "b": torch.tensor([True, False, True]), "empty": torch.zeros(0, 4),
    }
    w = StreamingSafetensorsWriter(tmp_path / "m.safetensors", _infos(tensors), {"format": "pt"})
    for k, v in tensors.items():
        w.write(k, v)
    w.close()
    back = load_file(tmp_path / "m.safetensors")
    assert set(back) == set(tensors)
    for k, v in tensors.items():
        assert back[k].dtype == v.dtype and torch.equal(back[k], v), k
    with safe_open(tmp_path / "m.safetensors", "pt") as f:
        assert f.metadata() == {"format": "pt"}
    assert (tmp_path / "m.safetensors").read_bytes()[8:9] == b"{"


def test_writer_refuses_wrong_order_shape_dtype_and_missing_tensors(tmp_path):
    infos = _infos({"a": torch.zeros(2), "b": torch.zeros(3)})
    w = StreamingSafetensorsWriter(tmp_path / "x.safetensors", infos)
    with pytest.raises(ValueError, match="expected tensor 'a'"):
        w.write("b", torch.zeros(3))
    with pytest.raises(ValueError, match=r"expected tensor 'a' \[2\] F32, got 'a' \[2\] F16"):
        w.write("a", torch.zeros(2).half())
    w.write("a", torch.zeros(2))
    with pytest.raises(ValueError, match="1 tensors were never written"):
        w.close()


def test_staged_folder_is_atomic_and_never_overwrites_silently(tmp_path):
    out = tmp_path / "out"
    with staged_folder(out) as stage:
        (stage / "f.txt").write_text("one")
        assert not out.exists()  # nothing under the final name until the end
    assert (out / "f.txt").read_text() == "one"
    with pytest.raises(FileExistsError, match="already exists"), staged_folder(out):
        pass
    with pytest.raises(RuntimeError), staged_folder(out, overwrite=True) as stage:
        (stage / "f.txt").write_text("half")
        raise RuntimeError("crash mid-way")
    assert (out / "f.txt").read_text() == "one"  # the old output survives a failed replacement
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging debris
    with staged_folder(out, overwrite=True) as stage:
        (stage / "g.txt").write_text("two")
    assert sorted(p.name for p in out.iterdir()) == ["g.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_output_may_not_be_an_input(tmp_path):
    (tmp_path / "cand").mkdir()
    with pytest.raises(FileExistsError, match="is one of the input checkpoints"):
        check_output_folder(tmp_path / "cand", overwrite=True, inputs=[tmp_path / "cand"])
