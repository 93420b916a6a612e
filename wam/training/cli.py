"""``wam-train RECIPE.yaml [key=value ...]`` (also ``scripts/train.py`` under ``accelerate launch``).

Every recipe key can be overridden with a dotted ``key=value`` (YAML value). ``--dry-run`` validates
the recipe and prints it resolved, without building anything. Exit status 2 on an invalid recipe or a
bad dataset (the message names the key, or the episode and file), 143 after a SIGTERM / SIGUSR1 stop (a
checkpoint of the last step was written; resume_from=latest).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

import yaml

from wam.core.schema import ConfigError
from wam.training.recipe import load_recipe

EXIT_INTERRUPTED = 143  # 128 + SIGTERM, as a terminated process reports


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="wam-train",
        description="Train from a YAML recipe. Multi-GPU / DeepSpeed: "
        "accelerate launch --config_file recipes/accelerate/zero2.yaml scripts/train.py RECIPE key=value ...",
    )
    p.add_argument("recipe", help="recipe YAML, e.g. recipes/tiny/joint.yaml")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="dotted overrides, e.g. data.path=DIR max_steps=10 resume_from=latest")
    p.add_argument("--dry-run", action="store_true", help="validate and print the resolved recipe, then exit")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_intermixed_args(argv)
    try:
        recipe = load_recipe(args.recipe, args.overrides)
    except ConfigError as e:
        print(f"wam-train: invalid recipe: {e}", file=sys.stderr)
        return 2
    if args.dry_run:
        print(yaml.safe_dump(recipe.to_dict(), sort_keys=False), end="")
        return 0
    from data.lerobot_layout import DatasetError
    from wam.core.writer_lock import FolderLocked
    from wam.training.trainer import Trainer

    try:
        result = Trainer(recipe).fit()
    except ConfigError as e:
        print(f"wam-train: invalid recipe: {e}", file=sys.stderr)
        return 2
    except DatasetError as e:
        print(f"wam-train: bad dataset: {e}", file=sys.stderr)
        return 2
    except (FolderLocked, FileNotFoundError) as e:
        print(f"wam-train: {e}", file=sys.stderr)
        return 2
    if result.checkpoint is not None and os.environ.get("RANK", "0") == "0":
        print(f"wam-train: step {result.step}, last checkpoint {result.checkpoint}")
    return EXIT_INTERRUPTED if result.interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
