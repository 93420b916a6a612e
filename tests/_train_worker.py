"""Run the trainer under ``accelerate launch`` for the distributed tests, then write a digest of every
rank's final weights to ``OUTPUT_DIR/rank_R.json``.

Usage: _train_worker.py RECIPE [--until N] key=value ...
"""

import argparse
import hashlib
import json
from pathlib import Path

from wam.training.recipe import load_recipe
from wam.training.trainer import Trainer

p = argparse.ArgumentParser()
p.add_argument("recipe")
p.add_argument("--until", type=int, default=None)
p.add_argument("overrides", nargs="*")
args = p.parse_args()
trainer = Trainer(load_recipe(args.recipe, args.overrides))
result = trainer.fit(until_step=args.until)
model = trainer.model
digest = hashlib.sha256()
for name, tensor in sorted(model.state_dict().items()):
    digest.update(name.encode())
    digest.update(tensor.detach().float().cpu().numpy().tobytes())
rank = trainer.accelerator.process_index
out = Path(trainer.recipe.output_dir) / f"rank_{rank}.json"
out.write_text(json.dumps({"step": result.step, "sha256": digest.hexdigest(),
                           "world": trainer.accelerator.num_processes, "deepspeed": trainer.is_deepspeed}))
