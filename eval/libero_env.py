"""A LIBERO task ([LIBERO]) as an environment: the evaluation protocol in one place.

:class:`LiberoEnv` wraps LIBERO's ``ControlEnv`` (no renderer, when the policy needs no camera) or
``OffScreenRenderEnv`` (EGL) for one task, and implements the episode protocol every number in this
project uses:

1. ``env.seed(episode_seed(seed, trial))`` (``seed * 10000 + trial``), ``env.reset()``;
2. ``set_init_state(init_states[trial])`` -- trial *i* uses LIBERO's fixed init state *i*;
3. 10 settle steps of ``[0, 0, 0, 0, 0, 0, -1]`` (objects start a few cm above their supports);
4. optionally ``modify_state(env)`` -- a hook for heuristic DAgger ([Chi0]; perturb object poses, the gripper
   ...) that runs after settling; the observation is regenerated after it;
5. policy steps, at most the suite's cap (``MAX_STEPS``: spatial 220, object 280, goal 300,
   libero_10 520, libero_90 400); ``step`` returns ``done = True`` on the env's own success check.

Episodes are order-independent and reproducible: an episode is bit-identical to one run in a freshly
built env, whatever ran before it in this env (measured: ``tests/test_libero_env.py``). Two LIBERO
details make that need care, both handled in :meth:`LiberoEnv.reset`: (a) a hard reset reloads the
model and appends another copy of each articulation sampler to a list that grows with every reset,
so the draw count -- and the fixtures' random placement -- depends on how many resets came before; (b)
a soft reset keeps the gripper's rate-limited command (``gripper.current_action``) from the previous
episode. We hard-reset once when the env is built (as a fresh env does on its first reset), then
soft-reset every episode and zero the gripper command. Soft resets also cost 3-30 ms instead of
0.2-0.7 s, and ``sim`` is never rebuilt, so objects bound to it stay valid.

Observations are :class:`wam.core.policy_interface.Observation`: ``images`` maps ``"agentview"`` / ``"wrist"``
to
``(H, W, 3) uint8`` arrays rotated 180 degrees to upright, rendered only for the cameras asked for (at
``image_size = (H, W)``); ``state`` is ``(8,) float32``: eef position (m, world frame), eef
orientation as axis-angle (rad), the two gripper finger joint positions (m).

Live-state access for privileged code (tracker, oracle, data collection): ``env.control_env`` is
LIBERO's ``ControlEnv``; ``env.domain`` its BDDL domain env (``sim``, ``obj_body_id``,
``object_sites_dict``, ``parsed_problem``, ``_check_grasp``, ``_eval_predicate``); ``env.sim`` the
robosuite ``MjSim``. ``get_sim_state()`` / ``set_sim_state(flat)`` save and restore the flattened
MuJoCo state (``(1 + nq + nv,) float64``, the init-state format).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from eval.environment_state import EnvironmentStateReader
from eval.suites import TaskSpec, init_states, task_spec
from wam.core.policy_interface import ACTION_DIM, CAMERAS, STATE_DIM, Observation

#: Our camera names -> robosuite camera names.
ROBOSUITE_CAMERA = {"agentview": "agentview", "wrist": "robot0_eye_in_hand"}
SETTLE_STEPS = 10
SETTLE_ACTION = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
DEFAULT_SEED = 7
#: LIBERO's OSC_POSE controller (robosuite's ``output_max``): an action moves the eef by
#: ``OSC_POS_SCALE * a[:3]`` m and turns it by the rotation vector ``OSC_ROT_SCALE * a[3:6]`` rad.
OSC_POS_SCALE, OSC_ROT_SCALE = 0.05, 0.5
#: ``reset(init=...)``: LIBERO's fixed init state ``trial``, or a scene drawn by the task's own samplers.
INIT_MODES = ("fixed", "sampled")
ARM_INIT_NOISE = 0.02  # rad, std of the arm joints around home in LIBERO's init states (robosuite default)
#: robosuite observables the protocol needs besides the cameras; the rest are disabled (speed).
_STATE_OBSERVABLES = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")


def episode_seed(seed: int, trial: int) -> int:
    """The RNG seed of episode ``trial`` under run seed ``seed`` (it places LIBERO's fixtures)."""
    return int(seed) * 10_000 + int(trial)


def state_vector(obs: dict) -> np.ndarray:
    """The 8-D state ``(8,) float32`` from a robosuite observation dict (see module docstring)."""
    from robosuite.utils.transform_utils import quat2axisangle

    quat = np.array(obs["robot0_eef_quat"], dtype=np.float64)
    return np.concatenate([obs["robot0_eef_pos"], quat2axisangle(quat), obs["robot0_gripper_qpos"]]).astype(
        np.float32
    )


class LiberoEnv:
    """One LIBERO task with the evaluation protocol (see the module docstring).

    Args:
        suite, task_id: which task (validated; ``ValueError`` names a bad one).
        cameras: subset of ``("agentview", "wrist")`` to render; ``()`` builds no renderer at all.
        image_size: ``(height, width)`` of each rendered camera, pixels.
        environment_state: fill ``Observation.environment_state`` / ``environment_objects`` with the
            privileged scene state (:mod:`eval.environment_state`) in every observation.
    """

    def __init__(
        self,
        suite: str,
        task_id: int,
        cameras: Sequence[str] = CAMERAS,
        image_size: tuple[int, int] = (128, 128),
        environment_state: bool = False,
    ):
        self.spec: TaskSpec = task_spec(suite, task_id)
        bad = [c for c in cameras if c not in ROBOSUITE_CAMERA]
        if bad:
            raise ValueError(f"unknown camera(s) {bad} in cameras={tuple(cameras)}; known: {CAMERAS}")
        if len(image_size) != 2 or min(image_size) < 1:
            raise ValueError(f"image_size must be (height, width) with positive ints, got {image_size!r}")
        self.cameras: tuple[str, ...] = tuple(cameras)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self._init_states = init_states(suite, task_id)
        self.control_env = self._build()
        # The one hard reset (model reload) a fresh env does; later resets are soft, so ``sim`` and
        # everything bound to it (trackers, scenes) stay valid for the env's lifetime.
        self.control_env.reset()
        self.domain.hard_reset = False
        self._lean_observables()
        self._obs: dict = {}
        self.step_count = 0
        self.environment_state = EnvironmentStateReader(self) if environment_state else None

    # ------------------------------------------------------------------ construction
    def _build(self):
        from libero.libero.envs.env_wrapper import ControlEnv, OffScreenRenderEnv

        if not self.cameras:
            return ControlEnv(
                bddl_file_name=self.spec.bddl_file, has_offscreen_renderer=False, use_camera_obs=False
            )
        h, w = self.image_size
        return OffScreenRenderEnv(
            bddl_file_name=self.spec.bddl_file,
            camera_names=[ROBOSUITE_CAMERA[c] for c in self.cameras],
            camera_heights=h,
            camera_widths=w,
        )

    def _lean_observables(self) -> None:
        """Disable the robosuite observables nobody reads (object poses etc.); they cost ~1 ms a step."""
        keep = set(_STATE_OBSERVABLES) | {f"{ROBOSUITE_CAMERA[c]}_image" for c in self.cameras}
        for name, observable in self.domain._observables.items():
            if name not in keep:
                observable.set_enabled(False)
                observable.set_active(False)

    # ------------------------------------------------------------------ live state
    @property
    def domain(self):
        """LIBERO's BDDL domain env (``ControlEnv.env``): sim, objects, sites, goal predicates."""
        return self.control_env.env

    @property
    def sim(self):
        return self.control_env.env.sim

    @property
    def language(self) -> str:
        """The instruction policies get: LIBERO's task language (``Task.language``, from the BDDL file
        name), the string the public LIBERO datasets and evaluations use. The BDDL's own
        ``language_instruction`` (read by the progress tracker) words some tasks differently."""
        return self.spec.language

    @property
    def max_steps(self) -> int:
        return self.spec.max_steps

    @property
    def n_init_states(self) -> int:
        return len(self._init_states)

    def get_sim_state(self) -> np.ndarray:
        """Flattened MuJoCo state ``(1 + nq + nv,) float64`` (time, qpos, qvel)."""
        return self.control_env.get_sim_state().copy()

    def set_sim_state(self, flat: np.ndarray) -> Observation:
        """Set the flattened MuJoCo state, recompute derived quantities and return the observation."""
        self._obs = self.control_env.regenerate_obs_from_state(np.asarray(flat, dtype=np.float64))
        return self.observation()

    def check_success(self) -> bool:
        return bool(self.control_env.check_success())

    # ------------------------------------------------------------------ episode
    def reset(
        self,
        trial: int,
        seed: int = DEFAULT_SEED,
        modify_state: Callable[[LiberoEnv], None] | None = None,
        init_state: np.ndarray | None = None,
        init: str = "fixed",
    ) -> Observation:
        """Start episode ``trial``: seed, reset, initial state, 10 settle steps, hook.

        ``init="fixed"`` (the evaluation protocol) uses LIBERO's init state ``trial``; ``init_state``
        replaces it (still seeded by ``trial``), e.g. for a recorded DAgger start. ``init="sampled"``
        draws a fresh scene the way LIBERO drew its fixed init states: the task's own placement samplers
        under the episode seed, and the arm joints at the robot's home pose plus N(0, 0.02 rad) noise
        from the same seed (robosuite's default initialisation noise, which the fixed states show), so
        demonstrations can come from scenes no evaluation uses (any ``trial >= 0``). ``modify_state(self)``
        runs after settling and may change anything in ``self.sim``; the observation is regenerated
        (``sim.forward()``) after it.
        """
        if init not in INIT_MODES:
            raise ValueError(f"init={init!r}: expected one of {INIT_MODES}")
        if init == "fixed" and init_state is None:
            if not 0 <= trial < len(self._init_states):
                raise ValueError(
                    f"trial {trial} out of range for {self.spec.suite} task {self.spec.task_id}: "
                    f"it has {len(self._init_states)} init states (0..{len(self._init_states) - 1})"
                )
            init_state = self._init_states[trial]
        if trial < 0:
            raise ValueError(f"trial must be >= 0, got {trial}")
        env, dom = self.control_env, self.control_env.env
        env.seed(episode_seed(seed, trial))
        if init_state is None:
            self._unplace_fixtures()
        env.reset()  # soft: see the module docstring (with init="sampled", this draws the placement)
        gripper = dom.robots[0].gripper
        gripper.current_action = np.zeros(gripper.dof)
        if init_state is None:  # sampled: the arm's initialisation noise, then the same path as fixed
            init_state = self._sampled_state(episode_seed(seed, trial))
        env.set_init_state(init_state)
        self._settle()
        if modify_state is not None:
            modify_state(self)
            self._obs = env.regenerate_obs_from_state(env.get_sim_state())
        self.step_count = 0
        return self.observation()

    def _unplace_fixtures(self) -> None:
        """Put the fixtures back at the origin before a sampled placement, as a freshly loaded model has them.

        LIBERO places an object "on the stove" or "in the top drawer" at the fixture's sampled position plus
        the region site's world position rotated by the fixture's orientation: right only while the fixture
        body sits at the origin, as in the hard reset that drew LIBERO's fixed init states. After a soft reset
        the fixtures keep the previous episode's placement and such objects land far from their region.
        """
        model = self.sim.model
        ids = [model.body_name2id(f.root_body) for f in self.domain.fixtures_dict.values()]
        model.body_pos[ids] = 0.0
        model.body_quat[ids] = (1.0, 0.0, 0.0, 0.0)
        self.sim.forward()

    def _sampled_state(self, episode: int) -> np.ndarray:
        """The freshly placed scene with the arm at home + N(0, ARM_INIT_NOISE) per joint (seeded)."""
        robot = self.domain.robots[0]
        state = self.get_sim_state()
        noise = np.random.RandomState(episode).normal(0.0, ARM_INIT_NOISE, len(robot.init_qpos))
        state[1 + np.asarray(robot._ref_joint_pos_indexes)] = np.asarray(robot.init_qpos) + noise
        return state

    def _settle(self) -> None:
        """The 10 settle steps; the cameras render only on the last (rendering does not change physics).

        robosuite samples an observable once per control step, on the substep its own clock says
        (LIBERO's forced updates in reset / set_init_state leave that at substep 24 of 25). Switching a
        camera off and on restarts its clock, so on re-enabling we copy the clock of an observable that
        stayed on: the images then equal those of a plain loop that renders every settle step.
        """
        observables = self.domain._observables
        cams = [observables[f"{ROBOSUITE_CAMERA[c]}_image"] for c in self.cameras]
        for cam in cams:
            cam.set_enabled(False)
        for _ in range(SETTLE_STEPS - 1):
            self.control_env.step(SETTLE_ACTION)
        clock = observables[_STATE_OBSERVABLES[0]]
        for cam in cams:
            cam.set_enabled(True)
            cam._time_since_last_sample = clock._time_since_last_sample
            cam._sampled = clock._sampled
            cam._current_delay = clock._current_delay
        self._obs, *_ = self.control_env.step(SETTLE_ACTION)

    def step(self, action: np.ndarray) -> tuple[Observation, bool]:
        """Execute one ``(7,)`` action (OSC delta in [-1, 1], gripper -1 open / +1 close).

        Returns ``(observation after the step, done)``; ``done`` is the env's success check.
        """
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {action.shape}")
        self._obs, _, done, _ = self.control_env.step(action)
        self.step_count += 1
        return self.observation(), bool(done)

    def observation(self) -> Observation:
        """The current observation (images upright, 8-D state); ``step`` is the policy-step index."""
        images = {
            c: np.ascontiguousarray(self._obs[f"{ROBOSUITE_CAMERA[c]}_image"][::-1, ::-1])
            for c in self.cameras
        }
        state = state_vector(self._obs)
        assert state.shape == (STATE_DIM,)
        obs = Observation(images=images, state=state, task=self.language, step=self.step_count)
        if self.environment_state is not None:
            obs.environment_state = self.environment_state.read()
            obs.environment_objects = self.environment_state.names
        return obs

    def close(self) -> None:
        self.control_env.close()

    def __enter__(self) -> LiberoEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
