"""eval.episode on the real simulator: latency and staleness in the loop, recorded trajectories."""

import numpy as np
import pytest

from eval.episode import run_episode
from eval.latency import Latency
from eval.libero_env import LiberoEnv
from eval.oracle import OraclePolicy
from eval.toy_flow import ChunkFlowPolicy
from wam.core.execution import ExecutionConfigError, Sync, check_execution, make_execution

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def spatial0():
    env = LiberoEnv("libero_spatial", 0, cameras=())
    yield env
    env.close()


class SeeingPolicy:
    """Records what it sees; zero motion, gripper open; one action per query."""

    cameras = ("agentview",)
    horizon = 1

    def __init__(self):
        self.seen = []

    def reset(self, task):
        self.seen = []

    def infer(self, obs):
        self.seen.append(obs)
        chunk = np.zeros((1, 7), np.float32)
        chunk[0, 0] = 0.5 if obs.step % 4 < 2 else -0.5  # move, so that consecutive frames differ
        chunk[0, 6] = -1
        return chunk


def test_staleness_delivers_the_image_of_S_steps_earlier():
    env = LiberoEnv("libero_spatial", 0, cameras=("agentview",), image_size=(32, 32))
    try:
        policy = SeeingPolicy()
        current = []
        result = run_episode(
            env,
            policy,
            make_execution("sync"),
            0,
            on_step=lambda r: current.append(r.obs),
            max_steps=6,
            staleness=3,
        )
    finally:
        env.close()
    assert result.error is None and len(policy.seen) == 6
    distinct = {current[t].images["agentview"].tobytes() for t in range(6)}
    assert len(distinct) == 6  # the frames really change step to step
    for t, seen in enumerate(policy.seen):
        old = current[max(t - 3, 0)]
        np.testing.assert_array_equal(seen.images["agentview"], old.images["agentview"])
        np.testing.assert_array_equal(seen.state, current[t].state)  # proprioception is current


def moving(obs):
    chunk = np.zeros((6, 7), np.float32)
    chunk[:, 1] = 0.4  # +y, 2 cm per step
    chunk[:, 6] = -1
    return chunk


def test_the_simulator_keeps_stepping_while_a_query_is_in_flight(spatial0):
    policy = ChunkFlowPolicy(moving, 6)
    ex = make_execution("naive_async:execute=2")
    check_execution(ex, policy, 2)
    result = run_episode(spatial0, policy, ex, 0, max_steps=12, latency=Latency(delay=2))
    tr = result.trajectory
    assert result.error is None and result.steps == 12
    assert (
        tr["eef_pos"].shape == (13, 3) and tr["joint_pos"].shape == (13, 7) and tr["actions"].shape == (12, 7)
    )
    assert tr["query_steps"].tolist() == [0, 4, 6, 8, 10] and tr["delays"].tolist() == [2] * 5
    assert tr["chunk_id"][:4].tolist() == [-1, -1, 0, 0] and tr["chunk_index"][:6].tolist() == [
        -1,
        -1,
        0,
        1,
        2,
        3,
    ]
    assert np.all(tr["actions"][:2, :6] == 0)  # held during the first query
    moved = np.linalg.norm(np.diff(tr["eef_pos"], axis=0), axis=1)
    assert moved[:2].max() < 2e-3 and moved[4:].min() > 3e-3
    q = result.quality
    assert q["path_length"] == pytest.approx(moved.sum()) and q["jerk"] > 0 and q["energy"] > 0
    assert result.latency["delay_mean"] == 2 and result.n_queries == 5


def test_zero_latency_sync_is_the_old_loop(spatial0):
    a = run_episode(spatial0, OraclePolicy(), Sync(), 0, max_steps=40)
    b = run_episode(spatial0, OraclePolicy(), make_execution("sync:execute=1"), 0, max_steps=40)
    np.testing.assert_array_equal(a.trajectory["actions"], b.trajectory["actions"])
    assert a.trajectory["chunk_index"].tolist() == [0] * 40 and a.n_queries == 40


def test_staleness_is_refused_for_a_policy_reading_the_live_simulator(spatial0):
    with pytest.raises(ExecutionConfigError, match="staleness S=2 cannot apply to OraclePolicy"):
        run_episode(spatial0, OraclePolicy(), Sync(), 0, max_steps=5, staleness=2)


def test_a_first_chunk_too_short_for_the_delay_stops_the_episode(spatial0):
    class Undeclared:
        cameras = ()

        def reset(self, task):
            pass

        def infer(self, obs):
            return np.zeros((2, 7), np.float32)

    ex = make_execution("sync")
    with pytest.raises(ExecutionConfigError, match="delay d=2 >= chunk horizon H=2"):
        run_episode(spatial0, Undeclared(), ex, 0, max_steps=5, latency=Latency(delay=2))


def test_a_forced_drop_is_counted_as_one_retry(spatial0):
    """The oracle's own rollout re-grasps nothing; opening the gripper for 20 steps just after its grasp drops
    the bowl, which the oracle then picks up again: one retry, in the result and in metrics.json's form."""
    stages = []
    clean = run_episode(spatial0, OraclePolicy(), Sync(), 0, on_step=lambda r: stages.append(r.stages[0]))
    assert clean.success and clean.retries == [0]
    grasped = stages.index(2)

    def drop(step, action, obs):
        a = np.array(action, np.float32)
        if grasped + 5 <= step < grasped + 25:
            a[:6], a[6] = 0.0, -1.0  # stand still, gripper open
        return a

    dropped = run_episode(spatial0, OraclePolicy(), Sync(), 0, perturb=drop)
    assert dropped.success and dropped.steps > clean.steps + 20
    assert dropped.retries == [1] and dropped.to_json()["retries"] == [1]


def test_success_hold_needs_the_goal_held_for_n_consecutive_steps(spatial0):
    """[Staleness]'s criterion: with N = 10 the oracle's episode runs on until the goal has held after 10
    steps in a row (it keeps holding: nine steps past LIBERO's first success); a cap that cuts the count
    short is a failure, though its latched progress reached 1 (progress counts stages reached, not held)."""
    first = run_episode(spatial0, OraclePolicy(), Sync(), 0)
    assert first.success
    held = run_episode(spatial0, OraclePolicy(), Sync(), 0, success_hold=10)
    assert held.success and held.steps == first.steps + 9
    assert held.quality["completion_steps"] == first.steps + 9
    cut = run_episode(spatial0, OraclePolicy(), Sync(), 0, success_hold=10, max_steps=first.steps + 4)
    assert not cut.success and cut.steps == first.steps + 4 and cut.episode_progress == 1.0
    assert cut.max_stages == held.max_stages  # the goal was reached, only not held long enough
    with pytest.raises(ValueError, match="success_hold must be an integer >= 1"):
        run_episode(spatial0, OraclePolicy(), Sync(), 0, success_hold=0)
