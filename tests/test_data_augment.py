"""Mirroring (involution, geometry, two-arm swap) and time scaling (composition, bounds), and the
``wam-data augment`` command end to end."""

import numpy as np
import pytest

from data.cli import main
from data.features import AGENTVIEW, ENVIRONMENT_STATE, STATE, WRIST, pack_environment_state
from data.mirror import (
    LIBERO,
    ArmLayout,
    mirror_environment_state,
    mirror_episode,
    mirror_text,
    mirror_vectors,
)
from data.reader import LeRobotDataset
from data.synthetic import decode_code, synthetic_episode, write_synthetic_dataset
from data.timescale import POS_SCALE, ROT_SCALE, compose_actions, plan_groups
from wam.core.rotation import axis_angle_to_matrix, axis_angle_to_quat, matrix_to_axis_angle, quat_to_matrix

M = np.diag([1.0, -1.0, 1.0])


def test_mirror_twice_is_identity():
    ep = synthetic_episode(3, 25)
    ep.task = "put the left bowl on the plate Right of the stove"
    back = mirror_episode(mirror_episode(ep))
    assert back.task == ep.task
    for k in ep.frames:
        np.testing.assert_array_equal(back.frames[k], ep.frames[k])
    for k in ep.columns:
        np.testing.assert_array_equal(back.columns[k], ep.columns[k])
    once = mirror_episode(ep)
    assert once.task == "put the right bowl on the plate Left of the stove"
    np.testing.assert_array_equal(once.frames[AGENTVIEW][:, :, 0], ep.frames[AGENTVIEW][:, :, -1])
    assert not np.array_equal(once.columns[STATE], ep.columns[STATE])


def test_mirror_is_the_reflection_through_the_xz_plane():
    rng = np.random.default_rng(0)
    state = rng.normal(size=(50, 8))
    m = mirror_vectors(state, LIBERO.state_arms)
    np.testing.assert_array_equal(m[:, :3], state[:, :3] * [1, -1, 1])
    for s, t in zip(state, m, strict=True):  # orientation R -> M R M exactly
        np.testing.assert_allclose(
            axis_angle_to_matrix(t[3:6]), M @ axis_angle_to_matrix(s[3:6]) @ M, atol=1e-12
        )
    np.testing.assert_array_equal(m[:, 6:8], -state[:, [7, 6]])
    action = rng.uniform(-1, 1, size=(50, 7))
    ma = mirror_vectors(action, LIBERO.action_arms)
    np.testing.assert_array_equal(ma, action * [1, -1, 1, -1, 1, -1, 1])
    # a world-frame rotation delta applied to an orientation commutes with mirroring
    r0, d = axis_angle_to_matrix(state[0, 3:6]), axis_angle_to_matrix(action[0, 3:6] * ROT_SCALE)
    mirrored_after = M @ (d @ r0) @ M
    after_mirrored = axis_angle_to_matrix(ma[0, 3:6] * ROT_SCALE) @ axis_angle_to_matrix(m[0, 3:6])
    np.testing.assert_allclose(mirrored_after, after_mirrored, atol=1e-12)


def test_the_scene_state_is_mirrored_with_the_robot():
    """Objects' positions and orientations reflect like the eef's (an unmirrored scene beside a mirrored robot
    would be a different, wrong episode): the eef-to-object offset and the relative rotation are mirrored."""
    rng = np.random.default_rng(1)
    rows = np.zeros((20, 3, 10))
    rows[..., :3] = rng.normal(size=(20, 3, 3))
    rows[..., 3:7] = axis_angle_to_quat(rng.normal(size=(20, 3, 3)))
    rows[..., 7:] = rng.uniform(size=(20, 3, 3))
    flat = pack_environment_state(rows)
    rows = flat.reshape(20, -1, 10)[:, :3]  # as stored (float32)
    m = mirror_environment_state(flat).reshape(20, -1, 10)
    np.testing.assert_array_equal(m[:, 3:], 0.0)  # empty slots stay empty
    np.testing.assert_array_equal(m[:, :3, :3], rows[..., :3] * [1, -1, 1])
    np.testing.assert_array_equal(m[:, :3, 7:], rows[..., 7:])  # joints kept
    for a, b in zip(rows.reshape(-1, 10), m[:, :3].reshape(-1, 10), strict=True):
        np.testing.assert_allclose(quat_to_matrix(b[3:7]), M @ quat_to_matrix(a[3:7]) @ M, atol=1e-6)
    np.testing.assert_array_equal(mirror_environment_state(mirror_environment_state(flat)), flat)
    ep = synthetic_episode(3, 20)
    ep.columns[ENVIRONMENT_STATE] = flat
    once = mirror_episode(ep)
    offset = lambda e: e.columns[ENVIRONMENT_STATE][:, :3] - e.columns[STATE][:, :3]  # noqa: E731
    np.testing.assert_allclose(offset(once), offset(ep) * [1, -1, 1], atol=1e-6)
    with pytest.raises(ValueError, match="not a whole number of 10-field rows"):
        mirror_environment_state(np.zeros((2, 15)))


def test_two_arm_layout_swaps_blocks():
    left, right = ArmLayout((0, 1, 2), (3, 4, 5), None, (6,)), ArmLayout((7, 8, 9), (10, 11, 12), None, (13,))
    x = np.arange(14, dtype=float)[None] + 1
    m = mirror_vectors(x, (left, right))
    np.testing.assert_array_equal(m[0, :7], [8, -9, 10, -11, 12, -13, 14])
    np.testing.assert_array_equal(m[0, 7:], [1, -2, 3, -4, 5, -6, 7])
    np.testing.assert_array_equal(mirror_vectors(m, (left, right)), x)


def test_mirror_text_whole_words_only():
    assert mirror_text("leftover right-hand Left") == "leftover left-hand Right"


def _integrate(actions):
    """OSC target kinematics: p += 0.05 a[:3], R = exp(0.5 a[3:6]) R (perfect tracking)."""
    p, r = np.zeros(3), np.eye(3)
    poses = [(p.copy(), r.copy())]
    for a in actions:
        p = p + POS_SCALE * a[:3]
        r = axis_angle_to_matrix(ROT_SCALE * a[3:6]) @ r
        poses.append((p.copy(), r.copy()))
    return poses


def test_time_scaling_composes_deltas_exactly_within_bounds():
    rng = np.random.default_rng(1)
    a = rng.uniform(-0.3, 0.3, size=(61, 7))
    a[:, 6] = np.where(np.arange(61) < 30, -1.0, 1.0)
    for k in (2, 3):
        c, rep = compose_actions(a, k)
        assert c.shape == (-(-61 // k), 7) and rep.clipped_steps == 0
        full, scaled = _integrate(a), _integrate(c)
        for i in range(len(c)):  # the pose after composed step i == the pose after original steps
            end = min((i + 1) * k, 61)
            np.testing.assert_allclose(scaled[i + 1][0], full[end][0], atol=1e-6)
            np.testing.assert_allclose(scaled[i + 1][1], full[end][1], atol=1e-6)
        np.testing.assert_array_equal(c[:, 6], a[np.minimum(np.arange(len(c)) * k + k - 1, 60), 6])
    # rotations do not commute: summing the rotation vectors would be wrong
    big = np.zeros((2, 7))
    big[0, 3], big[1, 4] = 0.9, 0.9
    c, _ = compose_actions(big, 2)
    assert not np.allclose(c[0, 3:6], big[:, 3:6].sum(0))


def test_time_scaling_respects_bounds_and_carries_the_rest():
    a = np.zeros((12, 7))
    a[:4, 0] = 0.8  # fast motion: two steps sum to 1.6 > 1
    c, rep = compose_actions(a, 2)
    assert np.abs(c).max() <= 1.0 and rep.clipped_steps == 3
    np.testing.assert_allclose(c[:, 0], [1, 1, 1, 0.2, 0, 0], atol=1e-6)  # total displacement kept
    assert rep.residual_pos_m == pytest.approx(0.0)
    a[:8, 0] = 0.8  # too fast to catch up before the end: the remainder is reported
    c, rep = compose_actions(a, 2)
    assert np.abs(c).max() <= 1.0
    assert c[:, 0].sum() + rep.residual_pos_m / POS_SCALE == pytest.approx(a[:, 0].sum())
    np.testing.assert_allclose(matrix_to_axis_angle(axis_angle_to_matrix([0, 0, 3.0])), [0, 0, 3.0])


def test_partial_frame_skipping_keeps_bounds_and_gripper_timing():
    a = np.zeros((40, 7))
    a[:, 0] = 0.2  # slow: merges up to k steps
    a[10:20, 0] = 0.9  # fast: cannot merge
    a[:25, 6], a[25:, 6] = -1.0, 1.0  # gripper closes at step 25
    groups = plan_groups(a, 3, partial=True)
    assert [s for s, _ in groups][:4] == [0, 3, 6, 9] and all(e - s == 1 for s, e in groups if 10 <= s < 20)
    assert all(e - s == 1 for s, e in groups if 25 <= s < 40)  # fingers moving after the command change
    c, rep = compose_actions(a, 3, groups=groups)
    assert rep.clipped_steps == 0 and np.abs(c).max() <= 1.0
    np.testing.assert_allclose(c[:, 0].sum(), a[:, 0].sum(), rtol=1e-6)
    # measured fingers at rest everywhere, but no eef heights: a closed gripper may be lifting or placing
    fingers = np.zeros((40, 2))
    assert all(e - s == 1 for s, e in plan_groups(a, 3, partial=True, fingers=fingers) if s >= 25)
    # with heights: lift 25-32 (+2 cm/step), carry 32-35 at 14 cm, lower 36-39 (-4 cm/step)
    z = np.zeros(40)
    z[25:33] = 0.02 * np.arange(8)
    z[33:36] = 0.14
    z[36:] = 0.14 - 0.04 * np.arange(1, 5)
    groups = plan_groups(a, 3, partial=True, fingers=fingers, eef_z=z)
    merged = [s for s, e in groups if e - s > 1 and s >= 25]
    assert merged and all(s >= 33 and e <= 38 for s, e in groups if s in merged)  # only the carry merges


def test_augment_command_end_to_end(tmp_path, capsys):
    src = tmp_path / "src"
    eps = write_synthetic_dataset(src, [30, 21, 40])
    out = tmp_path / "mirrored_x2"
    assert (
        main(["augment", "--in", str(src), "--out", str(out), "--mirror", "--time-scale", "2", "--uniform"])
        == 0
    )
    ds = LeRobotDataset(out)
    assert [ds.length(e) for e in ds.episode_ids] == [15, 11, 20]
    for e, ep in enumerate(eps):
        got = ds.frames(e, AGENTVIEW, np.arange(ds.length(e)))
        assert [decode_code(f[:, ::-1])[0] for f in got] == list(range(0, ep.length, 2))
        np.testing.assert_allclose(
            ds.column(STATE, e), mirror_vectors(ep.columns[STATE][::2], LIBERO.state_arms)
        )
        assert ds.row(e)["source_episode"] == e and ds.row(e)["time_scale"] == 2 and ds.row(e)["mirrored"]
        wrist = ds.frames(e, WRIST, [0])[0]
        assert decode_code(wrist[:, ::-1], view=1) == (0, e)
    # rerunning resumes: nothing is added twice
    assert (
        main(["augment", "--in", str(src), "--out", str(out), "--mirror", "--time-scale", "2", "--uniform"])
        == 0
    )
    assert len(LeRobotDataset(out)) == 3
    assert "wrote 0 episodes" in capsys.readouterr().out


def test_augment_skip_bad_lists_the_episode(tmp_path, capsys):
    src = tmp_path / "src"
    write_synthetic_dataset(src, [12, 14, 16], video_mb=0.0001)  # one video file per episode
    bad = LeRobotDataset(src).video_path(1, WRIST)
    bad.unlink()
    assert main(["augment", "--in", str(src), "--out", str(tmp_path / "o"), "--mirror"]) == 1
    assert f"episode 1: video file missing: {bad}" in capsys.readouterr().err
    assert main(["augment", "--in", str(src), "--out", str(tmp_path / "o"), "--mirror", "--skip-bad"]) == 0
    assert f"skipped episode 1: video file missing: {bad}" in capsys.readouterr().out
    assert [LeRobotDataset(tmp_path / "o").row(e)["source_episode"] for e in range(2)] == [0, 2]
