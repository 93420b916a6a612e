"""Reading and writing a model folder: ``model.safetensors`` (or shards + index) and ``model_config.json``.

Files are written through a temporary name and renamed, so a reader never sees half a file. Also checks
the frozen components' ``config.json`` files under a Wan folder against the backbone before loading them.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from wam.models.config import MODEL_TYPE, WAMConfig

WEIGHTS = "model.safetensors"
WEIGHTS_INDEX = "model.safetensors.index.json"
MODEL_CONFIG = "model_config.json"


def write_model_folder(folder: str | Path, state_dict: dict[str, torch.Tensor], cfg: WAMConfig) -> None:
    """``model.safetensors`` (tensors moved to CPU) + ``model_config.json`` with ``model_type``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().cpu() for k, v in state_dict.items()}
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{WEIGHTS}.", suffix=".tmp")
    os.close(fd)
    save_file(tensors, tmp, metadata={"format": "pt", "model_type": MODEL_TYPE})
    os.replace(tmp, folder / WEIGHTS)
    write_json(folder / MODEL_CONFIG, {"model_type": MODEL_TYPE, **cfg.to_dict()})


def read_model_config(folder: str | Path) -> WAMConfig:
    """The :class:`WAMConfig` in ``folder/model_config.json`` (its ``model_type`` must be ours)."""
    cfg_file = Path(folder) / MODEL_CONFIG
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{folder} has no {MODEL_CONFIG}")
    raw = json.loads(cfg_file.read_text())
    if raw.get("model_type") != MODEL_TYPE:
        raise ValueError(f"{cfg_file}: model_type {raw.get('model_type')!r}; expected {MODEL_TYPE!r}")
    return WAMConfig.from_dict(raw, where=str(cfg_file))


def write_json(path: Path, obj: dict) -> None:
    """Write ``obj`` as JSON through a temporary file in the same folder + rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(tmp, path)


def load_weights(folder: Path, device: torch.device | str) -> dict[str, torch.Tensor]:
    """All tensors of ``folder`` (one ``model.safetensors``, or the shards an index names) on ``device``."""
    if (folder / WEIGHTS).is_file():
        return load_file(folder / WEIGHTS, device=str(device))
    index = folder / WEIGHTS_INDEX
    if index.is_file():
        files = sorted(set(json.loads(index.read_text())["weight_map"].values()))
        out: dict[str, torch.Tensor] = {}
        for name in files:
            out.update(load_file(folder / name, device=str(device)))
        return out
    raise FileNotFoundError(f"{folder} has neither {WEIGHTS} nor {WEIGHTS_INDEX}")


def check_component_configs(cfg: WAMConfig) -> None:
    """Read the VAE / text-encoder ``config.json`` under ``components_path`` and check their widths."""
    if cfg.components_path is None:
        return
    root = Path(cfg.components_path)
    if cfg.codec == "wan_vae" and (root / "vae" / "config.json").is_file():
        z = json.loads((root / "vae" / "config.json").read_text()).get("z_dim")
        if z != cfg.backbone.in_channels:
            raise ValueError(
                f"{root / 'vae' / 'config.json'}: z_dim={z} latent channels, but the backbone "
                f"expects in_channels={cfg.backbone.in_channels}"
            )
    if cfg.text_encoder == "umt5" and (root / "text_encoder" / "config.json").is_file():
        d = json.loads((root / "text_encoder" / "config.json").read_text()).get("d_model")
        if d != cfg.backbone.text_dim:
            raise ValueError(
                f"{root / 'text_encoder' / 'config.json'}: d_model={d}, but the backbone "
                f"expects text_dim={cfg.backbone.text_dim}"
            )
