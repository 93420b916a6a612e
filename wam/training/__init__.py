"""The common trainer: recipes (typed YAML), tasks (model + losses), the accelerate loop, checkpoints.

    from wam.training import Trainer, load_recipe
    Trainer(load_recipe("recipes/tiny/joint.yaml", ["data.path=DIR"])).fit()
"""

from wam.core.schema import ConfigError
from wam.training.recipe import EMAConfig, LoggingConfig, OptimConfig, Recipe, load_recipe
from wam.training.task import Datasets, Task

__all__ = [
    "Datasets", "EMAConfig", "LoggingConfig", "OptimConfig", "Recipe", "ConfigError", "Task", "Trainer",
    "load_recipe",
]


def __getattr__(name: str):
    if name == "Trainer":  # keep `import wam.training` light: accelerate loads on first use
        from wam.training.trainer import Trainer

        return Trainer
    raise AttributeError(name)
