"""The stage logic of [WAM-AC] Appendix B as a pure function of per-step facts (no simulator)."""

import numpy as np
import pytest

from eval.progress import (
    ARTICULATION,
    PICK_AND_PLACE,
    PUSH,
    STAGES,
    StepFacts,
    episode_progress,
    instantaneous_stage,
    latch,
    retry_step,
    run_stages,
    subgoal_family,
)

FAR = 1.0  # m


def pnp(d_eef=FAR, d_tgt=FAR, grasp=False, holds=False) -> StepFacts:
    return StepFacts(d_src_eef=d_eef, d_src_tgt=d_tgt, grasp=grasp, holds=holds)


def test_templates_match_table_4():
    assert STAGES[PICK_AND_PLACE] == ("approach_src", "grasp_src", "approach_tgt", "done")
    assert STAGES[PUSH] == ("approach_src", "near_tgt", "done")
    assert STAGES[ARTICULATION] == ("approach", "done")


@pytest.mark.parametrize(
    ("conjunct", "instruction", "family"),
    [
        (["on", "akita_black_bowl_1", "plate_1"], "put the bowl on the plate", PICK_AND_PLACE),
        (["in", "alphabet_soup_1", "basket_1_contain_region"], "pick the soup", PICK_AND_PLACE),
        (
            ["on", "plate_1", "main_table_stove_front_region"],
            "push the plate to the front of the stove",
            PUSH,
        ),
        (["on", "plate_1", "main_table_stove_front_region"], "move the plate", PUSH),  # main_table_ target
        (["on", "box_1", "living_room_table_plate_right_region"], "Push the box right", PUSH),  # "push" start
        (
            ["on", "pudding_1", "living_room_table_plate_right_region"],
            "put the pudding right",
            PICK_AND_PLACE,
        ),
        (["open", "wooden_cabinet_1_middle_region"], "open the middle drawer", ARTICULATION),
        (["close", "microwave_1"], "close it", ARTICULATION),
        (["turnon", "flat_stove_1"], "turn on the stove", ARTICULATION),
        (["turnoff", "flat_stove_1"], "turn off the stove", ARTICULATION),
    ],
)
def test_family_assignment(conjunct, instruction, family):
    assert subgoal_family(conjunct, instruction) == family


def test_unknown_predicate_is_named():
    with pytest.raises(ValueError, match="'up'"):
        subgoal_family(["up", "bowl_1"], "lift the bowl")


def test_pick_and_place_climbs_each_stage_in_order():
    seq = [
        pnp(),
        pnp(d_eef=0.05),
        pnp(d_eef=0.01, grasp=True),
        pnp(d_eef=0.01, d_tgt=0.10, grasp=True),
        pnp(holds=True),
    ]
    maxima, seen = [0], []
    for facts in seq:
        sigma, maxima = latch([PICK_AND_PLACE], [facts], maxima)
        seen.append(maxima[0])
    assert seen == [0, 1, 2, 3, 4]


def test_thresholds_are_strict_and_overridable():
    assert instantaneous_stage(PICK_AND_PLACE, pnp(d_eef=0.0699), 0) == 1
    assert instantaneous_stage(PICK_AND_PLACE, pnp(d_eef=0.07), 0) == 0
    assert instantaneous_stage(PICK_AND_PLACE, pnp(d_eef=0.06), 0, approach_dist=0.05) == 0
    assert instantaneous_stage(PICK_AND_PLACE, pnp(grasp=True, d_tgt=0.1199), 0) == 3
    assert instantaneous_stage(PICK_AND_PLACE, pnp(grasp=True, d_tgt=0.12), 0) == 2
    assert instantaneous_stage(PICK_AND_PLACE, pnp(grasp=True, d_tgt=0.11), 0, place_dist=0.1) == 2


def test_soft_credit_predicate_alone_gives_full_credit():
    # a fast grasp the approach test never saw: the predicate credits every stage at once
    assert run_stages([PICK_AND_PLACE], [[pnp()], [pnp(holds=True)]]) == [4]
    assert run_stages([PUSH], [[StepFacts(d_src_eef=FAR, d_src_tgt=FAR, holds=True)]]) == [3]
    assert run_stages([ARTICULATION], [[StepFacts(d_src_eef=FAR, holds=True)]]) == [2]


def test_grasp_implies_approach():
    assert run_stages([PICK_AND_PLACE], [[pnp(d_eef=0.2, grasp=True)]]) == [2]


def test_strict_ordering_source_near_target_at_start_is_not_progress():
    # the source starts within d_tgt of the target and is never held: no target-approach credit
    steps = [[pnp(d_tgt=0.05)], [pnp(d_eef=0.03, d_tgt=0.05)], [pnp(d_eef=0.03, d_tgt=0.05)]]
    assert run_stages([PICK_AND_PLACE], steps) == [1]
    # push: proximity to the target counts only once the eef has approached the source
    assert run_stages([PUSH], [[StepFacts(d_src_eef=FAR, d_src_tgt=0.05)]]) == [0]
    assert run_stages([PUSH], [[StepFacts(d_src_eef=0.05, d_src_tgt=0.05)]]) == [2]


def test_flickering_grasp_keeps_target_stage():
    # grasp detected, then lost for one step while lowering near the target: M >= 2 keeps stage 3 reachable
    steps = [[pnp(d_eef=0.01, grasp=True)], [pnp(d_eef=0.01, d_tgt=0.08, grasp=False)]]
    assert run_stages([PICK_AND_PLACE], steps) == [3]
    sigma, maxima = latch([PICK_AND_PLACE], [pnp(d_eef=0.01, d_tgt=0.08)], [2])
    assert sigma == [3] and maxima == [3]
    # without a previous grasp the same facts give only the approach stage
    assert latch([PICK_AND_PLACE], [pnp(d_eef=0.01, d_tgt=0.08)], [1])[0] == [1]


def test_push_after_approach_latched():
    steps = [[StepFacts(d_src_eef=0.05, d_src_tgt=0.5)], [StepFacts(d_src_eef=0.3, d_src_tgt=0.1)]]
    assert run_stages([PUSH], steps) == [2]


def test_articulation_uses_the_target_distance_for_approach():
    assert instantaneous_stage(ARTICULATION, StepFacts(d_src_eef=0.1, holds=False), 0) == 1
    assert instantaneous_stage(ARTICULATION, StepFacts(d_src_eef=0.13, holds=False), 0) == 0


def test_latch_keeps_the_best_stage_while_the_instantaneous_one_falls_back():
    """[WAM-AC] Eq. 5: M_j(t) = max over t' <= t of sigma_j(t'). Over random facts the instantaneous stage
    does fall back (a grasp lost, the object moved away) while M never does, and the target stage of
    pick-and-place / push is reached only after the source was held / approached (strict ordering)."""
    rng = np.random.default_rng(0)
    families = [PICK_AND_PLACE, PUSH, ARTICULATION]
    maxima = [0, 0, 0]
    sigmas, latched = [], []
    for _ in range(500):
        facts = [
            StepFacts(
                d_src_eef=float(rng.uniform(0, 0.2)),
                d_src_tgt=float(rng.uniform(0, 0.3)),
                grasp=bool(rng.random() < 0.1),
                holds=bool(rng.random() < 0.01),
            )
            for _ in families
        ]
        before = list(maxima)
        sigma, maxima = latch(families, facts, maxima)
        for f, x, s, m in zip(families, facts, sigma, before, strict=True):
            assert s == instantaneous_stage(f, x, m)  # sigma is [WAM-AC] Eq. 4 given the maximum so far
        sigmas.append(sigma)
        latched.append(maxima)
    sigmas, latched = np.array(sigmas), np.array(latched)
    np.testing.assert_array_equal(latched, np.maximum.accumulate(sigmas, axis=0))
    for j, f in enumerate(families):
        assert (np.diff(sigmas[:, j]) < 0).any(), f"{f}: the instantaneous stage never fell back"
        assert sigmas[:, j].max() <= len(STAGES[f]) and sigmas[:, j].min() >= 0
    # pick-and-place: approach_tgt (3) with neither a grasp now nor a latched grasp (M >= 2) never happens
    assert instantaneous_stage(PICK_AND_PLACE, pnp(d_tgt=0.01), 1) == 0
    assert instantaneous_stage(PICK_AND_PLACE, pnp(d_tgt=0.01), 2) == 3
    assert instantaneous_stage(PUSH, StepFacts(d_src_eef=FAR, d_src_tgt=0.01), 0) == 0
    assert instantaneous_stage(PUSH, StepFacts(d_src_eef=FAR, d_src_tgt=0.01), 1) == 2
    assert 0.0 <= episode_progress(list(latched[-1]), [4, 3, 2]) <= 1.0


def test_worked_example_two_objects_in_basket_0125():
    # LONG "put both the alphabet soup and the tomato sauce in the basket": approach the first only
    families = [PICK_AND_PLACE, PICK_AND_PLACE]
    steps = [[pnp(), pnp()], [pnp(d_eef=0.04), pnp()], [pnp(d_eef=0.2), pnp()]]
    maxima = run_stages(families, steps)
    assert maxima == [1, 0]
    assert episode_progress(maxima, [4, 4]) == pytest.approx(0.125)


def test_worked_example_moka_pots_and_stove_0333():
    # LONG "put both moka pots on the stove": only the stove toggle holds
    families = [PICK_AND_PLACE, PICK_AND_PLACE, ARTICULATION]
    steps = [[pnp(), pnp(), StepFacts(d_src_eef=FAR, holds=True)]]
    maxima = run_stages(families, steps)
    assert maxima == [0, 0, 2]
    assert episode_progress(maxima, [4, 4, 2]) == pytest.approx(1 / 3)


def test_episode_progress_checks_lengths():
    with pytest.raises(ValueError, match="one stage maximum per sub-goal"):
        episode_progress([1, 2], [4])


def _retries(grasps: list[list[bool]], min_release: int = 3) -> list[int]:
    released, counts = [None] * len(grasps[0]), [0] * len(grasps[0])
    for g in grasps:
        released, retried = retry_step(released, g, min_release)
        counts = [c + int(r) for c, r in zip(counts, retried, strict=True)]
    return counts


def test_a_regrasp_after_a_release_is_a_retry_and_flicker_is_not():
    held, free = [True], [False]
    assert _retries([free] * 4 + [held] * 5) == [0]  # the first grasp is no retry
    assert _retries([held] * 3 + [free] * 2 + [held] * 3) == [0]  # 2 steps released: contact flicker
    assert _retries([held] * 3 + [free] * 3 + [held] * 3) == [1]  # 3 steps (the floor): a retry
    assert _retries([held, *[free] * 5, held, *[free] * 4, held, free, held]) == [2]
    # per sub-goal: the second source's release does not count for the first
    two = [[True, False]] * 2 + [[False, True]] * 4 + [[True, True]]
    assert _retries(two) == [1, 0]
