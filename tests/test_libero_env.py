"""eval.libero_env on the real LIBERO simulator: protocol, determinism, rendering, state, errors."""

import numpy as np
import pytest

from eval.libero_env import SETTLE_ACTION, SETTLE_STEPS, LiberoEnv, episode_seed, state_vector
from eval.suites import MAX_STEPS, init_states, resolve_tasks, task_spec

pytestmark = pytest.mark.sim

ACTIONS = [np.array([0.6, -0.4, -0.3, 0.0, 0.0, 0.2, 1.0 if i > 10 else -1.0]) for i in range(25)]


def plain_episode(env_cls, suite: str, task_id: int, trial: int, seed: int = 7, **kwargs):
    """LIBERO's own protocol in a freshly built env: seed, reset, init state, 10 settle steps, ACTIONS."""
    env = env_cls(bddl_file_name=task_spec(suite, task_id).bddl_file, **kwargs)
    env.seed(episode_seed(seed, trial))
    env.reset()
    env.set_init_state(init_states(suite, task_id)[trial])
    for _ in range(SETTLE_STEPS):
        obs, *_ = env.step(SETTLE_ACTION)
    observations = [obs]
    for a in ACTIONS:
        observations.append(env.step(a)[0])
    state = env.get_sim_state().copy()
    env.close()
    return observations, state


@pytest.fixture(scope="module")
def long8():
    """libero_10 task 8 without cameras: the task whose hard resets LIBERO makes order-dependent."""
    env = LiberoEnv("libero_10", 8, cameras=())
    yield env
    env.close()


def run(env: LiberoEnv, trial: int):
    obs = [env.reset(trial)]
    for a in ACTIONS:
        obs.append(env.step(a)[0])
    return obs, env.get_sim_state()


def test_episodes_equal_a_fresh_env_whatever_ran_before(long8):
    from libero.libero.envs.env_wrapper import ControlEnv

    kw = dict(has_offscreen_renderer=False, use_camera_obs=False)
    fresh = {t: plain_episode(ControlEnv, "libero_10", 8, t, **kw)[1] for t in (1, 3)}
    for trial in (3, 1, 3):  # order and repetition must not matter
        _, state = run(long8, trial)
        np.testing.assert_array_equal(state, fresh[trial])


def test_rendered_images_are_the_plain_protocols_rotated_upright():
    from libero.libero.envs.env_wrapper import OffScreenRenderEnv

    env = LiberoEnv("libero_spatial", 0, cameras=("agentview", "wrist"), image_size=(64, 96))
    try:
        mine, _ = run(env, 2)
    finally:
        env.close()
    plain, _ = plain_episode(
        OffScreenRenderEnv,
        "libero_spatial",
        0,
        2,
        camera_names=["agentview", "robot0_eye_in_hand"],
        camera_heights=64,
        camera_widths=96,
    )
    assert mine[0].images["agentview"].shape == (64, 96, 3) and mine[0].images["wrist"].dtype == np.uint8
    for ours, theirs in zip(
        mine, plain, strict=True
    ):  # incl. the first frame, rendered on the last settle step
        np.testing.assert_array_equal(ours.images["agentview"], theirs["agentview_image"][::-1, ::-1])
        np.testing.assert_array_equal(ours.images["wrist"], theirs["robot0_eye_in_hand_image"][::-1, ::-1])
        np.testing.assert_array_equal(ours.state, state_vector(theirs))


def test_no_camera_env_builds_no_renderer_and_gives_the_8d_state(long8):
    assert long8.domain.has_offscreen_renderer is False
    obs = long8.reset(0)
    assert obs.images == {}
    assert obs.state.shape == (8,) and obs.state.dtype == np.float32
    eef = long8.sim.data.site_xpos[long8.domain.robots[0].eef_site_id]
    np.testing.assert_allclose(obs.state[:3], eef, atol=2e-3)  # robosuite samples 2 substeps early
    assert 0.0 < obs.state[6] < 0.05 and -0.05 < obs.state[7] < 0.0  # open fingers
    assert obs.task == "put both moka pots on the stove" and obs.step == 0
    spatial = task_spec(
        "libero_spatial", 0
    )  # the dataset wording, not the BDDL's "pick the akita black bowl..."
    assert (
        spatial.language
        == "pick up the black bowl between the plate and the ramekin and place it on the plate"
    )


def test_modify_state_runs_after_settling_and_the_observation_follows(long8):
    seen = {}

    def lift_pot(env: LiberoEnv) -> None:
        seen["timestep"] = env.domain.timestep
        joint = env.domain.get_object("moka_pot_1").joints[-1]
        qpos = env.sim.data.get_joint_qpos(joint).copy()
        qpos[0] += 0.05
        env.sim.data.set_joint_qpos(joint, qpos)
        seen["x"] = qpos[0]

    long8.reset(4, modify_state=lift_pot)
    assert seen["timestep"] == SETTLE_STEPS
    body = long8.domain.obj_body_id["moka_pot_1"]
    assert long8.sim.data.body_xpos[body][0] == pytest.approx(seen["x"], abs=1e-9)


def test_step_caps_and_bad_ids_are_named(long8):
    assert MAX_STEPS == {
        "libero_spatial": 220,
        "libero_object": 280,
        "libero_goal": 300,
        "libero_10": 520,
        "libero_90": 400,
    }
    assert long8.max_steps == 520 and long8.n_init_states == 50
    with pytest.raises(ValueError, match="unknown LIBERO suite 'libero_foo'"):
        task_spec("libero_foo", 0)
    with pytest.raises(ValueError, match="unknown task id 10 for suite 'libero_goal'"):
        resolve_tasks("libero_goal", [0, 10])
    with pytest.raises(ValueError, match="trial 50 out of range"):
        long8.reset(50)
    with pytest.raises(ValueError, match=r"action must have shape \(7,\)"):
        long8.step(np.zeros(6))
    with pytest.raises(ValueError, match="unknown camera"):
        LiberoEnv("libero_10", 8, cameras=("front",))
    assert len(resolve_tasks("libero_90", None)) == 90
