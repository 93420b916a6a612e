"""Every file under recipes/ loads and validates: training recipes through the recipe schema (and, where
the model needs nothing from disk, by building it), launch configs through accelerate's own config class."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from wam.training.recipe import load_recipe
from wam.training.task import resolve_task

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
LAUNCH = RECIPES / "accelerate"
TRAINING = sorted(p for p in RECIPES.rglob("*.yaml") if LAUNCH not in p.parents)


def test_every_file_under_recipes_is_a_training_recipe_or_a_launch_config():
    other = [p for p in RECIPES.rglob("*") if p.is_file() and p.suffix not in (".yaml", ".json")]
    assert other == [], "recipes/ holds recipes and launch configs only"
    assert len(TRAINING) >= 25 and {p.parent.name for p in TRAINING} >= {"libero", "small", "state", "tiny"}


@pytest.mark.parametrize("path", TRAINING, ids=lambda p: str(p.relative_to(RECIPES)))
def test_a_training_recipe_loads_and_types_its_task_sections(path):
    base = ["output_dir=runs/base"] if path.name.startswith("_") else []  # a base leaves it to its children
    recipe = load_recipe(path, ["data.path=datasets/none", *base], check_paths=False)
    task_cls = resolve_task(recipe.task)
    assert isinstance(recipe.model, task_cls.ModelConfig) and isinstance(recipe.data, task_cls.DataConfig)
    assert recipe.max_steps >= 1 and recipe.optim.lr > 0
    model = getattr(recipe.model, "model_config", None)
    cfg = model() if callable(model) else None
    if cfg is not None and cfg.codec == "pixel_patch" and cfg.text_encoder == "byte":
        # a world-action model that needs no pretrained component builds from the recipe alone
        from wam.policies.world_action_model.model import WorldActionModel

        built = WorldActionModel(cfg)
        assert built.config == cfg and sum(p.numel() for p in built.parameters()) > 0
        variant = path.stem if path.stem in ("action_only", "alignment", "joint", "self_feedback") else None
        assert variant is None or cfg.variant == variant


def test_every_base_is_the_base_of_a_recipe():
    used = set()
    for path in TRAINING:
        base = (yaml.safe_load(path.read_text()) or {}).get("base")
        if base:
            used.add((path.parent / base).resolve())
    bases = {p.resolve() for p in TRAINING if p.name.startswith("_")}
    assert bases and bases <= used


@pytest.mark.parametrize("path", sorted(LAUNCH.glob("*.yaml")), ids=lambda p: p.name)
def test_a_launch_config_is_one_accelerate_reads(path):
    from accelerate.commands.config.config_args import load_config_from_file

    cfg = load_config_from_file(str(path))  # accelerate's own dataclass: an unknown key is a TypeError
    if cfg.distributed_type == "DEEPSPEED":
        ds = ROOT / cfg.deepspeed_config["deepspeed_config_file"]
        raw = json.loads(ds.read_text())
        assert raw["zero_optimization"]["stage"] == 2
    assert cfg.num_processes >= 1
