"""World-action model: a shared Wan2.2 DiT over video latents and action chunks (see model.py)."""

from wam.models.batch import check_batch, make_example_batch
from wam.models.config import CONFIGS, VARIANTS, WAMConfig, WanBackboneConfig, get_config
from wam.models.layout import Kind, TokenLayout, inference_layout, training_layout
from wam.models.masks import MaskRules, attention_mask
from wam.models.model import LoadReport, WorldActionModel

__all__ = [
    "CONFIGS",
    "VARIANTS",
    "Kind",
    "LoadReport",
    "MaskRules",
    "TokenLayout",
    "WAMConfig",
    "WanBackboneConfig",
    "WorldActionModel",
    "attention_mask",
    "check_batch",
    "get_config",
    "inference_layout",
    "make_example_batch",
    "training_layout",
]
