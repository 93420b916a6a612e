"""What latency-aware execution costs: per-step overhead of each execution policy against ``sync``, and
RTC's guided sampling ([RTC]) against plain sampling ([LIBERO-LQ] section 5).

    nice -n 10 .venv/bin/python benchmarks/execution_overhead.py --out benchmarks/execution_overhead.json

1. **Per-step overhead.** :class:`eval.latency.LatencyLoop` (the runner's latency / execution loop)
   driven for ``--steps`` control steps by a policy that returns a precomputed ``(H, 7)`` chunk (so only
   the loop and the execution policy are timed), for every execution policy at delay ``--delay``,
   interleaved, median over ``--repeats``: microseconds per step and the ratio to ``sync`` at the same
   delay. ``rtc`` is left out here (its cost is the guided sampling, part 2). For scale, the same run
   times a bare ``env.step`` of LIBERO without rendering (libero_spatial task 0) and reports each
   policy's whole-step ratio ``(env step + loop) / (env step + loop with sync)``.
2. **Guided against plain sampling.** A flow-matching velocity MLP of the privileged-state size
   (input: the ``(H, 7)`` sample, a sinusoidal tau embedding and a 64-d condition; ``--hidden`` wide,
   ``--layers`` deep; ``--euler`` steps) wrapped as a :class:`wam.core.policy_interface.FlowSampler`:
   :func:`wam.core.policy_interface.sample_flow` against :meth:`wam.core.execution.RTC.guided_sample` (one
   vector-Jacobian
   product per denoising step), same noise, interleaved, median ratio.

CPU time of this process (``--clock process``, the default) is robust on a shared machine.
"""

from __future__ import annotations

import argparse
import math
import statistics

import numpy as np
import torch
from timing import add_timing_args, timing_setup

from eval.latency import Latency, LatencyLoop
from wam.core.execution import check_execution, make_execution
from wam.core.policy_interface import Observation, sample_flow

POLICIES = (
    "sync:execute={s}",
    "sync_discard:execute={s}",
    "naive_async:execute={s}",
    "decoupled:offset={d},count={s}",
    "temporal_ensemble",
    "chunk_smoothing:execute={s}",
)


class Fixed:
    """Returns the same chunk at every query: ``infer`` costs a copy."""

    def __init__(self, horizon: int):
        self.horizon = horizon
        rng = np.random.default_rng(0)
        self.chunk = rng.uniform(-0.5, 0.5, (horizon, 7)).astype(np.float32)

    def reset(self, task: str) -> None:
        pass

    def infer(self, obs) -> np.ndarray:
        return self.chunk.copy()


def loop_seconds(spec: str, horizon: int, delay: int, steps: int, clock) -> float:
    policy = Fixed(horizon)
    ex = make_execution(spec)
    check_execution(ex, policy, delay)
    loop = LatencyLoop(ex, policy, Latency(delay=delay))
    obs = [Observation({}, np.zeros(8, np.float32), "t", t) for t in range(steps)]
    t0 = clock()
    for t in range(steps):
        loop.step(t, obs[t])
    return (clock() - t0) / steps


def env_step_seconds(steps: int, clock) -> float:
    from eval.libero_env import LiberoEnv

    env = LiberoEnv("libero_spatial", 0, cameras=())
    try:
        env.reset(0)
        a = np.zeros(7)
        t0 = clock()
        for _ in range(steps):
            env.step(a)
        return (clock() - t0) / steps
    finally:
        env.close()


class MLPSampler:
    """A FlowSampler over an MLP velocity ``v(x, tau | c)``: ``(H, 7)`` sample, 64-d condition."""

    def __init__(self, net: torch.nn.Module, horizon: int, steps: int, seed: int):
        self.net, self.horizon, self.action_dim, self.steps = net, horizon, 7, steps
        self.cond = torch.randn(64, generator=torch.Generator().manual_seed(seed))
        self.seed = seed

    def noise(self):
        return torch.randn(self.horizon, 7, generator=torch.Generator().manual_seed(self.seed))

    def velocity(self, x, tau: float):
        freqs = torch.exp(torch.linspace(0, math.log(1000.0), 16))
        emb = torch.cat([torch.sin(tau * freqs), torch.cos(tau * freqs)])
        return self.net(torch.cat([x.reshape(-1), emb, self.cond])).reshape(self.horizon, 7)

    def time_grid(self):
        return torch.linspace(0, 1, self.steps + 1)

    def normalize(self, actions):
        return torch.as_tensor(np.asarray(actions, np.float32))

    def unnormalize(self, x):
        return x.detach().numpy().clip(-1, 1).astype(np.float32)


def mlp(horizon: int, hidden: int, layers: int) -> torch.nn.Module:
    dims = [horizon * 7 + 32 + 64] + [hidden] * layers
    mods: list[torch.nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        mods += [torch.nn.Linear(a, b), torch.nn.GELU()]
    mods.append(torch.nn.Linear(dims[-1], horizon * 7))
    return torch.nn.Sequential(*mods)


def sampling_seconds(horizon: int, hidden: int, layers: int, euler: int, delay: int, repeats: int, clock):
    net = mlp(horizon, hidden, layers)
    rtc = make_execution(f"rtc:execute={max(delay, 1)}")
    tail = np.full((horizon - max(delay, 1), 7), 0.1, np.float32)
    plain, guided = [], []
    for r in range(repeats + 1):  # the first round warms up
        t0 = clock()
        sample_flow(MLPSampler(net, horizon, euler, r))
        t1 = clock()
        rtc.guided_sample(MLPSampler(net, horizon, euler, r), tail, delay, max(delay, 1))
        t2 = clock()
        if r:
            plain.append(t1 - t0)
            guided.append(t2 - t1)
    n_params = sum(p.numel() for p in net.parameters())
    return statistics.median(plain), statistics.median(guided), n_params


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--delay", type=int, default=2)
    ap.add_argument("--execute", type=int, default=4)
    ap.add_argument("--steps", type=int, default=2000, help="control steps per timed loop")
    ap.add_argument("--env-steps", type=int, default=200)
    ap.add_argument("--hidden", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--euler", type=int, default=10)
    ap.add_argument("--out", default=None, help="write the numbers as JSON here")
    add_timing_args(ap, repeats=7)
    args = ap.parse_args()
    clock = timing_setup(args)

    h, d, s = args.horizon, args.delay, args.execute
    specs = [p.format(s=s, d=d) for p in POLICIES]
    per: dict[str, list[float]] = {spec: [] for spec in specs}
    for _ in range(args.repeats):
        for spec in specs:
            per[spec].append(loop_seconds(spec, h, d, args.steps, clock))
    env_s = statistics.median(env_step_seconds(args.env_steps, clock) for _ in range(3))
    sync_s = statistics.median(per[specs[0]])
    rows = []
    print(f"per-step loop cost, H={h}, d={d}, s={s}; env.step (no rendering) {1e3 * env_s:.2f} ms")
    print("| execution | loop µs/step | ratio to sync | whole step vs sync |")
    print("|---|---|---|---|")
    for spec in specs:
        m = statistics.median(per[spec])
        whole = (env_s + m) / (env_s + sync_s)
        rows.append(
            {"execution": spec, "us_per_step": 1e6 * m, "ratio": m / sync_s, "whole_step_ratio": whole}
        )
        print(f"| {spec} | {1e6 * m:.1f} | {m / sync_s:.2f} | {whole:.4f} |")
    samp = []
    print(f"\nRTC guided vs plain sampling, H={h}, d={d}, {args.euler} Euler steps, {args.layers}-layer MLP")
    print("| hidden | parameters | plain ms | guided ms | ratio |")
    print("|---|---|---|---|---|")
    for hid in args.hidden:
        p, g, n = sampling_seconds(h, hid, args.layers, args.euler, d, args.repeats, clock)
        samp.append({"hidden": hid, "params": n, "plain_ms": 1e3 * p, "guided_ms": 1e3 * g, "ratio": g / p})
        print(f"| {hid} | {n:,} | {1e3 * p:.2f} | {1e3 * g:.2f} | {g / p:.2f} |")
    if args.out:
        from wam.core.fileio import write_json_atomic

        doc = {"args": vars(args), "env_step_ms": 1e3 * env_s, "loop": rows, "sampling": samp}
        write_json_atomic(args.out, doc)


if __name__ == "__main__":
    main()
