"""The oracle's skills one at a time on the real simulator (one init state each, no rendering)."""

import numpy as np
import pytest

from eval.libero_env import LiberoEnv
from eval.oracle import Controller
from eval.oracle.articulation import is_door, swing_door_shut
from eval.scene import Scene

pytestmark = pytest.mark.sim


def _run(env, skill, cap: int) -> int:
    """Step ``env`` with ``skill``'s actions until it ends (at most ``cap`` steps); the steps taken."""
    for n, action in enumerate(skill):
        if n >= cap:
            raise AssertionError(f"the skill took more than {cap} steps")
        env.step(action)
    return n + 1


def test_swing_door_shut_closes_the_open_microwave():
    """libero_10 9 starts with the microwave door open about 90 degrees; the push shuts it."""
    env = LiberoEnv("libero_10", 9, cameras=())
    try:
        env.reset(0)
        scene = Scene(env)
        conjunct = ("close", "microwave_1")
        assert is_door(scene, "microwave_1") and not is_door(scene, "white_yellow_mug_1")
        assert not scene.dom._eval_predicate(list(conjunct))
        steps = _run(env, swing_door_shut(Controller(scene), conjunct), cap=300)
        assert scene.dom._eval_predicate(list(conjunct)), f"door still open after {steps} steps"
    finally:
        env.close()


def test_oracle_opens_the_implicit_drawer_and_puts_the_bowl_inside():
    """libero_goal 3 ("open the top drawer and put the bowl inside") has no ``open`` conjunct: the plan
    opens the drawer first (and drags the bowl from under it), within the suite's 300-step cap."""
    from eval.episode import run_episode
    from eval.oracle import OraclePolicy
    from eval.oracle.planner import MAKE_ROOM, plan_steps
    from eval.progress import ProgressTracker
    from wam.core.execution import Sync

    env = LiberoEnv("libero_goal", 3, cameras=())
    try:
        env.reset(0)
        steps = plan_steps(Scene(env), env.language)
        assert [c[0] for _, c in steps] == [MAKE_ROOM, "open", "in"]
        result = run_episode(env, OraclePolicy(), Sync(), 0, tracker=ProgressTracker(env))
    finally:
        env.close()
    assert result.success and result.error is None and result.episode_progress == 1.0
    assert result.steps <= env.max_steps


def test_the_bowl_is_dragged_out_from_under_the_drawer_so_that_its_lift_is_free():
    """libero_goal 3, init state 5: a drag that only frees a rim pinch leaves the bowl half under the
    drawer, which the lift then knocks it against and out of the pinch (the second grasp came too late
    for the 300-step cap). The drag takes the bowl's footprint out from under the open drawer."""
    from eval.episode import run_episode
    from eval.oracle import OraclePolicy
    from eval.oracle.articulation import drawer_sweep
    from eval.progress import ProgressTracker
    from wam.core.execution import Sync

    bowl, region = "akita_black_bowl_1", "wooden_cabinet_1_top_region"
    env = LiberoEnv("libero_goal", 3, cameras=())
    try:
        env.reset(5)
        scene = Scene(env)
        k0, k1 = (b[:2] for b in drawer_sweep(scene, region))
        lo, hi = scene.box(bowl)
        assert np.all(lo[:2] < k1) and np.all(hi[:2] > k0)  # the case: it starts under the drawer's sweep
        result = run_episode(env, OraclePolicy(), Sync(), 5, tracker=ProgressTracker(env))
    finally:
        env.close()
    assert result.success and result.error is None and result.steps <= env.max_steps


def test_a_bowl_in_a_drawer_is_grasped_where_the_outer_finger_has_room_and_never_dragged():
    """libero_spatial 4 (the bowl in the open top drawer), init state 1: every rim pose reads as blocked
    (the drawer's walls, the cabinet over its back), so the plan must not drag the bowl, and the pinch
    goes where the outer finger is free (measured outward from the bowl's centre on every side)."""
    from eval.oracle.grasp import grasp_plan
    from eval.oracle.pick_place import free_grasp

    env = LiberoEnv("libero_spatial", 4, cameras=())
    try:
        env.reset(1)
        scene = Scene(env)
        bowl = "akita_black_bowl_1"
        assert scene.rests_on_slide(bowl)
        assert list(free_grasp(Controller(scene), bowl)) == []  # no drag: not a single action
        point, _ = grasp_plan(scene, bowl)
        lo, hi = scene.box(bowl)
        out = np.array([*(point - 0.5 * (lo + hi))[:2], 0.0])
        outer = point + 0.05 * out / np.linalg.norm(out)
        assert scene.surface_height(outer[:2], exclude={bowl}, radius=0.012) < lo[2] + 0.005
        env.reset(0)
        assert not Scene(env).rests_on_slide("akita_black_bowl_2")  # the other bowl, on the cabinet top
    finally:
        env.close()


def test_oracle_puts_the_bowl_level_into_a_barely_wide_enough_drawer_and_shuts_it():
    """libero_10 3 ("put the black bowl in the bottom drawer of the cabinet and close it"), init state 1:
    the open drawer is free from above over only ~11 cm (its front wall, the middle drawer's handle)
    for a 10.7 cm bowl. The rim pinch holds on the first grasp (the fingers close to under 2 mm on
    the thin rim), the bowl goes in the middle of the gap, level on the drawer's floor (not tilted on
    its front wall), and the drawer then shuts."""
    from eval.episode import run_episode
    from eval.oracle import OraclePolicy
    from eval.progress import ProgressTracker
    from wam.core.execution import Sync

    bowl, region = "akita_black_bowl_1", "white_cabinet_1_bottom_region"
    env = LiberoEnv("libero_10", 3, cameras=())
    grips, inside = [], []

    def record(rec):
        grips.append(float(rec.action[6]))
        inside.append(bool(env.domain._eval_predicate(["in", bowl, region])))

    try:
        result = run_episode(env, OraclePolicy(), Sync(), 1, tracker=ProgressTracker(env), on_step=record)
        tilt = np.degrees(np.arccos(np.clip(Scene(env).mat(bowl)[2, 2], -1.0, 1.0)))
    finally:
        env.close()
    assert result.success and result.error is None and result.steps <= env.max_steps
    first_in = inside.index(True)
    closes = sum(1 for a, b in zip(grips[:first_in], grips[1:first_in], strict=False) if a < 0 < b)
    assert closes == 1, f"the bowl was grasped {closes} times before it went in"
    assert tilt < 5.0, f"the bowl lies tilted {tilt:.1f} degrees in the drawer"


def test_a_rim_pinch_that_closes_under_two_mm_still_holds_the_bowl():
    """libero_10 3, init state 2: the pinch of the black bowl's thin rim (-x side, as planned for the
    drawer) closes the fingers to under 2 mm once the bowl tips in it; ``pick`` must report it held
    (it used to read as lost, and the lifted bowl was dropped)."""
    from eval.oracle.grasp import Placement
    from eval.oracle.pick_place import open_sky_slot, pick

    bowl, region = "akita_black_bowl_1", "white_cabinet_1_bottom_region"
    env = LiberoEnv("libero_10", 3, cameras=())
    try:
        env.reset(2)
        scene = Scene(env)
        at = scene.pos(region)[:2] + open_sky_slot(scene, bowl, region)
        placement = Placement(at, scene.surface_height(at, exclude={bowl}) + 0.03)
        z0 = scene.pos(bowl)[2]
        skill = pick(Controller(scene), bowl, 0.16, placement)
        while True:
            try:
                env.step(next(skill))
            except StopIteration as stop:
                holds = stop.value
                break
        assert scene.finger_qpos[0] < 0.002  # the case: fingers nearly shut on the rim wall
        assert scene.pos(bowl)[2] > z0 + 0.10 and holds
    finally:
        env.close()


def test_a_box_beside_a_tall_carton_is_grasped_where_the_fingers_have_room():
    """libero_10 1 ("put both the cream cheese box and the butter in the basket"), init state 4: the milk
    carton stands 2.8 cm off the cream cheese box's long side, under the open finger of the plain top
    grasp (which came down on the carton's top, three times). The grasp slides along the box and turns
    15 degrees where nothing but the table is under the fingers and the hand; the episode succeeds."""
    from eval.episode import run_episode
    from eval.oracle import OraclePolicy, grasp_plan
    from eval.oracle.grasp import crowded, top_grasp
    from eval.progress import ProgressTracker
    from wam.core.execution import Sync

    box = "cream_cheese_1"
    env = LiberoEnv("libero_10", 1, cameras=())
    try:
        env.reset(4)
        scene = Scene(env)
        plain = top_grasp(scene, box)
        assert crowded(scene, *plain, box)
        point, yaw = grasp_plan(scene, box)
        assert not crowded(scene, point, yaw, box)
        result = run_episode(env, OraclePolicy(), Sync(), 4, tracker=ProgressTracker(env))
    finally:
        env.close()
    assert result.success and result.error is None


def test_a_carried_object_clears_the_thin_rim_of_a_basket():
    """libero_object 5 (the tomato sauce into the basket), init state 4: the basket's rim is a band ~1.5 cm
    wide at 13.6 cm. Wherever the carried can's footprint crosses that band, the height the gripper needs
    must clear it: sampled every 3 cm, half of the can's positions over the wall read the basket's floor,
    and the carried can pushed the basket away on half of the first attempts."""
    from eval.oracle.clearance import CLEARANCE, required_height

    env = LiberoEnv("libero_object", 5, cameras=())
    try:
        env.reset(4)
        scene = Scene(env)
        can, basket = "tomato_sauce_1", "basket_1"
        lo, hi = scene.box(can)
        half = 0.5 * (hi[:2] - lo[:2])
        hang = 0.08  # m, the can's bottom below the grip site
        centre = scene.pos(basket)[:2]
        blo, _ = scene.box(basket)
        for y in np.arange(blo[1] - half[1], blo[1] + 0.03, 0.002):  # the can's centre across the near wall
            xy = np.array([centre[0], y])
            dense = [
                scene.ray_down(xy + np.array([dx, dy]), exclude={can})
                for dx in np.linspace(-half[0], half[0], 31)
                for dy in np.linspace(-half[1], half[1], 31)
            ]
            rim = max(dense)
            need = required_height(scene, xy, 0.0, carried=can, carried_offset=np.zeros(2), hang=hang)
            assert need >= rim + hang + CLEARANCE - 0.01, f"can at y={y:.3f}: needs {need:.3f}, rim {rim:.3f}"
    finally:
        env.close()


def test_the_rim_side_of_a_pinch_does_not_flip_with_a_neighbour_brushed_at_the_place():
    """libero_spatial 2 ("the black bowl from the table centre onto the plate"), sampled scenes 1025 and
    1028: at the plate, the +y pinch's open outer finger reaches over the other bowl's rim by a few mm.
    That must not turn the pinch to the -y side (it did on a quarter of this task's scenes, and a policy
    trained on both sides closed between them, over the bowl's centre): every scene pinches +y."""
    from eval.oracle.grasp import Placement, rim_grasp

    bowl, plate = "akita_black_bowl_1", "plate_1"
    env = LiberoEnv("libero_spatial", 2, cameras=())
    try:
        for trial in (1025, 1028):
            env.reset(trial, init="sampled")
            scene = Scene(env)
            at = scene.pos(plate)[:2]
            placement = Placement(at, scene.surface_height(at, exclude={bowl}) + 0.015)
            point, yaw = rim_grasp(scene, bowl, placement)
            lo, hi = scene.box(bowl)
            assert point[1] > 0.5 * (lo[1] + hi[1]) + 0.02 and abs(yaw) < 1e-6, f"scene {trial}: {point}"
    finally:
        env.close()


def test_a_push_whose_fingers_slip_over_the_plate_rim_starts_again():
    """libero_goal 5 ("push the plate to the front of the stove"), init state 2: the fingers pressing the
    plate's floor slide over its rim after ~5 cm and wait at their aim point while the plate stays; the
    attempt must end there (nothing moves) and start again from the plate's new place, well within the
    300-step cap (it used to idle out its 120 steps twice and time out)."""
    from eval.episode import run_episode
    from eval.oracle import OraclePolicy
    from eval.progress import ProgressTracker
    from wam.core.execution import Sync

    env = LiberoEnv("libero_goal", 5, cameras=())
    try:
        result = run_episode(env, OraclePolicy(), Sync(), 2, tracker=ProgressTracker(env))
    finally:
        env.close()
    assert result.success and result.error is None and result.steps < 200


def test_the_mug_goes_into_the_low_microwave_by_its_handle_and_the_door_shuts_in_front_of_it():
    """libero_10 9 ("put the yellow and white mug in the microwave and close it"), init state 11: the
    microwave is 14.4 cm high inside and the mug 10.3 cm tall, so a top-down rim pinch cannot carry it in
    (the hand meets the ceiling). The mug goes in by its handle (set down in the mouth with the hand
    outside, then slid to the back by the gripper pointing in), and the door, open least of the 50
    init states (76 degrees), puts its free end in the hand's straight way in: the way goes round it.
    The episode succeeds within the 520-step cap. A bowl going into a drawer is not slid in."""
    from eval.episode import run_episode
    from eval.oracle import OraclePolicy
    from eval.oracle.slide_in import handle_of, needs_slide_in, slide_plan
    from eval.progress import ProgressTracker
    from wam.core.execution import Sync

    mug, region = "white_yellow_mug_1", "microwave_1_heating_region"
    env = LiberoEnv("libero_10", 9, cameras=())
    try:
        env.reset(11)
        scene = Scene(env)
        assert needs_slide_in(scene, mug, region)
        handle = handle_of(scene, mug)
        assert handle.direction[1] < -0.99  # the handle points out of the opening (-y)
        plan = slide_plan(scene, mug, region)
        assert plan is not None and (plan.detour != 0.0 or plan.advance > 0.0)  # round the door's end
        lo, hi = scene.region_box(region)
        assert np.all(plan.deep >= lo[:2]) and np.all(plan.deep <= hi[:2])
        result = run_episode(env, OraclePolicy(), Sync(), 11, tracker=ProgressTracker(env))
    finally:
        env.close()
    assert result.success and result.error is None and result.steps <= 400
    env = LiberoEnv("libero_10", 3, cameras=())
    try:
        env.reset(0)
        assert not needs_slide_in(Scene(env), "akita_black_bowl_1", "white_cabinet_1_bottom_region")
    finally:
        env.close()
