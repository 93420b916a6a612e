"""The one training loop, on ``accelerate.Accelerator``, for every :class:`~wam.training.task.Task`.

Single process, DDP and DeepSpeed ZeRO-1/2 (from the ``accelerate launch`` config); mixed precision,
gradient accumulation and clipping, AdamW with warm-up + cosine / constant schedule, optional EMA and
gradient checkpointing; losses averaged over steps and ranks into ``metrics.jsonl`` / TensorBoard;
atomic checkpoints every ``save_every`` steps; exact resume (weights, optimizer, scheduler, every
rank's RNG, data position, the open metrics window).

A step is one optimizer update = ``grad_accum`` micro-batches of ``batch_size`` per rank.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from accelerate import Accelerator
from accelerate.state import AcceleratorState, GradientState
from accelerate.utils import DistributedType, InitProcessGroupKwargs, set_seed
from tqdm.auto import tqdm

from wam.core import checkpoint_folder as checkpoint
from wam.core.schema import ConfigError
from wam.core.writer_lock import LOCK_NAME, WriterLock
from wam.training import trainer_state as ck
from wam.training.data import BatchStream, DataPosition, make_loader, to_device
from wam.training.ema import EMA
from wam.training.recipe import Recipe
from wam.training.run_log import LossWindow, RunWriters
from wam.training.schedule import build_scheduler
from wam.training.task import Datasets, LossModule, Task, resolve_task

EVAL_SEED_OFFSET = 100_003


@dataclass
class FitResult:
    step: int
    checkpoint: Path | None  # the last checkpoint written by this call
    last_record: dict[str, Any] = field(default_factory=dict)
    interrupted: bool = False  # stopped early by SIGTERM / SIGUSR1 (after a checkpoint of that step)


class StopSignal:
    """SIGTERM / SIGUSR1 (a scheduler's pre-emption notice) ask for a checkpoint and a clean stop.

    The flag is agreed on by all ranks after every step (one tiny all-reduce when distributed), so they
    stop at the same step and save together. Handlers are installed from the main thread only and
    restored by :meth:`restore`.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGUSR1)

    def __init__(self) -> None:
        self.requested = False
        self._old: dict = {}
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.requested = True

    def agreed(self, accelerator: Accelerator) -> bool:
        if accelerator.num_processes == 1:
            return self.requested
        flag = torch.tensor([1.0 if self.requested else 0.0], device=accelerator.device)
        return bool(accelerator.reduce(flag, reduction="sum").item() > 0)

    def restore(self) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def make_accelerator(recipe: Recipe) -> Accelerator:
    """An Accelerator for the recipe; on CPU the process group uses gloo (needed by DeepSpeed there)."""
    env = os.environ
    deepspeed = env.get("ACCELERATE_USE_DEEPSPEED", "").lower() == "true"
    force_cpu = env.get("ACCELERATE_USE_CPU", "").lower() in ("1", "true") and not deepspeed
    on_cpu = force_cpu or not torch.cuda.is_available()
    distributed = int(env.get("WORLD_SIZE", "1")) > 1 or deepspeed
    handlers = [InitProcessGroupKwargs(backend="gloo")] if on_cpu and distributed else []
    precision = "no" if recipe.mixed_precision == "fp32" else recipe.mixed_precision
    state = AcceleratorState._shared_state
    if state and state.get("_mixed_precision") not in (None, precision) and not distributed:
        # one process training several recipes in turn (tests, notebooks, merging): the accelerate
        # singleton refuses a second precision, so start it afresh (the process group is untouched)
        AcceleratorState._reset_state()
        GradientState._reset_state()
    return Accelerator(
        mixed_precision=precision,
        gradient_accumulation_steps=recipe.grad_accum,
        cpu=force_cpu,
        kwargs_handlers=handlers,
    )


class Trainer:
    """``Trainer(recipe).fit()``; ``task`` may be passed in (otherwise built from ``recipe.task``)."""

    def __init__(self, recipe: Recipe, task: Task | None = None, accelerator: Accelerator | None = None):
        self.recipe = recipe
        self.accelerator = accelerator or make_accelerator(recipe)
        self.task = task or resolve_task(recipe.task)(recipe)
        self.out = Path(recipe.output_dir)
        self.is_deepspeed = self.accelerator.distributed_type == DistributedType.DEEPSPEED
        self.model: torch.nn.Module | None = None  # the bare model, set by fit()

    # ------------------------------------------------------------------ set-up
    def _resolve_resume(self) -> Path | None:
        r = self.recipe.resume_from
        existing = checkpoint.list_checkpoints(self.out)
        if r is None:
            if existing:
                raise ConfigError(
                    f"output_dir {self.out} already holds checkpoints (newest: {existing[-1][1].name}); "
                    "set resume_from=latest to continue, or choose another output_dir"
                )
            return None
        if r in ("latest", "auto"):
            full = [p for _, p in existing if (p / checkpoint.TRAINER_STATE).is_dir()]
            if not full and r == "latest":
                raise ConfigError(f"resume_from=latest: no checkpoint with trainer_state/ in {self.out}")
            return full[-1] if full else None
        path = Path(r)
        if path.resolve().parent == self.out.resolve():
            later = [p.name for s, p in existing if s > checkpoint.checkpoint_step(path)]
            if later:
                raise ConfigError(
                    f"resume_from={r}: output_dir also holds later checkpoints {later}; remove them or "
                    "resume into a fresh output_dir"
                )
        return path

    def _verify_resume(self, resume: Path) -> None:
        """The main process checks the folder's manifest (:func:`~wam.training.trainer_state.verify_manifest`)
        before any rank loads from it; every rank raises the same ``ConfigError`` if it fails."""
        acc = self.accelerator
        problem = [None]
        if acc.is_main_process:
            try:
                ck.verify_manifest(resume)
            except ConfigError as e:
                problem[0] = str(e)
        if acc.num_processes > 1:
            from accelerate.utils import broadcast_object_list

            broadcast_object_list(problem, from_process=0)
        if problem[0] is not None:
            raise ConfigError(problem[0])

    def _build_optimizer(self, model: torch.nn.Module) -> torch.optim.Optimizer:
        o = self.recipe.optim
        params = [p for p in model.parameters() if p.requires_grad]
        if not params:
            raise ValueError(f"task {self.task.name!r}: the model has no trainable parameters")
        return torch.optim.AdamW(params, lr=o.lr, betas=o.betas, eps=o.eps, weight_decay=o.weight_decay)

    def _configure_deepspeed(self) -> None:
        cfg = self.accelerator.state.deepspeed_plugin.deepspeed_config
        stage = cfg.get("zero_optimization", {}).get("stage", 0)
        if stage == 3:
            raise ValueError("DeepSpeed ZeRO-3 partitions the weights; this trainer supports ZeRO stages 0-2")
        for key in ("optimizer", "scheduler"):
            if key in cfg:
                raise ValueError(f"DeepSpeed config: remove its {key!r} section (the recipe sets it)")
        cfg["train_micro_batch_size_per_gpu"] = self.recipe.batch_size
        cfg["gradient_clipping"] = self.recipe.optim.grad_clip

    # ------------------------------------------------------------------ the loop
    def fit(self, until_step: int | None = None) -> FitResult:
        """Train to ``max_steps`` (or stop after ``until_step``, e.g. to simulate an interruption).

        The main process holds ``output_dir``'s :class:`~wam.core.writer_lock.WriterLock` throughout (a second
        ``wam-train`` into the same folder is refused, naming the first); a run that fails before writing
        anything removes the ``output_dir`` it created, so a failed start leaves no empty run folder behind.
        """
        acc = self.accelerator
        lock, created = None, False
        if acc.is_main_process:
            created = not self.out.exists()
            lock = WriterLock(self.out, "wam-train").acquire()
        try:
            return self._fit(until_step)
        except BaseException:
            if created:
                _remove_if_empty(self.out)
            raise
        finally:
            if lock is not None:
                lock.release()

    def _fit(self, until_step: int | None) -> FitResult:
        r, acc = self.recipe, self.accelerator
        if acc.is_main_process:
            self.out.mkdir(parents=True, exist_ok=True)
            ck.clean_stale_tmp(self.out)
        acc.wait_for_everyone()
        resume = self._resolve_resume()
        if resume is not None:
            self._verify_resume(resume)
        resume_state = ck.read_state(resume) if resume else None
        if resume_state and resume_state["world_size"] != acc.num_processes:
            raise ConfigError(
                f"resume_from={resume}: written by {resume_state['world_size']} processes, now "
                f"{acc.num_processes}; exact resume needs the same number"
            )

        if r.cpu_threads and acc.device.type == "cpu":
            torch.set_num_threads(r.cpu_threads)  # small models: one thread beats two on a busy machine
        set_seed(r.seed)  # identical init on every rank
        model = self.task.build_model()
        if resume is not None:
            model.load_state_dict(checkpoint.load_weights(resume), strict=True)
        if r.gradient_checkpointing:
            self.task.enable_gradient_checkpointing(model)
        with acc.main_process_first():  # one-off work (the decode check, statistics) is done and cached once
            datasets = self.task.build_datasets()
        if not isinstance(datasets, Datasets):
            raise TypeError(f"task {self.task.name!r}: build_datasets() must return a Datasets")
        optimizer = self._build_optimizer(model)
        scheduler = build_scheduler(optimizer, max_steps=r.max_steps, warmup_ratio=r.optim.warmup_ratio,
                                    schedule=r.optim.schedule, min_lr_ratio=r.optim.min_lr_ratio)
        if self.is_deepspeed:
            self._configure_deepspeed()
        engine, optimizer = acc.prepare(LossModule(model, self.task), optimizer)
        model = self.model = acc.unwrap_model(engine).model  # the bare model, kept for callers
        ema = EMA(model, r.ema.decay, r.ema.warmup) if r.ema.enabled else None

        step, position, window = 0, DataPosition(), LossWindow()
        parts = ck.TrainingState(engine, model, optimizer, scheduler, ema, window, self.is_deepspeed)
        if resume is not None:
            step = ck.load_checkpoint(acc, resume, resume_state, parts)
            position = DataPosition(resume_state["epoch"], resume_state["batch"])
        else:
            set_seed(r.seed + acc.process_index)  # training randomness differs per rank

        loader, sampler = make_loader(
            datasets.train, batch_size=r.batch_size, rank=acc.process_index, world=acc.num_processes,
            seed=r.seed, num_workers=r.num_workers, collate_fn=datasets.collate_fn,
            pin_memory=acc.device.type == "cuda", weights=datasets.train_weights)
        stream = BatchStream(loader, sampler, position)
        writers = self._writers(step) if acc.is_main_process else None
        stop = min(r.max_steps, until_step) if until_step is not None else r.max_steps
        bar = tqdm(total=r.max_steps, initial=step, disable=not acc.is_main_process, unit="step",
                   dynamic_ncols=True, desc=f"train {self.out.name}")
        global_batch = r.batch_size * r.grad_accum * acc.num_processes
        last_ckpt, record = None, {}
        t_window, steps_window = time.perf_counter(), 0
        stop_signal, interrupted = StopSignal(), False
        try:
            while step < stop:
                lr = scheduler.get_last_lr()[0]  # the rate this update uses
                grad_norm = self._train_step(engine, optimizer, stream, window, step)
                if not acc.optimizer_step_was_skipped:
                    scheduler.step()
                step += 1
                steps_window += 1
                if ema is not None:
                    ema.update(model)
                if grad_norm is not None:
                    window.add({"grad_norm": torch.as_tensor(grad_norm, device=acc.device)})
                do_eval = r.eval_every > 0 and datasets.val is not None and step % r.eval_every == 0
                if step % r.log_every == 0 or do_eval or step == r.max_steps:
                    dt = time.perf_counter() - t_window
                    record = self._log_record(window, step, lr, stream, steps_window * global_batch / dt)
                    if do_eval:
                        record.update(self._evaluate(engine, datasets))
                    if writers is not None:
                        writers.write(record)
                        bar.set_postfix(loss=f"{record['loss']:.4g}", lr=f"{record['lr']:.2e}",
                                        samples_s=f"{record['samples_per_s']:.1f}")
                    t_window, steps_window = time.perf_counter(), 0
                due = step % r.save_every == 0 or step == r.max_steps
                interrupted = stop_signal.agreed(acc)
                if due or interrupted:
                    last_ckpt = ck.save_checkpoint(acc, self.task, r, step, stream.position, parts, writers)
                bar.update(1)
                if interrupted:
                    if acc.is_main_process:
                        bar.write(f"stopped by signal after step {step}: saved {last_ckpt}; "
                                  "continue with resume_from=latest")
                    break
        finally:
            stop_signal.restore()
            bar.close()
            stream.close()
            if writers is not None:
                writers.close()
        acc.wait_for_everyone()
        return FitResult(step, last_ckpt, record, interrupted)

    def _train_step(self, engine, optimizer, stream: BatchStream, window: LossWindow, step: int) -> Any:
        """``grad_accum`` micro-batches and one optimizer update; returns the global grad norm."""
        acc, r = self.accelerator, self.recipe
        grad_norm = None
        for _ in range(r.grad_accum):
            batch = to_device(stream.next(), acc.device)
            with acc.accumulate(engine):
                losses = engine(batch)
                _check_losses(losses, self.task.name, step)
                acc.backward(losses["loss"])
                if acc.sync_gradients:
                    max_norm = r.optim.grad_clip if r.optim.grad_clip > 0 else math.inf
                    grad_norm = acc.clip_grad_norm_(engine.parameters(), max_norm)
                optimizer.step()
                optimizer.zero_grad(set_to_none=True)
            window.add(losses, 1.0 / r.grad_accum)
        window.count += 1
        return grad_norm

    def _log_record(self, window: LossWindow, step: int, lr: float, stream: BatchStream,
                    samples_per_s: float) -> dict[str, Any]:
        means = window.reduce(self.accelerator)
        window.clear()
        bad = {k: v for k, v in means.items() if not math.isfinite(v) and k != "grad_norm"}
        if bad:
            raise FloatingPointError(f"non-finite losses in the steps up to {step}: {bad}")
        pos = stream.position
        return {"step": step, **means, "lr": lr,
                "epoch": pos.epoch + pos.batch / stream.sampler.batches_per_epoch,
                "samples_per_s": samples_per_s}

    @torch.no_grad()
    def _evaluate(self, engine, datasets: Datasets) -> dict[str, float]:
        """Mean validation losses over ``eval_batches`` batches per rank, with a fixed noise seed."""
        acc, r = self.accelerator, self.recipe
        saved = ck.capture_rng()
        set_seed(r.seed + EVAL_SEED_OFFSET + acc.process_index)
        loader, _ = make_loader(datasets.val, batch_size=r.batch_size, rank=acc.process_index,
                                world=acc.num_processes, seed=r.seed, num_workers=0,
                                collate_fn=datasets.collate_fn, shuffle=False)
        window = LossWindow()
        engine.eval()
        try:
            for i, batch in enumerate(loader):
                if i >= r.eval_batches:
                    break
                window.add(engine(to_device(batch, acc.device)))
                window.count += 1
        finally:
            engine.train()
            ck.restore_rng(saved)
        return {f"val/{k}": v for k, v in window.reduce(acc).items()}

    def _writers(self, step: int) -> RunWriters:
        lg = self.recipe.logging
        return RunWriters(self.out, step, tensorboard=lg.tensorboard, wandb=lg.wandb,
                          wandb_project=lg.wandb_project, run_name=lg.run_name or self.out.name,
                          config=self.recipe.to_dict())

def _remove_if_empty(folder: Path) -> None:
    """Remove ``folder`` when it holds no file but its writer lock (empty sub-folders aside)."""
    if folder.is_dir() and not any(p.is_file() and p.name != LOCK_NAME for p in folder.rglob("*")):
        shutil.rmtree(folder, ignore_errors=True)


def _check_losses(losses: Any, task: str, step: int) -> None:
    if not isinstance(losses, dict) or "loss" not in losses:
        keys = sorted(losses) if isinstance(losses, dict) else type(losses).__name__
        raise TypeError(f"task {task!r}: compute_losses must return a dict with a 'loss' entry, got {keys}")
    for k, v in losses.items():
        if not (isinstance(v, torch.Tensor) and v.ndim == 0):
            shape = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
            raise TypeError(f"task {task!r}: loss {k!r} at step {step} must be a scalar tensor, got {shape}")
