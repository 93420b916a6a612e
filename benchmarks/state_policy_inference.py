"""What one query of the privileged-state flow policy costs, with and without reusing the terms its sampling
steps repeat (the context's cross-attention keys and values, each flow time's adaLN terms;
``StateFlowModel.reuse_sampling_terms``).

A model of the recipe's size (``recipes/state/_base.yaml``: dim 128, 2 encoder and 3 expert layers, H = 16,
10 Euler steps) with random weights on a synthetic scene of 8 objects, one thread; the two settings are
interleaved query by query, so load on the machine falls on both alike. Prints the median ms per query of
each, their ratio, and the largest difference between the two chunks of one query (same noise).

    python benchmarks/state_policy_inference.py --queries 200
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--queries", type=int, default=200)
    p.add_argument("--objects", type=int, default=8)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from wam.policies.privileged_state_tiny import TASK, tiny_observation, tiny_stats
    from wam.policies.state_flow_policy.config import StateFlowConfig
    from wam.policies.state_flow_policy.model import StateFlowModel
    from wam.policies.state_flow_policy.policy import StateFlowPolicy

    names = tuple(f"object_{i}" for i in range(args.objects))
    cfg = StateFlowConfig().with_vocabulary(list(names), [TASK], [("libero_spatial", 0, TASK)])
    torch.manual_seed(0)
    model = StateFlowModel(cfg)
    for prm in model.parameters():  # adaLN-Zero and the zero head start at zero: give every term a value
        torch.nn.init.normal_(prm, std=0.05)
    policy = StateFlowPolicy(model, tiny_stats())
    obs = tiny_observation(np.random.default_rng(0), names)
    times: dict[bool, list[float]] = {True: [], False: []}
    diff = 0.0
    for q in range(args.queries + 10):
        chunks = {}
        for reuse in (True, False) if q % 2 else (False, True):
            model.reuse_sampling_terms = reuse
            policy.reset(TASK)  # the same noise for both
            t0 = time.perf_counter()
            chunks[reuse] = policy.infer(obs)
            if q >= 10:  # warm-up
                times[reuse].append(time.perf_counter() - t0)
        diff = max(diff, float(np.abs(chunks[True] - chunks[False]).max()))
    on, off = (1000 * float(np.median(times[k])) for k in (True, False))
    print(f"per query, median of {args.queries}: reuse {on:.2f} ms, recompute {off:.2f} ms, "
          f"ratio {off / on:.2f}x; largest action difference {diff:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
