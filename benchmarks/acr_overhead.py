"""The continuation router's overhead per query against the policy's own query ([LIBERO-LQ]: "negligible").

Runs ``--episodes`` episodes of one task under ``acr:router=ROUTER`` (sampled scenes, the router's delay) and
reports, from the same episodes, the median wall-clock time of a query (the policy's encoding and sampling,
guidance included: the median of each episode's ``latency.infer_ms_p50``) and of a routing decision (reading
the pooled encoding and the router's forward: ``ACR.router_seconds``), and their ratio (target <= 1 %).

    python benchmarks/acr_overhead.py --policy runs/state/libero_spatial_base/checkpoint-6000 \\
        --router runs/router/spatial_rtc/checkpoint-600 --episodes 3
"""

from __future__ import annotations

import argparse
import statistics

from eval.episode import run_episode
from eval.latency import Latency
from eval.libero_env import LiberoEnv
from eval.policy_specs import load_policy
from wam.core.execution import check_execution, make_execution


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True)
    p.add_argument("--router", required=True)
    p.add_argument("--suite", default="libero_spatial")
    p.add_argument("--task", type=int, default=0)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--first-trial", type=int, default=9000)
    args = p.parse_args()

    policy = load_policy(args.policy)
    execution = make_execution(f"acr:router={args.router}")
    delay = execution.router.config.base_delay
    check_execution(execution, policy, delay)
    env = LiberoEnv(args.suite, args.task, cameras=(), environment_state=True)
    query_ms, route_s = [], []
    for i in range(args.episodes):
        result = run_episode(
            env, policy, execution, args.first_trial + i, init="sampled", latency=Latency(delay=delay)
        )
        query_ms.append(result.latency["infer_ms_p50"])
        route_s.extend(execution.router_seconds)
    env.close()
    q, r = statistics.median(query_ms) / 1000, statistics.median(route_s)
    print(f"base: {execution.inner.spec()} at d={delay}; {args.episodes} episodes, {len(route_s)} decisions")
    print(f"median query {1000 * q:.2f} ms, median decision {1000 * r:.3f} ms, ratio {100 * r / q:.2f} %")


if __name__ == "__main__":
    main()
