"""The runner, metrics.json, resume, bad input and the wam-eval CLI on the real simulator."""

import json

import numpy as np
import pytest
from _plot_helpers import assert_plot

from eval.cli import main
from eval.runner import EvalConfig, evaluate

pytestmark = pytest.mark.sim

# ---------------------------------------------------------------- policies for module:factory specs
STATE = {"resets": 0, "interrupt_at": None}


class Counting:
    """Zero actions; counts resets; raises KeyboardInterrupt (a user's Ctrl-C) at reset number N."""

    cameras = ()

    def reset(self, task):
        STATE["resets"] += 1
        if STATE["interrupt_at"] is not None and STATE["resets"] >= STATE["interrupt_at"]:
            raise KeyboardInterrupt

    def infer(self, obs):
        chunk = np.zeros((4, 7), dtype=np.float32)
        chunk[:, -1] = -1
        return chunk


def counting():
    return Counting()


class Misbehaving:
    """Episode k (in order): 0 fine, 1 wrong shape, 2 NaN, 3 out of range, 4 raises, 5 fine."""

    cameras = ()

    def __init__(self):
        self.episode = -1

    def reset(self, task):
        self.episode += 1

    def infer(self, obs):
        good = np.zeros((2, 7), dtype=np.float32)
        if self.episode == 1:
            return np.zeros(7, dtype=np.float32)
        if self.episode == 2 and obs.step >= 3:
            good[1, 2] = np.nan
        if self.episode == 3:
            good[0, 4] = 1.5
        if self.episode == 4 and obs.step >= 5:
            raise RuntimeError("model exploded")
        return good


def misbehaving():
    return Misbehaving()


class Shrinking:
    """Chunks of 4 actions in its first episode, of 2 afterwards; declares no horizon."""

    cameras = ()

    def __init__(self):
        self.episode = -1

    def reset(self, task):
        self.episode += 1

    def infer(self, obs):
        chunk = np.zeros((4 if self.episode == 0 else 2, 7), dtype=np.float32)
        chunk[:, -1] = -1
        return chunk


def shrinking():
    return Shrinking()


def cfg(tmp_path, **kw) -> EvalConfig:
    base = dict(
        policy="zero", suites=("libero_spatial",), tasks=(0,), trials=1, out=str(tmp_path), max_steps=10
    )
    base.update(kw)
    return EvalConfig(**base)


def test_interrupted_run_resumes_without_redoing_episodes(tmp_path):
    STATE.update(resets=0, interrupt_at=2)
    with pytest.raises(KeyboardInterrupt):
        evaluate(cfg(tmp_path, policy="test_runner:counting", trials=3), show_progress=False)
    first = json.loads((tmp_path / "metrics.json").read_text())
    assert first["n_episodes"] == 1
    STATE.update(resets=0, interrupt_at=None)
    doc = evaluate(cfg(tmp_path, policy="test_runner:counting", trials=3), show_progress=False)
    assert STATE["resets"] == 2  # only trials 1 and 2 ran
    eps = doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"]
    assert [e["trial"] for e in eps] == [0, 1, 2]
    assert eps[0] == first["suites"]["libero_spatial"]["tasks"]["0"]["episodes"][0]  # untouched
    STATE.update(resets=0)
    evaluate(cfg(tmp_path, policy="test_runner:counting", trials=3), show_progress=False)
    assert STATE["resets"] == 0  # a finished run does nothing
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]  # atomic writes leave no temp files


def test_a_different_run_in_the_same_folder_is_refused(tmp_path):
    doc = evaluate(cfg(tmp_path), show_progress=False)
    assert doc["config"]["success_hold"] == 1
    with pytest.raises(ValueError, match=r"seed: 7 there vs 8 now"):
        evaluate(cfg(tmp_path, seed=8), show_progress=False)
    with pytest.raises(ValueError, match=r"success_hold: 1 there vs 10 now"):
        evaluate(cfg(tmp_path, success_hold=10), show_progress=False)
    # a metrics.json written before the criterion was a setting meant LIBERO's own check (N = 1): it resumes
    path = tmp_path / "metrics.json"
    old = json.loads(path.read_text())
    del old["config"]["success_hold"]
    path.write_text(json.dumps(old))
    assert evaluate(cfg(tmp_path), show_progress=False)["n_episodes"] == 1


def test_bad_policy_output_is_recorded_per_episode_and_others_kept(tmp_path):
    doc = evaluate(cfg(tmp_path, policy="test_runner:misbehaving", trials=6), show_progress=False)
    task = doc["suites"]["libero_spatial"]["tasks"]["0"]
    errors = [e["error"] for e in task["episodes"]]
    assert errors[0] is None and errors[5] is None
    assert "step 0: policy returned shape (7,), expected (H, 7)" in errors[1]
    assert "step 4: policy returned NaN/inf in chunk rows [1]" in errors[2]  # queried at steps 0, 2, 4
    assert "out of range [-1, 1]: chunk[0, 4] = 1.5" in errors[3]
    assert "policy.infer at step 6 raised RuntimeError: model exploded" in errors[4]
    assert task["n_errors"] == 4 and doc["n_errors"] == 4
    assert all(not e["success"] for e in task["episodes"])
    assert task["episodes"][2]["steps"] == 4  # steps executed before the bad chunk are counted


def test_two_workers_give_the_same_episodes_as_one(tmp_path):
    one = evaluate(cfg(tmp_path / "w1", policy="oracle", trials=2, max_steps=70), show_progress=False)
    two = evaluate(
        cfg(tmp_path / "w2", policy="oracle", trials=2, max_steps=70, workers=2), show_progress=False
    )

    def key(doc):
        return [
            (e["trial"], e["max_stages"], e["episode_progress"], e["steps"], e["success"])
            for e in doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"]
        ]

    assert key(one) == key(two)
    assert any(e[1][0] >= 2 for e in key(one))  # the oracle had grasped within 70 steps: non-trivial


def test_config_validation_names_the_bad_field(tmp_path):
    with pytest.raises(ValueError, match="unknown LIBERO suite 'libero_100'"):
        cfg(tmp_path, suites=("libero_100",)).validated()
    with pytest.raises(ValueError, match="unknown task id 12"):
        cfg(tmp_path, tasks=(12,)).validated()
    with pytest.raises(ValueError, match=r"trials 0\.\.50 with init 'fixed': LIBERO has init states 0\.\.49"):
        cfg(tmp_path, trials=51).validated()
    with pytest.raises(ValueError, match=r"trials 45\.\.54 with init 'fixed'"):
        cfg(tmp_path, trials=10, first_trial=45).validated()
    assert len(cfg(tmp_path, trials=10, first_trial=5000, init="sampled").validated().episodes()) == 10
    with pytest.raises(ValueError, match="init must be one of"):
        cfg(tmp_path, init="random").validated()
    with pytest.raises(ValueError, match="success_hold must be an integer >= 1"):
        cfg(tmp_path, success_hold=0).validated()
    with pytest.raises(ValueError, match="policy 'nope'"):
        cfg(tmp_path, policy="nope").validated()
    with pytest.raises(ValueError, match="cannot import module 'no_such_module'"):
        cfg(tmp_path, policy="no_such_module:make").validated()
    with pytest.raises(ValueError, match="no model_config.json"):
        cfg(tmp_path, policy=str(tmp_path)).validated()


def test_cli_runs_then_reports(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["--policy", "zero", "--suites", "libero_spatial", "--tasks", "0", "--trials", "2"]
    assert main([*argv, "--max-steps", "5", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["n_episodes"] == 2 and doc["config"]["versions"]["mujoco"]
    spatial = doc["suites"]["libero_spatial"]
    assert set(spatial) >= {"overall_mean_progress", "success_rate", "tasks", "n_episodes"}
    sub = spatial["tasks"]["0"]["subgoals"][0]
    assert (
        sub["stages"] == ["approach_src", "grasp_src", "approach_tgt", "done"]
        and len(sub["reach_fractions"]) == 4
    )
    assert set(doc["macro_average"]) >= {"overall_mean_progress", "success_rate"}
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| run | SPATIAL SR | SPATIAL Pr |" in text and "`grasp_src`" in text
    for i, size in zip((1, 2, 3), [(396, 1100), (396, 660), (396, 660)], strict=True):
        assert_plot(out / f"table{i}.png", size)
    assert main(["--policy", "zero", "--suites", "libero_foo", "--out", str(tmp_path / "x")]) == 2
    assert "unknown LIBERO suite 'libero_foo'" in capsys.readouterr().err


# ---------------------------------------------------------------- latency, execution, trajectories
def test_latency_is_recorded_trajectories_saved_and_a_resume_must_match(tmp_path):
    run = cfg(tmp_path, trials=2, execution="naive_async:execute=3", latency_ms=90.0, save_trajectories=True)
    doc = evaluate(run, show_progress=False)
    c = doc["config"]
    assert (c["latency"], c["delay"], c["latency_ms"], c["staleness"]) == ("fixed", 2, 90.0, 0)
    assert c["execution"] == "naive_async:execute=3"
    ep = doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"][1]
    assert ep["latency"]["delay_mean"] == 2 and set(ep["quality"]) >= {"jerk", "ee_osc", "path_efficiency"}
    assert doc["suites"]["libero_spatial"]["quality"]["n"] == 2
    tr = np.load(tmp_path / "trajectories" / "libero_spatial" / "task00_trial01.npz")
    assert tr["eef_pos"].shape == (11, 3) and tr["actions"].shape == (10, 7)
    assert tr["query_steps"].tolist() == [0, 5, 8] and tr["chunk_id"][:2].tolist() == [-1, -1]
    assert not list((tmp_path / "trajectories" / "libero_spatial").glob(".*"))  # atomic: no temp files
    with pytest.raises(ValueError, match=r"delay: 2 there vs 3 now"):
        evaluate(cfg(tmp_path, trials=2, execution="naive_async:execute=3", delay=3), show_progress=False)
    with pytest.raises(ValueError, match=r"staleness: 0 there vs 1 now"):
        evaluate(
            cfg(tmp_path, trials=2, execution="naive_async:execute=3", latency_ms=90.0, staleness=1),
            show_progress=False,
        )
    # the same run spelled differently resumes (nothing to do)
    same = cfg(tmp_path, trials=2, execution="naive_async:execute=3", latency_ms=90.0, delay=2)
    again = evaluate(same, show_progress=False)
    assert again["n_episodes"] == 2


def test_execution_errors_are_named_before_any_episode_runs(tmp_path):
    # the zero policy declares horizon 8
    with pytest.raises(ValueError, match="delay d=8 >= chunk horizon H=8"):
        evaluate(cfg(tmp_path / "a", delay=8), show_progress=False)
    with pytest.raises(ValueError, match=r"rtc on ZeroPolicy: .*no flow_sampler"):
        evaluate(cfg(tmp_path / "b", execution="rtc:execute=4", delay=2), show_progress=False)
    with pytest.raises(ValueError, match=r"execute=7 outside \[2, 6\]"):
        evaluate(cfg(tmp_path / "c", execution="naive_async:execute=7", delay=2), show_progress=False)
    with pytest.raises(ValueError, match="unknown execution policy 'fast'"):
        cfg(tmp_path, execution="fast").validated()
    with pytest.raises(ValueError, match=r"naive_async: unknown key\(s\) \['s'\]"):
        cfg(tmp_path, execution="naive_async:s=2").validated()
    with pytest.raises(ValueError, match="staleness must be >= 0"):
        cfg(tmp_path, staleness=-1).validated()
    with pytest.raises(ValueError, match="staleness S=1 cannot apply to policy 'oracle'"):
        evaluate(cfg(tmp_path / "d", policy="oracle", staleness=1), show_progress=False)
    for sub in "abcd":
        assert (
            not (tmp_path / sub / "metrics.json").exists()
            or json.loads((tmp_path / sub / "metrics.json").read_text())["n_episodes"] == 0
        )


def test_a_first_chunk_that_breaks_the_execution_stops_the_run_and_keeps_finished_episodes(tmp_path):
    with pytest.raises(ValueError, match="delay d=2 >= chunk horizon H=2"):
        evaluate(cfg(tmp_path, policy="test_runner:shrinking", trials=3, delay=2), show_progress=False)
    doc = json.loads((tmp_path / "metrics.json").read_text())
    eps = doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"]
    assert [e["trial"] for e in eps] == [0] and eps[0]["error"] is None  # episode 0 ran with H = 4


def test_cli_latency_options(tmp_path, capsys):
    base = ["--policy", "zero", "--suites", "libero_spatial", "--tasks", "0", "--trials", "1", "--quiet"]
    with pytest.raises(SystemExit):
        main([*base, "--delay", "2", "--latency-ms", "100", "--out", str(tmp_path / "x")])
    assert "not allowed with argument" in capsys.readouterr().err
    assert main([*base, "--execution", "rtc", "--out", str(tmp_path / "y")]) == 2
    assert "no flow_sampler" in capsys.readouterr().err
    out = tmp_path / "z"
    argv = [
        *base,
        "--max-steps",
        "6",
        "--execution",
        "sync_discard:execute=3",
        "--delay",
        "2",
        "--staleness",
        "1",
    ]
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| z | sync_discard:execute=3 | 2 | 1 | SPATIAL |" in text
    assert main(["report", str(out)]) == 0
    assert (out / "quality.png").stat().st_size > 1000
