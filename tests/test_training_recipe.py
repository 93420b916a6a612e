"""Recipe schema, YAML loading, overrides and validation: every error names its key and source."""

from __future__ import annotations

from pathlib import Path

import pytest

from wam.core.schema import ConfigError
from wam.training.cli import main as cli_main
from wam.training.recipe import build_recipe, load_recipe, parse_overrides

ROOT = Path(__file__).resolve().parents[1]
TOY = ROOT / "recipes" / "tiny" / "toy.yaml"

TOY_TASK = "wam.training.toy:ToyTask"


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_toy_recipe_loads_typed():
    r = load_recipe(TOY, ["output_dir=/tmp/x", "optim.lr=3e-4", "optim.betas=[0.9,0.95]", "seed=7"])
    assert r.optim.lr == 3e-4 and isinstance(r.optim.lr, float)
    assert r.optim.betas == (0.9, 0.95) and r.seed == 7 and r.output_dir == "/tmp/x"
    assert r.model.hidden == 64 and r.data.n_samples == 256  # task-typed sections
    assert type(r.model).__name__ == "ToyModelConfig"
    with pytest.raises(AttributeError):
        r.seed = 1  # frozen


def test_yaml_1e_minus_5_reads_as_a_number(tmp_path):
    f = write(tmp_path / "r.yaml", f"task: {TOY_TASK}\noutput_dir: o\nmax_steps: 1\noptim:\n  lr: 1e-5\n")
    assert load_recipe(f).optim.lr == 1e-5


@pytest.mark.parametrize(
    ("override", "pattern"),
    [
        ("max_step=3", r"unknown key 'max_step' \(did you mean 'max_steps'\?\)"),
        ("optim.lrr=1", r"unknown key 'optim.lrr' \(did you mean 'optim.lr'\?\)"),
        ("model.hiden=3", r"unknown key 'model.hiden' \(did you mean 'model.hidden'\?\)"),
        ("max_steps=ten", r"max_steps must be an integer, got 'ten'"),
        ("optim.lr=fast", r"optim.lr must be a number, got 'fast'"),
        ("gradient_checkpointing=maybe", r"gradient_checkpointing must be true or false"),
        ("mixed_precision=fp8", r"mixed_precision must be one of \['fp32', 'bf16', 'fp16'\]"),
        ("optim.betas=[0.9]", r"optim.betas must have 2 items, got 1"),
        ("optim.warmup_ratio=1.5", r"optim: warmup_ratio must lie in \[0, 1\)"),
        ("max_steps=0", r"recipe: max_steps must be > 0"),
        ("cpu_threads=-1", r"recipe: cpu_threads must be >= 0"),
        ("model.dropout=2", r"model: dropout must lie in \[0, 1\)"),
        ("optim=3", r"optim must be a mapping"),
        ("max_steps", r"override 'max_steps' is not of the form key=value"),
        ("max_steps.x=1", r"'max_steps' is not a section"),
    ],
)
def test_bad_values_name_the_key(override, pattern):
    with pytest.raises(ConfigError, match=pattern) as e:
        load_recipe(TOY, [override])
    assert "command line" in str(e.value)


def test_unknown_key_in_a_file_names_the_file(tmp_path):
    f = write(tmp_path / "r.yaml", f"task: {TOY_TASK}\noutput_dir: o\nmax_steps: 1\nlog_evry: 3\n")
    with pytest.raises(ConfigError, match=rf"{f}: unknown key 'log_evry' \(did you mean 'log_every'\?\)"):
        load_recipe(f)


def test_missing_required_key_and_unknown_task(tmp_path):
    with pytest.raises(ConfigError, match="missing required key 'max_steps'"):
        load_recipe(write(tmp_path / "a.yaml", f"task: {TOY_TASK}\noutput_dir: o\n"))
    with pytest.raises(ConfigError, match="missing required key 'task'"):
        load_recipe(write(tmp_path / "b.yaml", "output_dir: o\nmax_steps: 1\n"))
    unknown = r"task: unknown policy type 'nope'; registered: \[.*'world_action_model'"
    with pytest.raises(ConfigError, match=unknown):
        load_recipe(write(tmp_path / "c.yaml", "task: nope\noutput_dir: o\nmax_steps: 1\n"))


def test_missing_input_paths_are_named(tmp_path):
    with pytest.raises(ConfigError, match=r"data.path = '/no/such/dataset' \(dir not found\)"):
        load_recipe(TOY, ["data.path=/no/such/dataset"])
    with pytest.raises(ConfigError, match=r"resume_from = '/no/ckpt' \(not a checkpoint folder"):
        load_recipe(TOY, ["resume_from=/no/ckpt"])
    assert load_recipe(TOY, ["data.path=/no/such/dataset"], check_paths=False).data.path == "/no/such/dataset"
    assert load_recipe(TOY, ["resume_from=latest"]).resume_from == "latest"


def test_bad_yaml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="recipe file not found"):
        load_recipe(tmp_path / "none.yaml")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_recipe(write(tmp_path / "bad.yaml", "task: [toy\n"))
    with pytest.raises(ConfigError, match="must be a mapping of keys"):
        load_recipe(write(tmp_path / "list.yaml", "- 1\n- 2\n"))


def test_base_chain_merges_and_detects_loops(tmp_path):
    base = f"task: {TOY_TASK}\noutput_dir: o\nmax_steps: 5\n" + "optim: {lr: 0.1, eps: 1.0e-6}\n"
    write(tmp_path / "base.yaml", base)
    r = load_recipe(write(tmp_path / "child.yaml", "base: base.yaml\noptim:\n  lr: 0.2\n"))
    assert r.optim.lr == 0.2 and r.optim.eps == 1e-6 and r.max_steps == 5
    write(tmp_path / "x.yaml", "base: y.yaml\n")
    write(tmp_path / "y.yaml", "base: x.yaml\n")
    with pytest.raises(ConfigError, match="loops back"):
        load_recipe(tmp_path / "x.yaml")


def test_override_values_are_yaml():
    assert parse_overrides(["a=1", "b=null", "c=[1, 2]", "d=x=y", "e="]) == [
        ("a", 1), ("b", None), ("c", [1, 2]), ("d", "x=y"), ("e", "")]


def test_recipe_round_trips_through_its_dict():
    r = load_recipe(TOY, ["output_dir=o", "ema.enabled=true"])
    assert build_recipe(r.to_dict()) == r


def test_cli_dry_run_and_exit_status(tmp_path, capsys):
    assert cli_main([str(TOY), "output_dir=o", "max_steps=3", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "max_steps: 3" in out and f"task: {TOY_TASK}" in out
    assert cli_main([str(TOY), "optim.lrr=1"]) == 2
    assert "unknown key 'optim.lrr'" in capsys.readouterr().err
