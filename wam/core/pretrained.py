"""The one save / load of a model folder, shared by every model type (as diffusers' ``ModelMixin``).

A model class sets :attr:`PretrainedModel.model_type` and :attr:`PretrainedModel.config_class` (a frozen
dataclass, held as ``self.config``) and inherits:

* :meth:`~PretrainedModel.save_pretrained` — ``model.safetensors`` + ``model_config.json`` (the config
  through :func:`wam.core.schema.to_dict`, with ``"model_type"`` and ``"config_version"``), each atomically;
* :meth:`~PretrainedModel.read_config` — ``model_config.json`` back through the schema: the file's
  ``model_type`` must be the class's, every key and type is checked, and **every field is required** — a
  stored config says everything it means, so a missing ``image_size`` is an error naming the file and the
  field, never the default of today's code. The one exception is a file of an earlier
  ``config_version`` (no version: 0), which may lack the fields added since; the class declares what
  they meant then in :attr:`~PretrainedModel.legacy_defaults`;
* :meth:`~PretrainedModel.from_pretrained` — build from that config and load the weights strictly (a
  missing, unexpected or wrongly shaped tensor is a :class:`WeightsMismatch` naming the weights file).

A model with its own loading needs (the world-action model builds on the meta device and reattaches
frozen components) overrides ``from_pretrained`` and reuses :meth:`read_config` and :meth:`load_weights_into`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import torch

from wam.core import checkpoint_folder as folder_io
from wam.core.schema import ConfigError, from_dict, to_dict


class WeightsMismatch(ValueError):
    """A model folder whose weights do not fit the model its ``model_config.json`` builds."""


class PretrainedModel:
    """Mixin for an ``nn.Module`` whose architecture is ``self.config`` (module docstring)."""

    model_type: ClassVar[str] = ""
    config_class: ClassVar[type] = object
    #: the layout of ``model_config.json`` this class writes; raise it when a field is added
    config_version: ClassVar[int] = 1
    #: field -> the value a file of an earlier ``config_version`` meant by not having it
    legacy_defaults: ClassVar[dict[str, Any]] = {}
    config: Any

    def save_pretrained(self, folder: str | Path, state_dict: dict[str, torch.Tensor] | None = None) -> None:
        """Write the model folder; ``state_dict``: weights gathered by a launcher (default: the module's)."""
        state = self.state_dict() if state_dict is None else state_dict  # type: ignore[attr-defined]
        body = {"config_version": self.config_version, **to_dict(self.config)}
        folder_io.write_model_folder(folder, state, body, self.model_type)

    @classmethod
    def read_config(cls, folder: str | Path) -> Any:
        """``folder/model_config.json`` as a :attr:`config_class` (module docstring: every field required)."""
        path = Path(folder) / folder_io.MODEL_CONFIG
        raw = folder_io.read_model_config(folder, cls.model_type)
        body = {k: v for k, v in raw.items() if k not in ("model_type", "config_version")}
        version = raw.get("config_version", 0)
        if not isinstance(version, int) or isinstance(version, bool) or version < 0:
            raise ConfigError(f"{path}: config_version must be a non-negative integer, got {version!r}")
        if version > cls.config_version:
            raise ConfigError(
                f"{path}: config_version {version} is newer than this code reads ({cls.config_version}); "
                "update the package"
            )
        if version < cls.config_version:
            body = {**{k: v for k, v in cls.legacy_defaults.items() if k not in body}, **body}
        return from_dict(cls.config_class, body, source=str(path), require_all=True)

    @staticmethod
    def load_weights_into(
        model: torch.nn.Module, folder: str | Path, device: torch.device | str = "cpu", assign: bool = False
    ) -> None:
        """Fill ``model`` from ``folder``'s weights; a tensor missing, unexpected or of another shape than
        the model's is a :class:`WeightsMismatch` naming the file (nothing is loaded then)."""
        state = folder_io.load_weights(folder, device)
        want = model.state_dict()
        missing = sorted(set(want) - set(state))
        unexpected = sorted(set(state) - set(want))
        shapes = [k for k in sorted(set(want) & set(state)) if tuple(want[k].shape) != tuple(state[k].shape)]
        if missing or unexpected or shapes:
            parts = [f"{len(missing)} missing (e.g. {missing[:3]})", f"{len(unexpected)} unexpected "
                     f"(e.g. {unexpected[:3]})", f"{len(shapes)} of another shape"]
            if shapes:
                k = shapes[0]
                parts[-1] += f" (e.g. {k}: {tuple(state[k].shape)} in the file, {tuple(want[k].shape)} built)"
            raise WeightsMismatch(
                f"{Path(folder) / folder_io.WEIGHTS}: the tensors do not fit the {type(model).__name__} that "
                f"{folder_io.MODEL_CONFIG} builds: " + ", ".join(parts)
            )
        model.load_state_dict(state, strict=True, assign=assign)

    @classmethod
    def from_pretrained(cls, folder: str | Path, device: torch.device | str = "cpu") -> Any:
        """Load a folder written by :meth:`save_pretrained`, in eval mode on ``device``."""
        model = cls(cls.read_config(folder))  # type: ignore[call-arg]
        cls.load_weights_into(model, folder)
        return model.to(device).eval()
