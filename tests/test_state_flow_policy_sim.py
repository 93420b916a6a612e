"""The privileged-state policy end to end on the real simulator: scene state, sampled scenes, collection
without cameras, training through the common trainer, and one closed loop that must succeed."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from data.collect import collect, expand_items
from data.features import ENVIRONMENT_OBJECTS, ENVIRONMENT_STATE, Schema, libero_features
from data.lerobot_layout import DatasetError
from data.reader import LeRobotDataset
from data.writer import DatasetWriter, Episode
from eval.libero_env import LiberoEnv
from eval.policy_specs import check_policy_tasks
from wam.core.policy_interface import ENV_STATE_FIELDS

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env():
    e = LiberoEnv("libero_spatial", 0, cameras=(), environment_state=True)
    yield e
    e.close()


def test_environment_state_reads_the_live_scene(env):
    obs = env.reset(0)
    rows, names = obs.environment_state, obs.environment_objects
    assert rows.shape == (len(names), len(ENV_STATE_FIELDS)) and "plate_1" in names
    dom = env.domain
    for i, name in enumerate(names):
        np.testing.assert_allclose(rows[i, :3], dom.sim.data.body_xpos[dom.obj_body_id[name]], atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(rows[i, 3:7]), 1.0, atol=1e-5)
    # the cabinet's drawer slides are its joint fields: move one and read it back
    cab = names.index("wooden_cabinet_1")
    joint = next(j for j in dom.get_object("wooden_cabinet_1").joints)
    addr = dom.sim.model.get_joint_qpos_addr(joint)
    dom.sim.data.qpos[addr] = -0.05
    dom.sim.forward()
    assert env.observation().environment_state[cab, 7] == pytest.approx(-0.05, abs=1e-6)


def test_sampled_scenes_are_seeded_and_not_the_fixed_ones(env):
    a = env.reset(1000, init="sampled").environment_state
    b = env.reset(1001, init="sampled").environment_state
    again = env.reset(1000, init="sampled").environment_state
    fixed = env.reset(0).environment_state
    np.testing.assert_array_equal(a, again)
    assert np.abs(a[:, :2] - b[:, :2]).max() > 0.01 and np.abs(a[:, :2] - fixed[:, :2]).max() > 0.01
    env.reset(1000, init="sampled")
    arm = env.sim.data.qpos[env.domain.robots[0]._ref_joint_pos_indexes]
    deviation = arm - np.asarray(env.domain.robots[0].init_qpos)
    assert 0 < np.abs(deviation).max() < 0.1  # robosuite-style initialisation noise, std 0.02 rad
    with pytest.raises(ValueError, match="init="):
        env.reset(0, init="random")


def test_sampled_scenes_put_objects_on_their_regions():
    """Objects placed relative to a fixture ("on the stove") land where LIBERO's own init states have them."""
    with LiberoEnv("libero_spatial", 7, cameras=(), environment_state=True) as e:
        names = e.reset(0).environment_objects
        bowl, stove = names.index("akita_black_bowl_1"), names.index("flat_stove_1")

        def offset(obs):
            return obs.environment_state[bowl, :3] - obs.environment_state[stove, :3]

        fixed = offset(e.observation())
        e.reset(3)  # a different fixed placement first: the fixtures are left where it put them
        for trial in (1000, 1001):
            assert np.abs(offset(e.reset(trial, init="sampled")) - fixed).max() < 0.06


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two oracle demonstrations of libero_spatial task 0 from init states 0 and 1, without cameras."""
    out = tmp_path_factory.mktemp("state") / "demos"
    summary = collect(expand_items(["libero_spatial"], [0], range(2)), out, cameras=(), progress=False)
    assert summary["written"] == 2
    return out


def test_collection_without_cameras_records_the_scene(demos):
    ds = LeRobotDataset(demos, names=None)
    assert not ds.schema.video_keys and ENVIRONMENT_STATE in ds.schema.features
    info = json.loads((demos / "meta" / "info.json").read_text())
    assert info["features"][ENVIRONMENT_STATE]["info"]["fields"] == list(ENV_STATE_FIELDS)
    e = ds.episode_ids[0]
    names = ds.row(e)[ENVIRONMENT_OBJECTS]
    assert "akita_black_bowl_1" in names and ds.row(e)["init"] == "fixed"
    flat = ds.column(ENVIRONMENT_STATE, e)
    assert flat.shape[1] == 16 * len(ENV_STATE_FIELDS) and not flat[:, len(names) * 10 :].any()


def test_overfit_two_demos_and_replay_the_closed_loop(demos, tmp_path):
    from eval.runner import EvalConfig, evaluate
    from wam.training.cli import main as wam_train

    run = tmp_path / "run"
    rc = wam_train(
        [
            "recipes/state/libero_spatial.yaml",
            f"data.path={demos}",
            f"output_dir={run}",
            "max_steps=400",
            "save_every=400",
            "eval_every=0",
            "log_every=100",
            "batch_size=64",
            "data.val_episodes=0",
            "optim.lr=1e-3",
            "optim.warmup_ratio=0.02",
            "model.expert_layers=2",
            "model.dim=96",
        ]
    )
    assert rc == 0
    ckpt = run / "checkpoint-400"
    provenance = json.loads((ckpt / "provenance.json").read_text())  # the scenes its data started from
    assert provenance["episodes"] == 2
    assert provenance["scenes"] == {"libero_spatial/0": {"fixed": [0, 1], "sampled": {}}}
    replay = EvalConfig(policy=str(ckpt), suites=("libero_spatial",), tasks=(0,), trials=1,
                        out=str(tmp_path / "ev"), execution="sync:8")
    with pytest.raises(ValueError, match=r"1 of the 1 scenes to evaluate are scenes its own training data "
                                         r"started from \(libero_spatial task 0 fixed trial 0"):
        evaluate(replay, show_progress=False)  # the provenance guard: init state 0 is a demonstration's
    assert not (tmp_path / "ev" / "metrics.json").exists()
    doc = evaluate(dataclasses.replace(replay, allow_training_scenes=True), show_progress=False)
    assert doc["n_errors"] == 0 and doc["config"]["scene_check"]["status"] == "overlap allowed"
    assert doc["suites"]["libero_spatial"]["success_rate"] == 1.0  # the replay of its own demonstration
    with pytest.raises(ValueError, match="not trained on"):
        check_policy_tasks(str(ckpt), [("libero_goal", 0)])
    check_policy_tasks(str(ckpt), [("libero_spatial", 0)])


def test_a_dataset_without_the_privileged_column_is_refused(tmp_path):
    from wam.policies.privileged_state_data import open_dataset

    root = tmp_path / "plain"
    with DatasetWriter(root, Schema(libero_features((32, 32)))) as w:
        n = 5
        w.add(
            Episode(
                "a task",
                {
                    k: np.zeros((n, 32, 32, 3), np.uint8)
                    for k in ("observation.images.image", "observation.images.wrist_image")
                },
                {"observation.state": np.zeros((n, 8)), "action": np.zeros((n, 7))},
            )
        )
    with pytest.raises(DatasetError, match="observation.environment_state"):
        open_dataset(str(root))


def test_perturbed_execution_keeps_the_chosen_action_as_the_label(env):
    """Noise injection (DART): the env executes ``perturb(action)``; ``on_step`` records both."""
    from data.collect import CollectItem, Collector
    from eval.episode import run_episode
    from wam.core.execution import Sync
    from wam.core.policy_interface import ZeroPolicy

    records = []
    push_x = lambda t, a, obs: np.concatenate([[0.5], a[1:]]).astype(np.float32)  # noqa: E731
    x0 = env.reset(0).state[0]
    run_episode(env, ZeroPolicy(), Sync(), 0, on_step=records.append, max_steps=10, perturb=push_x)
    assert all(r.action[0] == 0.0 and r.executed[0] == 0.5 for r in records)
    assert env.observation().state[0] > x0 + 0.05  # the arm followed the executed command
    noisy = Collector(action_noise=0.3).perturbation(CollectItem("libero_spatial", 0, 5))
    again = Collector(action_noise=0.3).perturbation(CollectItem("libero_spatial", 0, 5))
    a = np.zeros(7, np.float32)
    first, second = noisy(0, a, None), again(0, a, None)
    np.testing.assert_array_equal(first, second)  # seeded by the episode
    assert first[6] == 0.0 and np.abs(first[:3]).max() > 0
    assert Collector().perturbation(CollectItem("libero_spatial", 0, 5)) is None


def test_goal_progress_in_training_is_what_the_runner_gives_at_each_step(demos):
    """``model.goal_progress``: the dataset-side progress of frame t equals ``Observation.goal_progress`` the
    runner hands a policy at step t, on a replay of the same episode (same trial, seed, actions)."""
    from eval.episode import run_episode
    from wam.core.execution import Sync
    from wam.policies.privileged_state_data import goal_progress

    ds = LeRobotDataset(demos, names=None)
    e = ds.episode_ids[0]
    recorded = ds.column("action", e).astype(np.float32)
    expected, mask = goal_progress(ds, e)
    j = int(mask[0].sum())
    assert j == 1 and expected[0, 0] == 0.0 and expected[-1, 0] > 0.5  # libero_spatial task 0: one conjunct

    class Replay:
        cameras, environment_state, goal_progress = (), True, True

        def __init__(self):
            self.seen = []

        def reset(self, task):
            self.t = 0

        def infer(self, obs):
            self.seen.append(np.asarray(obs.goal_progress, np.float32).copy())
            self.t += 1
            return recorded[self.t - 1][None]

    policy = Replay()
    with LiberoEnv("libero_spatial", 0, cameras=(), environment_state=True) as env:
        row = ds.row(e)
        trial, seed = int(row["trial"]), int(row["seed"])
        result = run_episode(env, policy, Sync(), trial, seed, max_steps=len(recorded))
    assert result.success and len(policy.seen) == len(recorded), result.error
    np.testing.assert_allclose(np.stack(policy.seen)[:, :j], expected[:, :j])


def test_the_samples_carry_the_robot_ahead_for_vlash(demos):
    from data.features import STATE
    from wam.policies.privileged_state import Featurizer
    from wam.policies.privileged_state_data import StateChunkSource, open_dataset, scene_stats
    from wam.policies.state_flow_policy.tiny import tiny_config

    ds = open_dataset(str(demos))
    e = ds.episode_ids[0]
    stats = {STATE: ds.stats[STATE], **scene_stats([(ds, [e])])}
    from data.features import ACTION

    stats[ACTION] = ds.stats[ACTION]
    cfg = tiny_config().with_vocabulary(
        sorted(ds.row(e)[ENVIRONMENT_OBJECTS]), [ds.task(e)], [("libero_spatial", 0, ds.task(e))]
    )
    source = StateChunkSource(ds, [e], cfg, stats, window=(0, 8 + 3), robot_ahead=3)
    state = ds.column(STATE, e)
    ahead = source.arrays["robot_ahead"]
    n = len(state)
    assert ahead.shape == (n, 4, 11) and source.arrays["actions"].shape == (n, 11, 7)
    robot = Featurizer(stats).robot
    np.testing.assert_allclose(ahead[5, 3], robot(state[8]), atol=1e-6)  # the state 3 steps later
    np.testing.assert_allclose(ahead[n - 2, 3], robot(state[n - 1]), atol=1e-6)  # the last, past the end
    np.testing.assert_array_equal(ahead[:, 0], source.arrays["robot"])


@pytest.mark.parametrize(
    ("option", "execution"),
    [("model.rtc_max_delay=4", "rtc_trained:execute=4"), ("model.vlash_max_offset=4", "vlash:execute=4")],
)
def test_latency_trained_checkpoints_run_through_the_trainer_and_the_runner(
    demos, tmp_path, option, execution
):
    """Training-time RTC and VLASH through the common trainer (a few steps) and the runner under a delay."""
    from eval.runner import EvalConfig, evaluate
    from wam.training.cli import main as wam_train

    run = tmp_path / "run"
    args = ["recipes/state/libero_spatial.yaml", f"data.path={demos}", f"output_dir={run}", option]
    args += ["max_steps=20", "save_every=20", "eval_every=0", "batch_size=16", "data.val_episodes=0"]
    assert wam_train(args) == 0
    ckpt = run / "checkpoint-20"
    config = EvalConfig(policy=str(ckpt), suites=("libero_spatial",), tasks=(0,), trials=1, first_trial=5,
                        out=str(tmp_path / "ev"), execution=execution, delay=2, max_steps=24)
    doc = evaluate(config, show_progress=False)
    episode = doc["suites"]["libero_spatial"]["tasks"]["0"]["episodes"][0]
    assert episode["error"] is None and episode["steps"] == 24 and episode["n_queries"] >= 5
    with pytest.raises(ValueError, match="beyond the trained max"):
        wider = execution.replace("=4", "=6")
        later = dataclasses.replace(config, delay=5, execution=wider, out=str(tmp_path / "e5"))
        evaluate(later, show_progress=False)
