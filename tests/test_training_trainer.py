"""The trainer on the toy task, in process: exact resume, checkpoints, rotation, metrics, EMA, eval."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from wam.core import checkpoint_folder as checkpoint
from wam.core.schema import ConfigError
from wam.training.recipe import load_recipe
from wam.training.run_log import read_metrics
from wam.training.toy import ToyTask
from wam.training.trainer import Trainer

TOY = Path(__file__).resolve().parents[1] / "recipes" / "tiny" / "toy.yaml"


pytestmark = pytest.mark.usefixtures("one_thread")


def train(out: Path, *overrides: str, until: int | None = None, task=None):
    base = [
        f"output_dir={out}",
        "max_steps=12",
        "save_every=4",
        "log_every=1",
        "batch_size=8",
        "logging.tensorboard=false",
    ]
    recipe = load_recipe(TOY, [*base, *overrides])
    trainer = Trainer(recipe, task=task(recipe) if task else None)
    return trainer, trainer.fit(until_step=until)


def losses(out: Path) -> list[tuple[int, float, float]]:
    return [(r["step"], r["loss"], r["loss_l1"]) for r in read_metrics(out / checkpoint.METRICS)]


def weights(ckpt: Path) -> dict[str, torch.Tensor]:
    return load_file(str(ckpt / checkpoint.WEIGHTS))


def assert_same_weights(a: Path, b: Path) -> None:
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


def test_resume_is_exact_across_worker_counts(tmp_path):
    """Interrupt after step 6 (checkpoint at 4), resume 'latest': every logged loss and the final weights
    equal an uninterrupted run's, bit for bit, even with data loader workers in one run and not the other."""
    a, b = tmp_path / "a", tmp_path / "b"
    train(a, "num_workers=0")
    _, partial = train(b, "num_workers=2", until=6)
    assert partial.step == 6 and [s for s, _ in checkpoint.list_checkpoints(b)] == [4]
    assert [r[0] for r in losses(b)] == [1, 2, 3, 4, 5, 6]
    train(b, "num_workers=0", "resume_from=latest")
    assert [r[0] for r in losses(b)] == list(range(1, 13))  # steps 5, 6 rewritten, not duplicated
    assert losses(a) == losses(b)
    assert len({r[1] for r in losses(a)}) == 12  # the losses do move (dropout, jitter, updates)
    assert_same_weights(a / "checkpoint-12", b / "checkpoint-12")


def test_resume_continues_a_partial_log_window(tmp_path):
    """save_every=4, log_every=3: the window open at the checkpoint (step 4 of 6) survives the resume."""
    a, b = tmp_path / "a", tmp_path / "b"
    train(a, "log_every=3")
    train(b, "log_every=3", until=5)
    train(b, "log_every=3", "resume_from=latest")
    assert [r[0] for r in losses(a)] == [3, 6, 9, 12]
    assert losses(a) == losses(b)


def test_checkpoint_layout_and_rotation(tmp_path):
    out = tmp_path / "run"
    train(out, "keep_last=2")
    assert [s for s, _ in checkpoint.list_checkpoints(out)] == [8, 12]
    ckpt = out / "checkpoint-12"
    for name in (checkpoint.WEIGHTS, checkpoint.MODEL_CONFIG, checkpoint.NORM_STATS, checkpoint.RECIPE):
        assert (ckpt / name).is_file(), name
    ts = ckpt / checkpoint.TRAINER_STATE
    for name in ("state.json", "optimizer.pt", "scheduler.pt", "rng/rank_0.pt"):
        assert (ts / name).is_file(), name
    state = json.loads((ts / "state.json").read_text())
    assert state["step"] == 12 and state["world_size"] == 1
    assert json.loads((ckpt / checkpoint.MODEL_CONFIG).read_text())["model_type"] == "toy_mlp"
    recipe = json.loads((ckpt / checkpoint.RECIPE).read_text())
    assert recipe["output_dir"] == str(out) and recipe["model"]["hidden"] == 64
    from data.normalize import load_stats

    assert load_stats(ckpt / checkpoint.NORM_STATS)["action"].q99.shape == (7,)
    assert not list(out.glob(".checkpoint-*"))


def test_keep_old_weights_prunes_only_trainer_state(tmp_path):
    out = tmp_path / "run"
    train(out, "keep_last=1", "keep_old_weights=true")
    assert [s for s, _ in checkpoint.list_checkpoints(out)] == [4, 8, 12]
    assert not (out / "checkpoint-4" / checkpoint.TRAINER_STATE).exists()
    assert (out / "checkpoint-4" / checkpoint.WEIGHTS).is_file()
    assert (out / "checkpoint-12" / checkpoint.TRAINER_STATE).is_dir()


class FailingSaveTask(ToyTask):
    """Crashes while writing the second checkpoint."""

    saves = 0

    def save_model(self, model, folder):
        FailingSaveTask.saves += 1
        if FailingSaveTask.saves == 2:
            raise OSError("disk full (simulated)")
        super().save_model(model, folder)


def test_crash_during_save_leaves_no_partial_checkpoint(tmp_path):
    out = tmp_path / "run"
    FailingSaveTask.saves = 0
    with pytest.raises(OSError, match="disk full"):
        train(out, task=FailingSaveTask)
    assert [s for s, _ in checkpoint.list_checkpoints(out)] == [4]
    assert (out / ".checkpoint-8.tmp").is_dir()  # the half-written one, never renamed
    trainer, result = train(out, "resume_from=latest")
    assert result.step == 12 and not (out / ".checkpoint-8.tmp").exists()
    assert [r[0] for r in losses(out)] == list(range(1, 13))


def test_fresh_run_refuses_an_output_dir_with_checkpoints(tmp_path):
    out = tmp_path / "run"
    train(out, "max_steps=4")
    with pytest.raises(ConfigError, match="resume_from=latest"):
        train(out, "max_steps=4")


def test_resume_from_an_older_checkpoint_refuses_to_mix_histories(tmp_path):
    out = tmp_path / "run"
    train(out, "max_steps=8")
    with pytest.raises(ConfigError, match="later checkpoints"):
        train(out, "max_steps=8", f"resume_from={out / 'checkpoint-4'}")
    other = tmp_path / "branch"
    _, result = train(other, "max_steps=8", f"resume_from={out / 'checkpoint-4'}")
    assert result.step == 8
    assert_same_weights(out / "checkpoint-8", other / "checkpoint-8")


def test_gradient_accumulation_matches_a_larger_batch(tmp_path):
    """batch 4 x 2 micro-steps == batch 8: same samples per update, same mean loss, same updates."""
    common = ["model.dropout=0.0", "data.jitter=0.0", "max_steps=6", "save_every=6"]
    train(tmp_path / "big", *common, "batch_size=8")
    train(tmp_path / "acc", *common, "batch_size=4", "grad_accum=2")
    big, acc = losses(tmp_path / "big"), losses(tmp_path / "acc")
    assert [r[0] for r in big] == [r[0] for r in acc]
    for (_, lb, _), (_, la, _) in zip(big, acc, strict=True):
        assert la == pytest.approx(lb, rel=1e-5)
    wa, wb = weights(tmp_path / "big" / "checkpoint-6"), weights(tmp_path / "acc" / "checkpoint-6")
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-5, atol=1e-6)


def test_ema_folder_and_exact_resume_with_ema(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    train(a, "ema.enabled=true", "ema.decay=0.9")
    train(b, "ema.enabled=true", "ema.decay=0.9", until=6)
    train(b, "ema.enabled=true", "ema.decay=0.9", "resume_from=latest")
    ema = a / "checkpoint-12" / checkpoint.EMA
    assert (ema / checkpoint.MODEL_CONFIG).is_file() and (ema / checkpoint.RECIPE).is_file()
    assert_same_weights(ema, b / "checkpoint-12" / checkpoint.EMA)
    raw, avg = weights(a / "checkpoint-12"), weights(ema)
    assert any(not torch.equal(raw[k], avg[k]) for k in raw)
    train(tmp_path / "c", "max_steps=4", until=4)
    with pytest.raises(FileNotFoundError, match="without EMA"):
        train(tmp_path / "c", "max_steps=8", "ema.enabled=true", "resume_from=latest")


def test_validation_loss_is_logged_and_deterministic(tmp_path):
    out = tmp_path / "run"
    train(out, "eval_every=4", "eval_batches=2", "optim.lr=1e-12", "optim.warmup_ratio=0.0")
    recs = [r for r in read_metrics(out / checkpoint.METRICS) if "val/loss" in r]
    assert [r["step"] for r in recs] == [4, 8, 12]
    # lr ~ 0: the weights barely move, the fixed evaluation seed gives the same validation loss
    assert recs[0]["val/loss"] == pytest.approx(recs[-1]["val/loss"], rel=1e-6)


def test_lr_follows_warmup_then_cosine(tmp_path):
    out = tmp_path / "run"
    train(out, "max_steps=20", "save_every=20", "optim.warmup_ratio=0.1", "optim.lr=1.0e-3")
    lrs = [r["lr"] for r in read_metrics(out / checkpoint.METRICS)]
    assert lrs[0] == pytest.approx(1e-3 / 3) and lrs[1] == pytest.approx(2e-3 / 3)  # warm-up over 2 steps
    assert lrs[2] == pytest.approx(1e-3)
    assert all(x >= y for x, y in zip(lrs[2:], lrs[3:], strict=False))  # cosine: non-increasing
    assert lrs[-1] < 1e-5


class NoLossTask(ToyTask):
    def compute_losses(self, model, batch):
        return {"mse": super().compute_losses(model, batch)["loss"]}


def test_task_without_loss_key_is_a_clear_error(tmp_path):
    with pytest.raises(TypeError, match=r"task 'toy_mlp'.*'loss'.*\['mse'\]"):
        train(tmp_path / "run", task=NoLossTask)


class NaNTask(ToyTask):
    def compute_losses(self, model, batch):
        out = super().compute_losses(model, batch)
        return {**out, "loss": out["loss"] * float("nan")}


def test_non_finite_loss_stops_training(tmp_path):
    with pytest.raises(FloatingPointError, match="non-finite losses in the steps up to 1"):
        train(tmp_path / "run", task=NaNTask)


def test_metrics_file_drops_a_torn_last_line_on_resume(tmp_path):
    out = tmp_path / "run"
    train(out, until=6)
    with open(out / checkpoint.METRICS, "a") as f:
        f.write('{"step": 7, "loss": 0.')  # a crash mid-write
    train(out, "resume_from=latest")
    assert [r[0] for r in losses(out)] == list(range(1, 13))
    shutil.rmtree(out)


def test_bf16_autocast_and_gradient_checkpointing_errors(tmp_path):
    _, result = train(tmp_path / "bf16", "mixed_precision=bf16", "max_steps=4")
    assert result.step == 4 and all(np.isfinite(r[1]) for r in losses(tmp_path / "bf16"))
    with pytest.raises(ValueError, match="gradient_checkpointing: task 'toy_mlp': model ToyMLP offers"):
        train(tmp_path / "gc", "gradient_checkpointing=true")


def test_resume_auto_starts_fresh_or_continues(tmp_path):
    out = tmp_path / "run"
    _, first = train(out, "resume_from=auto", until=5)  # nothing to resume: a fresh start
    assert first.step == 5
    _, second = train(out, "resume_from=auto")  # continues from checkpoint-4
    assert second.step == 12 and [r[0] for r in losses(out)] == list(range(1, 13))
    with pytest.raises(ConfigError, match="resume_from=latest: no checkpoint"):
        train(tmp_path / "empty", "resume_from=latest")


def test_sigterm_saves_the_current_step_and_resume_matches(tmp_path):
    """A pre-emption notice mid-run: checkpoint of that very step, exit 143, then an exact resume."""
    import os
    import signal
    import subprocess
    import sys
    import time

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "run"
    args = [
        f"output_dir={out}",
        "max_steps=400",
        "save_every=1000",
        "log_every=1",
        "batch_size=8",
        "logging.tensorboard=false",
    ]
    env = {k: v for k, v in os.environ.items() if not k.startswith("ACCELERATE_")} | {"OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, str(root / "scripts" / "train.py"), str(TOY), *args],
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    metrics = out / checkpoint.METRICS
    deadline = time.monotonic() + 120
    while not (metrics.is_file() and metrics.read_text().count("\n") >= 3) and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err[-2000:]
    [(step, _)] = checkpoint.list_checkpoints(out)
    assert 3 <= step < 400
    train(out, *args[1:], "resume_from=latest")
    train(tmp_path / "ref", *args[1:])
    assert losses(out) == losses(tmp_path / "ref")


def test_resume_refuses_a_folder_the_trainer_did_not_write_or_that_changed(tmp_path):
    """Resuming unpickles the trainer state, so the folder must match the manifest written at save time."""
    out = tmp_path / "run"
    train(out, "max_steps=8", until=4)
    ckpt = out / "checkpoint-4"
    manifest = json.loads((ckpt / checkpoint.TRAINER_STATE / checkpoint.MANIFEST).read_text())
    on_disk = sorted(str(p.relative_to(ckpt)) for p in ckpt.rglob("*") if p.is_file())
    assert sorted(manifest["files"]) == [f for f in on_disk if not f.endswith(checkpoint.MANIFEST)]
    assert "trainer_state/optimizer.pt" in manifest["files"] and checkpoint.WEIGHTS in manifest["files"]

    def resume_from(folder: Path, name: str):
        shutil.rmtree(tmp_path / name, ignore_errors=True)
        shutil.copytree(folder, tmp_path / name / "checkpoint-4")
        return train(tmp_path / name, "max_steps=8", "resume_from=latest")

    changed = tmp_path / "changed"
    shutil.copytree(ckpt, changed)
    with open(changed / checkpoint.TRAINER_STATE / "optimizer.pt", "ab") as f:
        f.write(b"\0")
    with pytest.raises(ConfigError, match=r"optimizer\.pt changed since the checkpoint was saved"):
        resume_from(changed, "r1")
    extra = tmp_path / "extra"
    shutil.copytree(ckpt, extra)
    (extra / checkpoint.TRAINER_STATE / "payload.pt").write_bytes(b"not written by the trainer")
    with pytest.raises(ConfigError, match=r"did not write: \['trainer_state/payload.pt'\]"):
        resume_from(extra, "r2")
    foreign = tmp_path / "foreign"
    shutil.copytree(ckpt, foreign)
    (foreign / checkpoint.TRAINER_STATE / checkpoint.MANIFEST).unlink()
    with pytest.raises(ConfigError, match="not a checkpoint this trainer wrote"):
        resume_from(foreign, "r3")
    _, result = resume_from(ckpt, "r4")  # the untouched folder resumes, moved: the paths are relative
    assert result.step == 8


def test_cpu_threads_sets_torch_threads_for_the_run(tmp_path):
    before = torch.get_num_threads()
    want = 1 if before != 1 else 2
    try:
        train(tmp_path / "run", "max_steps=2", f"cpu_threads={want}")
        assert torch.get_num_threads() == want
    finally:
        torch.set_num_threads(before)
