"""Simulator tests of the data tools: collection round trip, time-scaled replay, heuristic DAgger.

Cheap ones run without rendering (the checks are about physics and the sim state); the collection
round trip renders both cameras at 64 x 64.
"""

import json

import numpy as np
import pytest

from data.collect import CollectItem, Collector, collect
from data.dagger import DaggerCollector, is_grasped
from data.features import AGENTVIEW, WRIST
from data.reader import LeRobotDataset
from data.timescale import compose_actions, plan_groups
from data.writer import DatasetWriter

pytestmark = pytest.mark.sim

SUITE, TASK = "libero_spatial", 0


@pytest.fixture(scope="module")
def env():
    from eval.libero_env import LiberoEnv

    e = LiberoEnv(SUITE, TASK, cameras=())
    yield e
    e.close()


def test_collected_episode_round_trips(tmp_path):
    col = Collector(image_size=(64, 64))
    try:
        ep = col(CollectItem(SUITE, TASK, 0))
    finally:
        col.close()
    assert ep.meta["success"] and ep.meta["stage_counts"] == [4]
    assert ep.columns["stage_index"][-1].tolist() == [4, -1, -1, -1]
    from data.collect import collection_schema

    with DatasetWriter(tmp_path / "ds", collection_schema((64, 64))) as w:
        w.add(ep)
    ds = LeRobotDataset(tmp_path / "ds")
    n = ds.length(0)
    assert n == len(ep.columns["action"]) and ds.task(0) == ep.task
    for k in ("observation.state", "action", "stage_index", "stage_max", "intervention", "episode_success"):
        np.testing.assert_array_equal(ds.column(k, 0).reshape(n, -1), ep.columns[k].reshape(n, -1))
    for key in (AGENTVIEW, WRIST):
        got = ds.frames(0, key, np.arange(n)).astype(np.int16)
        err = np.abs(got - ep.frames[key].astype(np.int16))
        assert err.mean() < 4.0 and np.percentile(err, 99) < 40, (key, err.mean())
    assert ds.row(0)["trial"] == 0 and ds.row(0)["conjuncts"] == ["on akita_black_bowl_1 plate_1"]


def _oracle_demo(env, trial, speed=1.0):
    from eval.episode import run_episode
    from eval.oracle import OraclePolicy
    from wam.core.execution import Sync

    actions, states = [], []
    res = run_episode(
        env,
        OraclePolicy(speed),
        Sync(),
        trial,
        on_step=lambda r: (actions.append(r.action), states.append(r.obs.state)),
    )
    assert res.success
    return np.stack(actions), np.stack(states)


def _replay(env, trial, actions) -> bool:
    env.reset(trial)
    done = False
    for a in actions:
        _, done = env.step(a)
        if done:
            return True
    return done


@pytest.mark.parametrize("trial", [0, pytest.param(3, marks=pytest.mark.slow)])
def test_time_scaled_oracle_demo_replayed_open_loop_reaches_the_goal(env, trial):
    actions, states = _oracle_demo(env, trial)
    assert _replay(env, trial, actions)  # the simulator is deterministic: the raw demo replays
    groups = plan_groups(actions, 3, partial=True, fingers=states[:, 6:8], eef_z=states[:, 2])
    scaled, rep = compose_actions(actions, 3, groups=groups)
    assert len(scaled) < len(actions) and rep.clipped_steps == 0 and np.abs(scaled).max() <= 1.0
    assert _replay(env, trial, scaled)
    # fixed every-3rd-frame skipping of the same demo (transport already at the controller's limit)
    # clips almost every step and loses the grasp: the reason partial skipping is the default
    uniform, rep_u = compose_actions(actions, 3)
    assert rep_u.clipped_steps > len(uniform) // 2


def test_a_slower_demonstration_time_scales_by_a_third_and_still_reaches_the_goal(env):
    """At half the controller's speed bound the free-space motion has room: K = 2 merges most of it."""
    actions, states = _oracle_demo(env, 0, speed=0.5)
    assert np.abs(actions[:, :3]).max() <= 0.5 + 1e-6
    groups = plan_groups(actions, 2, partial=True, fingers=states[:, 6:8], eef_z=states[:, 2])
    scaled, rep = compose_actions(actions, 2, groups=groups)
    assert rep.clipped_steps == 0 and len(scaled) < 0.75 * len(actions), (len(scaled), len(actions))
    assert _replay(env, 0, scaled)


def test_oracle_speed_must_be_a_fraction_of_the_bound():
    from eval.oracle import Controller

    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="speed"):
            Controller(None, speed=bad)


def _check_failure_state(env, kind, src, start_state, init_pos):
    """Independent look at the sim at the episode's first frame."""
    from eval.scene import Scene

    env.set_sim_state(np.asarray(start_state))
    sc = Scene(env)
    obj, opening = sc.pos(src), float(np.abs(sc.finger_qpos).sum())
    moved = float(np.linalg.norm((obj - init_pos)[:2]))
    assert not is_grasped(env, src)
    if kind == "misaligned_grasp":
        assert opening < 0.02  # closed on nothing
        assert abs(obj[2] - init_pos[2]) < 0.02 and moved < 0.03  # the object stayed down
        assert float(np.linalg.norm(sc.eef[:2] - obj[:2])) > 0.03  # the gripper is beside it
    elif kind == "partial_drop":
        assert opening > 0.05 and moved > 0.02 and obj[2] < init_pos[2] + 0.03
    else:
        assert moved > 0.04 and abs(obj[2] - init_pos[2]) < 0.02


KINDS = [
    "misaligned_grasp",
    pytest.param("partial_drop", marks=pytest.mark.slow),
    pytest.param("knocked_object", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("kind", KINDS)
def test_dagger_episode_starts_in_the_failure_state_and_recovers(env, kind):
    from eval.scene import Scene

    env.reset(0)
    init_pos = Scene(env).pos("akita_black_bowl_1")
    col = DaggerCollector(cameras=())
    try:
        ep = col(CollectItem(SUITE, TASK, 0, kind))
    finally:
        col.close()
    assert not isinstance(ep, str), ep
    meta = ep.meta
    assert meta["failure_type"] == kind and meta["failure_state"]["kind"] == kind
    assert all(v for k, v in meta["failure_state"].items() if k.startswith("ok_"))
    assert ep.columns["intervention"].all() and set(ep.columns["failure_type"]) == {kind}
    _check_failure_state(env, kind, "akita_black_bowl_1", meta["start_state"], init_pos)
    assert meta["success"], f"{kind}: the oracle did not recover ({meta['episode_progress']})"
    assert ep.columns["stage_index"][-1][0] == 4


@pytest.mark.parametrize(
    ("suite", "task"),
    [("libero_object", 0), ("libero_spatial", 3)],  # on the floor plane; knocked off a cookie box
)
def test_knocked_object_lands_on_a_free_flat_spot(suite, task):
    from data.dagger import FailureInjector, item_rng, source_object
    from eval.libero_env import LiberoEnv
    from eval.scene import Scene

    env = LiberoEnv(suite, task, cameras=())
    try:
        env.reset(0)
        sc = Scene(env)
        src = source_object(env)
        start = sc.pos(src)
        assert np.isfinite(sc.floor_height)
        inj = FailureInjector("knocked_object", item_rng(CollectItem(suite, task, 0, "knocked_object"), 0))
        inj(env)
        assert all(v for k, v in inj.facts.items() if k.startswith("ok_")), inj.facts
        obj, (lo, hi) = sc.pos(src), sc.box(src)
        assert np.linalg.norm((obj - start)[:2]) >= 0.04
        for other in env.domain.obj_body_id:
            if other == src:
                continue
            olo, ohi = sc.box(other)
            overlap = np.all(np.minimum(hi, ohi) - np.maximum(lo, olo) > 0.005)
            assert not overlap, f"{src} overlaps {other}"
        joint = env.domain.get_object(src).joints[-1]
        assert np.abs(env.sim.data.get_joint_qvel(joint)).max() < 0.1  # settled
    finally:
        env.close()


@pytest.mark.slow
def test_collect_cli_two_workers_and_resume(tmp_path):
    out = tmp_path / "col"
    items = [CollectItem(SUITE, TASK, t) for t in range(2)]
    s = collect(items, out, workers=2, image_size=(64, 64), progress=False)
    assert s["written"] == 2
    again = collect(
        items + [CollectItem(SUITE, TASK, 2)], out, workers=1, image_size=(64, 64), progress=False
    )
    assert again["already_done"] == 2 and again["written"] == 1
    ds = LeRobotDataset(out)
    assert sorted(ds.row(e)["trial"] for e in ds.episode_ids) == [0, 1, 2]
    assert json.loads((out / "meta/info.json").read_text())["total_episodes"] == 3


def test_standard_dagger_the_learner_drives_and_the_oracle_labels(tmp_path):
    """With a learner that never moves (``zero``) driving, the robot stays put while every recorded action
    is the oracle's correction toward the goal; the episode is recorded as made otherwise."""
    from data.collect import expand_items

    out = tmp_path / "dagger"
    items = expand_items([SUITE], [TASK], range(1000, 1001), init="sampled")
    s = collect(items, out, cameras=(), executor="zero", max_steps=30, progress=False)
    assert s["written"] == 1 and s["failed"] == 1  # a learner that never moves does not succeed
    ds = LeRobotDataset(out, names=None, check_videos=False)
    e = ds.episode_ids[0]
    assert ds.row(e)["executor"] == "zero" and ds.row(e)["policy"] == "oracle"
    labels, eef = ds.column("action", e), ds.column("observation.state", e)[:, :3]
    assert np.abs(labels[:, :3]).max() > 0.3  # the oracle asks to move, every step of the way
    assert np.abs(eef - eef[0]).max() < 0.01  # but the learner's zero commands ran: the arm stayed put
    again = collect(items, out, cameras=(), executor="zero", max_steps=30, progress=False)
    assert again["already_done"] == 1  # the same making is skipped; the oracle driving is another episode
    driven = collect(items, out, cameras=(), max_steps=30, progress=False)
    assert driven["already_done"] == 0 and driven["beside_other_makings"] == 1
    with pytest.raises(ValueError, match="action_noise .* or executor .*, not both"):
        collect(items, out, executor="zero", action_noise=0.3, progress=False)


def test_dagger_cli_draws_sampled_scenes_without_cameras(tmp_path):
    """``wam-data dagger --init sampled --cameras none``: recoveries away from the fixed init states (the
    test set), at simulator speed."""
    from data.cli import main

    out = tmp_path / "recoveries"
    args = ["dagger", "--suites", SUITE, "--tasks", str(TASK), "--episodes", "1", "--first-trial", "4000"]
    args += ["--init", "sampled", "--cameras", "none", "--failures", "knocked_object", "--max-steps", "20"]
    assert main([*args, "--out", str(out)]) == 0
    ds = LeRobotDataset(out, names=None, check_videos=False)
    row = ds.row(ds.episode_ids[0])
    assert row["init"] == "sampled" and row["trial"] == 4000 and row["failure_type"] == "knocked_object"
    assert not ds.schema.video_keys
