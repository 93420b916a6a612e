"""The world-action model: a shared Wan2.2 DiT over video latents and action chunks (:mod:`.model`).

After [WAM-AC], on the Wan2.2-TI2V-5B backbone ([Wan2.2]). One folder, one registration
(:data:`POLICY_TYPE`): the config (:mod:`.config`), the model and its pieces (:mod:`.backbone`,
:mod:`.codecs`, :mod:`.text`, :mod:`.heads`, :mod:`.token_layout`, :mod:`.masks`), closed-loop sampling
(:mod:`.sampling`), the policy ``wam-eval`` runs (:mod:`.policy`), the trainer task (:mod:`.task`), the
training batch (:mod:`.batch`), offline checks (:mod:`.offline`) and a tiny random checkpoint for the
contract tests (:mod:`.tiny`).

The public names below load on first use, so that reading the registration imports no model code.
"""

from importlib import import_module
from typing import Any

from wam.core.policy_types import PolicyType

POLICY_TYPE = PolicyType(
    name="world_action_model",
    model=f"{__name__}.model:WorldActionModel",
    policy=f"{__name__}.policy:WAMPolicy.from_checkpoint",
    task=f"{__name__}.task:WAMTask",
    tiny_checkpoint=f"{__name__}.tiny:write_tiny_checkpoint",
)

_EXPORTS = {
    "check_batch": "batch", "make_example_batch": "batch",
    "CONFIGS": "config", "VARIANTS": "config", "WAMConfig": "config", "WanBackboneConfig": "config",
    "get_config": "config",
    "Kind": "token_layout", "TokenLayout": "token_layout", "inference_layout": "token_layout",
    "training_layout": "token_layout",
    "MaskRules": "masks", "attention_mask": "masks",
    "LoadReport": "model", "WorldActionModel": "model",
}
__all__ = ["POLICY_TYPE", *_EXPORTS]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
