"""A procedural two-conjunct pick-and-place world with stage annotations, for fast tests and benchmarks.

Top-down 2-D scene in the unit square: two objects (red, yellow), two targets (dark green, dark
blue), a gripper marker (blue when open, magenta when closed). The agentview camera sees the whole
square; the wrist camera a 0.4-wide window centred on the gripper (so it sees what is near it).
Both views ``(h, w, 3) uint8`` with per-episode background tint and per-frame pixel noise.

A nominal episode does ``on(obj_0, target_0) ∧ on(obj_1, target_1)`` in order, each conjunct through the
tracker's pick-and-place stages (K = 4): approach the object, close on it, carry it to its target,
lower and release; then a few frames at the terminal stage. Stage lengths are drawn per episode
(``min_len .. max_len`` frames), so the position inside a stage is not a function of time alone.
``stage_index`` holds the semantic (instantaneous) stage of each conjunct, like a hand annotation.

A failure episode is a nominal one with an injected *partial drop* during the first carry: the
gripper opens, the object drops where it is, and the gripper carries on empty, away from it
(``failure_len`` frames; annotated stage 0 = approach again); then the *recovery*: approach, grasp,
carry and place it again, and the second conjunct as usual. Episode metadata ``failure_start`` (the
last frame still holding the object), ``failure_end`` (the last frame of the failure) and
``recovery_end`` (the frame conjunct 0 is placed again) locate the two segments (``-1`` in nominal
episodes). A recovery episode (:func:`recovery_episode`) is a failure episode cut at ``failure_end``: it
starts in the failure state and holds only the corrective demonstration, like a heuristic-DAgger
episode. Metadata also carries ``stage_counts = [4, 4]``, ``success`` and ``failure_type``
(``"none"`` / ``"partial_drop"``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from data.features import ACTION, AGENTVIEW, STAGE_INDEX, STATE, WRIST, Schema, libero_features, stage_feature
from data.writer import DatasetWriter, Episode

K_PICK_PLACE = 4
TASK = "put the red block on the green pad and then the yellow block on the blue pad"
_OBJ_COLOURS = np.array([[220, 40, 40], [230, 210, 40]], np.float32)
_TGT_COLOURS = np.array([[30, 110, 40], [30, 50, 140]], np.float32)
_OPEN, _CLOSED = np.array([60, 90, 255], np.float32), np.array([230, 60, 230], np.float32)
HIGH, LOW = 0.30, 0.05  # gripper heights (m-like units written into the state)


@dataclass
class _World:
    grip: np.ndarray  # (2,)
    z: float
    finger: float  # 1 open .. 0 closed
    objs: np.ndarray  # (2, 2)
    targets: np.ndarray  # (2, 2)
    held: int | None = None


@dataclass
class _Recorder:
    rng: np.random.Generator
    states: list[np.ndarray] = field(default_factory=list)
    worlds: list[tuple] = field(default_factory=list)
    stages: list[list[int]] = field(default_factory=list)

    def move(self, w: _World, n: int, stages: list[int], grip=None, z=None, finger=None, obj_to=None) -> None:
        """``n`` frames interpolating the gripper (and a held or pushed object) to new values."""
        g0, z0, f0 = w.grip.copy(), w.z, w.finger
        o0 = w.objs.copy()
        for i in range(1, n + 1):
            a = i / n
            a = a * a * (3 - 2 * a)  # smooth start and stop
            jitter = self.rng.normal(scale=0.004, size=2)
            w.grip = g0 + a * ((g0 if grip is None else grip) - g0) + jitter
            w.z = z0 + a * ((z0 if z is None else z) - z0)
            w.finger = f0 + a * ((f0 if finger is None else finger) - f0)
            if w.held is not None:
                w.objs[w.held] = w.grip
            if obj_to is not None:
                j, dest = obj_to
                w.objs[j] = o0[j] + a * (dest - o0[j])
            self.record(w, stages)

    def record(self, w: _World, stages: list[int]) -> None:
        self.worlds.append((w.grip.copy(), w.z, w.finger, w.objs.copy(), w.targets.copy()))
        f = 0.04 * w.finger
        self.states.append(np.array([w.grip[0], w.grip[1], w.z, 0.0, 0.0, 0.0, f, -f], np.float32))
        self.stages.append(list(stages))


def _pick_place(rec: _Recorder, w: _World, j: int, stages: list[int], lens) -> None:
    """Conjunct ``j`` through its four stages (``stages`` is updated in place)."""
    stages[j] = 0
    rec.move(w, next(lens), stages, grip=w.objs[j], z=HIGH, finger=1.0)
    stages[j] = 1
    rec.move(w, next(lens), stages, z=LOW, finger=0.0)
    w.held = j
    stages[j] = 2
    rec.move(w, next(lens), stages, grip=w.targets[j] + rec.rng.normal(scale=0.01, size=2), z=HIGH)
    stages[j] = 3
    rec.move(w, next(lens), stages, z=LOW, finger=1.0)
    w.held = None
    stages[j] = K_PICK_PLACE


def toy_episode(
    index: int,
    failure: bool = False,
    size: tuple[int, int] = (32, 32),
    min_len: int = 5,
    max_len: int = 10,
    failure_len: int = 10,
    done_frames: int = 3,
    seed: int = 0,
) -> Episode:
    """One episode of the toy world (module docstring); deterministic in ``(seed, index, failure)``."""
    rng = np.random.default_rng((seed, index, int(failure)))
    lens = iter(rng.integers(min_len, max_len + 1, size=64).tolist())
    pts = rng.uniform(0.12, 0.88, size=(5, 2))
    while min(np.linalg.norm(pts[i] - pts[j]) for i in range(5) for j in range(i)) < 0.22:
        pts = rng.uniform(0.12, 0.88, size=(5, 2))
    w = _World(grip=pts[0].copy(), z=HIGH, finger=1.0, objs=pts[1:3].copy(), targets=pts[3:5].copy())
    rec = _Recorder(rng)
    stages = [0, 0]
    rec.record(w, stages)
    meta = {"failure_start": -1, "failure_end": -1, "recovery_end": -1}
    if failure:
        stages[0] = 0
        rec.move(w, next(lens), stages, grip=w.objs[0], z=HIGH, finger=1.0)
        stages[0] = 1
        rec.move(w, next(lens), stages, z=LOW, finger=0.0)
        w.held, stages[0] = 0, 2
        part = rng.uniform(0.4, 0.8)
        rec.move(w, next(lens), stages, grip=w.objs[0] + part * (w.targets[0] - w.objs[0]), z=HIGH)
        meta["failure_start"] = len(rec.states) - 1
        w.held, stages[0] = None, 0  # dropped: back to approaching it
        rec.move(w, 2, stages, finger=1.0)
        heading = w.targets[0] - w.objs[0]
        away = np.clip(
            w.grip
            + heading / np.linalg.norm(heading) * rng.uniform(0.2, 0.35)
            + rng.normal(scale=0.05, size=2),
            0.05,
            0.95,
        )
        rec.move(w, failure_len, stages, grip=away)  # carries on, empty, away from the object
        meta["failure_end"] = len(rec.states) - 1
        _pick_place(rec, w, 0, stages, lens)
        meta["recovery_end"] = len(rec.states) - 1
    else:
        _pick_place(rec, w, 0, stages, lens)
    _pick_place(rec, w, 1, stages, lens)
    for _ in range(done_frames):
        rec.record(w, stages)
    n = len(rec.states)
    tint = rng.uniform(-15, 15, size=3)
    noise = np.random.default_rng((seed, index, int(failure), 1))
    views = {
        AGENTVIEW: np.stack([render(s, size, None, tint, noise) for s in rec.worlds]),
        WRIST: np.stack([render(s, size, 0.4, tint, noise) for s in rec.worlds]),
    }
    states = np.stack(rec.states)
    actions = np.zeros((n, 7), np.float32)
    actions[:-1, :3] = np.clip(np.diff(states[:, :3], axis=0) / 0.05, -1, 1)
    actions[:, 6] = np.where(states[:, 6] < 0.02, 1.0, -1.0)
    stage_rows = np.full((n, stage_feature().shape[0]), -1, np.int64)
    stage_rows[:, :2] = np.asarray(rec.stages)
    return Episode(
        task=TASK,
        frames=views,
        columns={STATE: states, ACTION: actions, STAGE_INDEX: stage_rows},
        meta={
            "success": True,
            "stage_counts": [K_PICK_PLACE, K_PICK_PLACE],
            "failure_type": "partial_drop" if failure else "none",
            **meta,
        },
    )


def render(
    world: tuple, size: tuple[int, int], window: float | None, tint: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """``(h, w, 3) uint8`` view of ``world``: the whole square, or a ``window``-wide square on the gripper."""
    grip, z, finger, objs, targets = world
    h, w = size
    lo = np.zeros(2) if window is None else grip - window / 2
    span = 1.0 if window is None else window
    img = np.empty((h, w, 3), np.float32)
    img[:] = 105 + tint

    def rect(centre: np.ndarray, half: float, colour: np.ndarray) -> None:
        a = (centre - half - lo) / span
        b = (centre + half - lo) / span
        x0, x1 = int(np.floor(a[0] * w)), int(np.ceil(b[0] * w))
        y0, y1 = int(np.floor(a[1] * h)), int(np.ceil(b[1] * h))
        img[max(0, y0) : max(0, min(h, y1)), max(0, x0) : max(0, min(w, x1))] = colour

    for j in range(2):
        rect(targets[j], 0.09, _TGT_COLOURS[j])
    for j in range(2):
        rect(objs[j], 0.05, _OBJ_COLOURS[j])
    colour = finger * _OPEN + (1 - finger) * _CLOSED
    rect(grip, 0.025 + 0.05 * (z - LOW), colour)  # drawn larger when high (nearer the camera)
    img += rng.normal(scale=4.0, size=img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def toy_schema(size: tuple[int, int] = (32, 32)) -> Schema:
    feats = libero_features(size)
    feats[STAGE_INDEX] = stage_feature()
    return Schema(feats)


def recovery_episode(ep: Episode) -> Episode:
    """A failure episode cut at its ``failure_end``: the corrective demonstration only (DAgger-style)."""
    cut = int(ep.meta["failure_end"])
    if cut < 0:
        raise ValueError("recovery_episode needs a failure episode (failure_end >= 0)")
    meta = {
        **ep.meta,
        "failure_start": -1,
        "failure_end": -1,
        "recovery_end": int(ep.meta["recovery_end"]) - cut,
    }
    return Episode(
        ep.task, {k: v[cut:] for k, v in ep.frames.items()}, {k: v[cut:] for k, v in ep.columns.items()}, meta
    )


def write_toy_dataset(
    root: str | Path,
    n_nominal: int,
    n_failure: int = 0,
    n_recovery: int = 0,
    size: tuple[int, int] = (32, 32),
    seed: int = 0,
    **episode_kwargs,
) -> Path:
    """A new LeRobot dataset at ``root``: ``n_nominal`` nominal, ``n_failure`` failure, then ``n_recovery``
    recovery episodes (module docstring); episode ``i`` is drawn from ``(seed, i)``."""
    root = Path(root)
    with DatasetWriter(root, toy_schema(size), resume=False) as writer:
        for i in range(n_nominal):
            writer.add(toy_episode(i, False, size, seed=seed, **episode_kwargs))
        for i in range(n_nominal, n_nominal + n_failure):
            writer.add(toy_episode(i, True, size, seed=seed, **episode_kwargs))
        for i in range(n_nominal + n_failure, n_nominal + n_failure + n_recovery):
            writer.add(recovery_episode(toy_episode(i, True, size, seed=seed, **episode_kwargs)))
    return root
