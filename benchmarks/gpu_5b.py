"""The world-action model at [WAM-AC]'s scale on one GPU: a prepared run that fits a 10-minute device slot.

Random-initialised Wan2.2-TI2V-5B backbone (built on the device, no download), bf16 weights, gradient
checkpointing, two 160 x 320 views, batch 1, the joint variant by default (``--variant``). A
random-initialised Wan2.2 VAE (the 5B's configuration, 704,688,668 parameters) encodes the observations
and a seeded byte-level stand-in replaces UMT5 (text states of the right shape, 512 x 4096; the text is
encoded once per episode, off the control path). Sections, each timed after warm-up, medians of
``--repeats``:

1. ``train``: one optimiser step (forward, backward with gradient checkpointing, AdamW): seconds,
   peak device memory, model FLOPs (counted once by ``torch.utils.flop_counter`` on a step without
   checkpointing: the recomputed forward is not model work) and MFU = FLOPs / time / ``--peak-tflops``.
   AdamW keeps its moments in the parameters' dtype (bf16): fp32 master weights and moments of 5 B
   parameters (60 GB) do not fit one 80 GB GPU next to the model; [WAM-AC]'s ZeRO-2 ([DeepSpeed]) shards them.
2. ``inference``: closed-loop queries (:class:`wam.policies.world_action_model.sampling.ClosedLoopSession`,
   10 Euler steps, one 24-action chunk each) once the window is full: with the cross-step context cache
   (the new observation encoded and run once) and without it (the window's frames re-encoded and
   recomputed at every query), to compare with the 150–190 ms per chunk that public world-action models
   report on one GPU.
3. ``attention``: one layer's self-attention at the 5B's heads (24 x 128) over the variant's training
   sequence with its block mask: SDPA with the dense boolean mask against flex attention with the
   equivalent ``BlockMask`` (compiled on CUDA; forward only on CPU, where flex has no backward).

``--preset cpu`` runs the same code on a CPU-sized backbone, VAE and image (32 x 64; the default test
suite runs it), so every section is exercised without a GPU; its timings mean nothing.

    python benchmarks/gpu_5b.py --out gpu_5b.json      # on the GPU machine (a few minutes)
    python benchmarks/gpu_5b.py --preset cpu --dtype fp32 --repeats 1 --steps 2 --out /tmp/cpu.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from wam.core.fileio import write_json_atomic
from wam.policies.world_action_model import WorldActionModel, get_config, make_example_batch
from wam.policies.world_action_model.codecs import WanVAECodec
from wam.policies.world_action_model.config import WanBackboneConfig
from wam.policies.world_action_model.masks import MaskRules, attention_mask, flex_block_mask
from wam.policies.world_action_model.sampling import ClosedLoopSession
from wam.policies.world_action_model.text import ByteTextEncoder
from wam.policies.world_action_model.token_layout import training_layout

WAN22_VAE = dict(  # Wan2.2-TI2V-5B's AutoencoderKLWan (REFERENCE: 704,688,668 parameters)
    base_dim=160,
    decoder_base_dim=256,
    z_dim=48,
    dim_mult=[1, 2, 4, 4],
    num_res_blocks=2,
    temperal_downsample=[False, True, True],
    is_residual=True,
    in_channels=12,
    out_channels=12,
    patch_size=2,
    scale_factor_spatial=16,
    scale_factor_temporal=4,
)
CPU_VAE = {
    **WAN22_VAE,
    "base_dim": 8,
    "decoder_base_dim": 8,
    "z_dim": 16,
    "dim_mult": [1, 1, 1, 1],
    "num_res_blocks": 1,
}
CPU_BACKBONE = WanBackboneConfig(
    num_layers=2,
    num_attention_heads=2,
    attention_head_dim=32,
    ffn_dim=128,
    in_channels=16,
    out_channels=16,
    text_dim=64,
    freq_dim=64,
)
PRESETS: dict[str, dict[str, Any]] = {
    "5b": {"config": {"image_size": (160, 320)}, "vae": WAN22_VAE, "heads": (24, 128)},
    "cpu": {
        "config": {"backbone": CPU_BACKBONE, "text_len": 32, "image_size": (32, 64)},
        "vae": CPU_VAE,
        "heads": (2, 32),
    },
}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], Any], device: torch.device, repeats: int, warmup: int = 1) -> list[float]:
    """Seconds of ``repeats`` calls of ``fn`` after ``warmup`` calls (device synchronised)."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        sync(device)
        t0 = time.perf_counter()
        fn()
        sync(device)
        out.append(time.perf_counter() - t0)
    return out


def peak_memory_reset(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)


def peak_memory_gib(device: torch.device) -> float | None:
    return torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None


def build(preset: str, variant: str, device: torch.device, dtype: torch.dtype) -> WorldActionModel:
    """The model, random-initialised on ``device`` (cast to ``dtype``), with random frozen stand-ins."""
    p = PRESETS[preset]
    cfg = get_config("wan22_ti2v_5b", variant, **p["config"])
    torch.manual_seed(0)
    with torch.device(device):
        model = WorldActionModel(cfg)
        from diffusers import AutoencoderKLWan

        vae = AutoencoderKLWan(
            **p["vae"], latents_mean=[0.0] * p["vae"]["z_dim"], latents_std=[1.0] * p["vae"]["z_dim"]
        )
    model.to(dtype)
    model.frozen.use(
        codec=WanVAECodec(vae.to(dtype), where="random-initialised Wan2.2 VAE"),
        text_encoder=ByteTextEncoder(cfg.backbone.text_dim, cfg.text_len).to(device),
    )
    return model


def train_section(model: WorldActionModel, device: torch.device, repeats: int, peak_tflops: float) -> dict:
    cfg, dt = model.config, model.compute_dtype
    batch = make_example_batch(cfg, 1, with_latents=True, device=device)
    batch["action_mask"][:] = True
    if "latent_mask" in batch:
        batch["latent_mask"][:] = True
    for key in ("context_latents", "latents", "state", "actions"):
        if key in batch:
            batch[key] = batch[key].to(dt)
    batch["text"] = model.text_states(batch["task"], device).to(dt)
    model.train()
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:  # model FLOPs: forward + backward, no recomputation
        model.compute_loss(batch)["loss"].backward()
    flops = counter.get_total_flops()
    model.zero_grad(set_to_none=True)
    model.gradient_checkpointing_enable()
    opt = torch.optim.AdamW(model.trainable_parameters(), lr=1e-5, weight_decay=1e-5, foreach=True)

    def step() -> None:
        model.compute_loss(batch)["loss"].backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    peak_memory_reset(device)
    times = timed(step, device, repeats)
    sec = statistics.median(times)
    return {
        "tokens": training_layout(cfg).size,
        "seconds_per_step": sec,
        "seconds_all": times,
        "peak_memory_gib": peak_memory_gib(device),
        "model_tflops_per_step": flops / 1e12,
        "achieved_tflops": flops / sec / 1e12,
        "mfu": flops / sec / (peak_tflops * 1e12),
        "peak_tflops": peak_tflops,
        "optimizer": f"AdamW, moments in {str(dt).replace('torch.', '')}",
        "gradient_checkpointing": True,
    }


def inference_section(model: WorldActionModel, device: torch.device, repeats: int, steps: int) -> dict:
    cfg = model.config
    model.eval()
    model.gradient_checkpointing_disable()
    g = torch.Generator().manual_seed(0)
    frames = [torch.rand(1, 3, *cfg.image_size, generator=g) * 2 - 1 for _ in range(cfg.window + repeats + 1)]
    state = torch.zeros(1, cfg.state_dim)
    out = {}
    for name, cache in (("with_context_cache", True), ("without_context_cache", False)):
        session = ClosedLoopSession(model, steps=steps, context_cache=cache)
        session.reset("pick up the black bowl between the plate and the ramekin and place it on the plate")
        for f in frames[: cfg.window]:  # fill the window (and warm up)
            session.step(f.to(device), state.to(device))
        it = iter(frames[cfg.window :])
        times = timed(
            lambda s=session, it=it: s.step(next(it).to(device), state.to(device)), device, repeats, warmup=0
        )
        out[name] = {"ms_per_chunk": 1e3 * statistics.median(times), "ms_all": [1e3 * t for t in times]}
    out["speedup"] = out["without_context_cache"]["ms_per_chunk"] / out["with_context_cache"]["ms_per_chunk"]
    out.update(
        {
            "euler_steps": steps,
            "actions_per_chunk": cfg.action_horizon,
            "window": cfg.window,
            "goal_ms": 150.0,
        }
    )
    return out


def attention_section(
    model: WorldActionModel, heads: tuple[int, int], device: torch.device, repeats: int, compile_flex: bool
) -> dict:
    from torch.nn.attention.flex_attention import flex_attention

    cfg, dt = model.config, model.compute_dtype
    lay = training_layout(cfg)
    mask = attention_mask(lay, MaskRules.from_config(cfg)).to(device)
    h, d = heads
    g = torch.Generator(device=device).manual_seed(0)
    q, k, v = (torch.randn(1, h, lay.size, d, generator=g, device=device, dtype=dt) for _ in range(3))
    backward = device.type == "cuda"  # flex attention has no CPU backward
    flex = torch.compile(flex_attention) if compile_flex and device.type == "cuda" else flex_attention
    block = flex_block_mask(mask)

    def run(fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]) -> Callable[[], None]:
        def go() -> None:
            qq, kk, vv = (x.detach().requires_grad_(backward) for x in (q, k, v))
            o = fn(qq, kk, vv)
            if backward:
                o.float().square().mean().backward()

        return go

    def sdpa(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return F.scaled_dot_product_attention(a, b, c, attn_mask=mask[None, None])

    def flex_fn(a: torch.Tensor, b: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return flex(a, b, c, block_mask=block)

    with torch.no_grad():
        err = (sdpa(q, k, v).float() - flex_fn(q, k, v).float()).abs().max().item()
    t_sdpa = statistics.median(timed(run(sdpa), device, repeats, warmup=2))
    t_flex = statistics.median(timed(run(flex_fn), device, repeats, warmup=2))
    return {
        "tokens": lay.size,
        "heads": h,
        "head_dim": d,
        "kept_fraction": float(mask.float().mean()),
        "backward": backward,
        "sdpa_ms": 1e3 * t_sdpa,
        "flex_ms": 1e3 * t_flex,
        "flex_over_sdpa": t_flex / t_sdpa,
        "flex_compiled": bool(compile_flex and device.type == "cuda"),
        "max_abs_difference": err,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", choices=sorted(PRESETS), default="5b")
    ap.add_argument(
        "--variant", default="joint", choices=["action_only", "alignment", "joint", "self_feedback"]
    )
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--dtype", choices=["bf16", "fp32"], default="bf16")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10, help="Euler steps per chunk")
    ap.add_argument("--peak-tflops", type=float, default=989.0, help="dense bf16 peak (H100/H200 SXM: 989)")
    ap.add_argument("--sections", nargs="+", default=["train", "inference", "attention"])
    ap.add_argument("--no-compile", action="store_true", help="run flex attention uncompiled on CUDA too")
    ap.add_argument("--out", default=None, help="JSON file for the results")
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    dtype = torch.bfloat16 if args.dtype == "bf16" else torch.float32
    t0 = time.perf_counter()
    model = build(args.preset, args.variant, device, dtype)
    result: dict[str, Any] = {
        "preset": args.preset,
        "variant": args.variant,
        "device": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or "cpu",
        "dtype": args.dtype,
        "torch": torch.__version__,
        "backbone_parameters": sum(p.numel() for p in model.backbone.parameters()),
        "build_seconds": time.perf_counter() - t0,
    }
    print(json.dumps(result), flush=True)
    sections = {
        "train": lambda: train_section(model, device, args.repeats, args.peak_tflops),
        "inference": lambda: inference_section(model, device, args.repeats, args.steps),
        "attention": lambda: attention_section(
            model, PRESETS[args.preset]["heads"], device, args.repeats, not args.no_compile
        ),
    }
    for name in args.sections:
        result[name] = sections[name]()
        print(json.dumps({name: result[name]}), flush=True)
        if args.out:  # every finished section is kept, even if a later one fails or runs out of time
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(args.out, result)
    result["total_seconds"] = time.perf_counter() - t0
    if args.out:
        write_json_atomic(args.out, result)
    return result


if __name__ == "__main__":
    main()
