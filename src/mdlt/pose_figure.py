"""`mdlt show-pose`: a picture of a dance's skeleton beside the UR3 in its retargeted pose."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mdlt.data.motion import Motion
from mdlt.fileio import atomic_path
from mdlt.retarget import (
    RIGHT_ELBOW,
    RIGHT_HAND,
    RIGHT_SHOULDER,
    RIGHT_WRIST,
    RetargetConfig,
    base_frames,
    joints_and_angles,
)
from mdlt.robot import RobotConfig, Ur3
from mdlt.robot.ur3 import DH_A, DH_D
from mdlt.skeleton import SMPL_PARENTS

# The right arm's joints, shoulder to hand, highlighted in the picture.
_RIGHT_ARM_JOINTS = (RIGHT_SHOULDER, RIGHT_ELBOW, RIGHT_WRIST, RIGHT_HAND)


def _arm_at_ur3_lengths(pose: np.ndarray) -> np.ndarray:
    """The human arm (24, 3 joints in the base frame) drawn over the robot: (3, 2, 3) segments from the
    UR3 shoulder, each in the human segment's direction at the UR3 link's length."""
    lengths = (-DH_A[1], -DH_A[2], DH_D[4])
    points = [np.array([0.0, 0.0, DH_D[0]])]
    for (a, b), length in zip(zip(_RIGHT_ARM_JOINTS, _RIGHT_ARM_JOINTS[1:]), lengths):
        direction = pose[b] - pose[a]
        points.append(points[-1] + length * direction / np.linalg.norm(direction))
    return np.stack([points[:-1], points[1:]], axis=1)


def _draw_skeleton(ax, pose: np.ndarray, centre: np.ndarray, half: float) -> None:
    """The SMPL skeleton (24, 3) on a 3-D axis, the right arm red, in a cube of side 2·half around centre."""
    for child, parent in enumerate(SMPL_PARENTS):
        if parent < 0:
            continue
        arm = child in _RIGHT_ARM_JOINTS[1:]
        ax.plot(*pose[[parent, child]].T, color="tab:red" if arm else "0.35", lw=3 if arm else 1.8)
    ax.scatter(*pose[list(_RIGHT_ARM_JOINTS)].T, color="tab:red", s=12)
    ax.set(xlim=centre[0] + (-half, half), ylim=centre[1] + (-half, half), zlim=centre[2] + (-half, half))
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()


def write_pose_figure(
    motion: Motion,
    frames: Sequence[int],
    out: str | Path,
    config: RetargetConfig = RetargetConfig(),
    robot_config: RobotConfig | None = None,
) -> Path:
    """A PNG with, per frame, the human skeleton (right arm red) above the UR3 in the retargeted pose.

    Both are drawn in the robot base frame (origin at the right shoulder, z0 up the spine) from the
    same viewpoint; the UR3 panel overlays the human arm, scaled to the UR3's link lengths, in red.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robot_config = robot_config or RobotConfig()
    frames = [int(f) for f in frames]
    bad = [f for f in frames if not 0 <= f < motion.n_frames]
    if not frames or bad:
        raise ValueError(f"{motion.name}: frames {bad or frames} outside 0..{motion.n_frames - 1}")
    joints, hand, angles, report = joints_and_angles(motion, config)
    if report:
        warnings.warn(report, stacklevel=2)
    if hand is not None:
        joints[:, RIGHT_HAND] = hand
    angles = angles[frames]
    base = base_frames(joints[frames])
    local = np.einsum("nij,nki->nkj", base, joints[frames] - joints[frames, RIGHT_SHOULDER][:, None])
    with Ur3(robot_config) as robot:
        images = robot.render(angles, segments=[_arm_at_ur3_lengths(pose) for pose in local], robot_alpha=0.55)

    render = robot_config.render
    times = motion.frame_times()
    fig = plt.figure(figsize=(2.8 * len(frames), 6.2))
    low, high = local.min(axis=(0, 1)), local.max(axis=(0, 1))
    centre, half = 0.5 * (low + high), 0.5 * (high - low).max()
    for col, (f, pose) in enumerate(zip(frames, local)):
        ax = fig.add_subplot(2, len(frames), col + 1, projection="3d")
        _draw_skeleton(ax, pose, centre, half)
        ax.view_init(elev=-render.elevation, azim=render.azimuth + 180)  # the UR3 camera's viewpoint
        ax.set_title(f"frame {f}, t = {times[f]:.2f} s", fontsize=9)
        ax = fig.add_subplot(2, len(frames), len(frames) + col + 1)
        ax.imshow(images[col])
        ax.set_axis_off()
        q = np.degrees(angles[col])
        ax.set_title("UR3  q1..q4 = " + ", ".join(f"{v:.0f}°" for v in q), fontsize=8)
    fig.suptitle(
        f"{motion.name}: dancer (right arm red) and UR3 (the dancer's arm at UR3 link lengths in red)", fontsize=10
    )
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return Path(out)
