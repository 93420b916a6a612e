"""Train from a recipe (thin entry point; the logic lives in wam.training).

Usage:
    python scripts/train.py recipes/tiny/joint.yaml data.path=DIR max_steps=20
    accelerate launch --config_file recipes/accelerate/zero2.yaml scripts/train.py \
        recipes/libero/joint.yaml data.path=DIR output_dir=runs/joint
    ACCELERATE_USE_CPU=true accelerate launch --multi_gpu --num_processes 2 scripts/train.py RECIPE ...
"""

import sys

from wam.training.cli import main

if __name__ == "__main__":
    sys.exit(main())
