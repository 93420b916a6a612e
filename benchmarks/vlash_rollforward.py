"""How well the committed actions predict where the robot will be: VLASH's roll-forward on LIBERO demos.

For every frame t of a dataset's episodes and every delay d, the end-effector position d steps later against
(a) the current one (holding), (b) the nominal OSC scaling (``p + 0.05 * sum a[:3]``: the controller's
``output_max``, gain 1), (c) :func:`wam.core.osc_rollforward.roll_forward` (gain
:data:`~wam.core.osc_rollforward.OSC_POSITION_GAIN`), and (d) the least-squares gain fitted on this data, with
the mean error in mm; the orientation (held) error in degrees beside it. The recorded states are the
simulator's own, so the errors are against LIBERO.

    python benchmarks/vlash_rollforward.py datasets/state/libero_spatial --delays 1 2 4 8
"""

from __future__ import annotations

import argparse

import numpy as np

from data.features import ACTION, STATE
from data.reader import LeRobotDataset
from wam.core.osc_rollforward import OSC_POSITION_GAIN, OSC_POSITION_SCALE
from wam.core.rotation import axis_angle_to_matrix
from wam.policies.privileged_state_data import STATE_ONLY


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset")
    p.add_argument("--delays", type=int, nargs="+", default=[1, 2, 4, 8])
    args = p.parse_args()
    ds = LeRobotDataset(args.dataset, names=STATE_ONLY)
    print(f"{args.dataset}: {len(ds.episode_ids)} episodes")
    print(
        "| d | hold (mm) | nominal, gain 1 (mm) | roll_forward, gain 0.215 (mm) | fitted gain | fitted (mm) "
        "| orientation held (deg) | frames |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for d in args.delays:
        moved, commanded, turn = [], [], []
        for e in ds.episode_ids:
            s = ds.column(STATE, e).astype(np.float64)
            a = ds.column(ACTION, e).astype(np.float64)
            if len(s) <= d:
                continue
            moved.append(s[d:, :3] - s[:-d, :3])
            c = np.cumsum(np.vstack([np.zeros((1, 7)), a]), axis=0)
            commanded.append(OSC_POSITION_SCALE * (c[d : len(s)] - c[: len(s) - d])[:, :3])
            r = axis_angle_to_matrix(s[:, 3:6])
            rel = np.einsum("nij,nkj->nik", r[d:], r[:-d])  # R[t + d] R[t]^T
            turn.append(np.degrees(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))))
        y, x = np.concatenate(moved), np.concatenate(commanded)
        gain = float((x.ravel() @ y.ravel()) / (x.ravel() @ x.ravel()))

        def err(pred: np.ndarray, truth: np.ndarray = y) -> float:
            return 1000 * float(np.linalg.norm(truth - pred, axis=1).mean())

        print(
            f"| {d} | {err(0 * y):.1f} | {err(x):.1f} | {err(OSC_POSITION_GAIN * x):.1f} | {gain:.3f} | "
            f"{err(gain * x):.1f} | {np.concatenate(turn).mean():.2f} | {len(y)} |"
        )


if __name__ == "__main__":
    main()
