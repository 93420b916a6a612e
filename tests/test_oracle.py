"""The scripted oracle and the live ProgressTracker on the real simulator."""

import numpy as np
import pytest

from eval.episode import run_episode
from eval.libero_env import LiberoEnv
from eval.oracle import OPEN, Controller, OraclePolicy
from eval.progress import ProgressTracker
from eval.scene import Scene
from wam.core.execution import Sync

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def spatial0():
    env = LiberoEnv("libero_spatial", 0, cameras=())
    yield env
    env.close()


def test_oracle_succeeds_and_progress_is_one_exactly_on_success(spatial0):
    tracker = ProgressTracker(spatial0)
    dom = spatial0.domain
    geoms = dom.get_object("akita_black_bowl_1").contact_geoms
    rows = []

    def record(rec):
        fast = tracker.grasp(tracker._grasp_geoms[0])
        slow = dom._check_grasp(gripper=dom.robots[0].gripper, object_geoms=geoms)
        rows.append((rec.done, tracker.all_done, tracker.episode_progress, fast, slow, rec.maxima[0]))

    result = run_episode(spatial0, OraclePolicy(), Sync(), 0, tracker=tracker, on_step=record)
    assert result.success and result.error is None and result.steps < spatial0.max_steps
    assert result.episode_progress == 1.0 and result.max_stages == [4]
    done, all_done, progress, fast, slow, maxima = zip(*rows, strict=True)
    assert done[-1] and not any(done[:-1])  # the rollout halts at the first success
    assert all_done[-1] and not any(all_done[:-1])  # progress reaches 1 on that step, not before
    assert all(p < 1.0 for p in progress[:-1])
    assert fast == slow  # the vectorised fingerpad test is LIBERO's test, step by step
    assert any(fast) and set(maxima) == {0, 1, 2, 3, 4}  # every stage was seen, in order
    assert list(maxima) == sorted(maxima)


class ReachOnly:
    """Hovers with open fingers 5 cm above the bowl's centre: reaches, never grasps."""

    cameras = ()

    def attach(self, env):
        self.scene = Scene(env)
        self.ctl = Controller(self.scene)

    def reset(self, task):
        pass

    def infer(self, obs):
        target = self.scene.pos("akita_black_bowl_1") + np.array([0.0, 0.0, 0.05])
        return self.ctl.action(target, OPEN)[None].astype(np.float32)


def test_a_policy_that_only_reaches_gets_exactly_the_approach_stage(spatial0):
    result = run_episode(spatial0, ReachOnly(), Sync(), 1, max_steps=60)
    assert result.error is None and not result.success
    assert result.max_stages == [1]
    assert result.episode_progress == pytest.approx(0.25)


def test_oracle_solves_an_object_suite_task():
    env = LiberoEnv("libero_object", 3, cameras=())
    try:
        result = run_episode(env, OraclePolicy(), Sync(), 0)
    finally:
        env.close()
    assert result.success and result.episode_progress == 1.0 and result.max_stages == [4]


@pytest.mark.parametrize(("suite", "task_id"), [("libero_goal", 0), ("libero_goal", 7)])
def test_oracle_solves_articulation_tasks(suite, task_id):
    """The drawer (slide_drawer) and stove-knob (turn_knob) skills, init state 0."""
    env = LiberoEnv(suite, task_id, cameras=())
    try:
        result = run_episode(env, OraclePolicy(), Sync(), 0, tracker=ProgressTracker(env))
    finally:
        env.close()
    assert result.success and result.error is None and result.episode_progress == 1.0
    assert result.max_stages == [2]


ORACLE_TASKS = [("libero_spatial", t) for t in range(10)] + [("libero_object", t) for t in range(10)]


@pytest.mark.slow
@pytest.mark.parametrize(("suite", "task_id"), ORACLE_TASKS)
def test_oracle_solves_90_percent_of_all_50_init_states(suite, task_id):
    env = LiberoEnv(suite, task_id, cameras=())
    try:
        tracker = ProgressTracker(env)
        results = [run_episode(env, OraclePolicy(), Sync(), i, tracker=tracker) for i in range(50)]
    finally:
        env.close()
    assert all(r.error is None for r in results)
    assert all((r.episode_progress == 1.0) == r.success for r in results)
    assert sum(r.success for r in results) >= 45
