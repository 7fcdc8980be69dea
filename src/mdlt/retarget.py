"""Human right arm -> the first four UR3 joint angles (SPEC §4.1); see docs/retargeting.md.

Per frame, a torso frame is built directly from the shoulders and the pelvis (no chained
rotations, so no mirror and no sensitivity to how the body is tilted):

    x = unit(right shoulder - left shoulder)                       (to the dancer's right)
    y = unit(shoulder midpoint - pelvis, minus its component on x) (up the spine)
    z = x × y                                                      (out of the dancer's back)

The UR3 stands at the right shoulder with its base axes (x0, y0, z0) = (-x, z, y): z0 up the spine,
and x0 chosen so that at q1 = q2 = 0 the UR3 upper arm, which points along -x0, points out to the
dancer's right. With the UR3's standard DH parameters (SPEC §4.3) its upper arm then points along

    u(q1, q2) = Rz(q1) (-cos q2, 0, -sin q2)   in the base frame,

so q1 is the pan about the spine (+π/2: arm forward) and q2 the lift (-π/2: arm straight up,
+π/2: straight down). For each frame both (q1, q2) and (q1 + π, π - q2) point the arm exactly along
the human upper arm; the sequence takes, frame by frame, the one nearest the previous frame. So the
arm plane (q1 modulo π) passes straight through the straight-up/straight-down singularity, q2 runs
on through ±π/2 there, and neither angle jumps by 2π; the whole sequence is finally shifted by π
(with q2 -> π - q2) and by 2π so that its median arm plane lies within ±π/2 of the scapular plane
(q1 = π/4, between sideways and forward) and its median lift within [-π, π].

    q3 = -(elbow flexion): the angle between upper arm and forearm, 0 straight; negative so that
         the UR3 forearm bends toward the torso-up side of its arm plane, as a human elbow does.
    q4 = (wrist flexion) - π/2: the angle between forearm and hand; the UR3's wrist link is
         perpendicular to its forearm at q4 = 0, so a straight human wrist is q4 = -π/2.

Both flexions are arccos of clipped dot products. Frames with NaN poses are interpolated over gaps
of up to `max_nan_gap_s` and reported; a longer gap is a ValueError naming the motion and frames.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from mdlt.data.aistpp import load_motion as load_aistpp
from mdlt.data.dataset import OtherDance, Track, list_tracks, load_other_motion, load_track_motion
from mdlt.data.motion import Motion
from mdlt.data.phantomdance import load_motion as load_phantomdance
from mdlt.data.schema import ANGLE_COLUMNS, empty_dancers
from mdlt.skeleton import (
    BUNDLED_SKELETONS,
    COCO_FOR_SMPL,
    SMPL_JOINT_NAMES,
    bundled_rest_joints,
    forward_kinematics,
    load_smpl_model,
    smpl_model_joints,
    smpl_model_rest_joints,
)
from mdlt.workers import one_torch_thread, parallel_map, resolve_jobs

PELVIS, LEFT_SHOULDER, RIGHT_SHOULDER, RIGHT_ELBOW, RIGHT_WRIST, RIGHT_HAND = 0, 16, 17, 19, 21, 23
# The arm plane (q1 modulo π) a sequence is centred on: the scapular plane, 45° forward of sideways.
HOME_PLANE = np.pi / 4
# Below this horizontal length of the unit upper-arm vector, its azimuth is numerically undefined
# (arm exactly vertical) and the arm plane is carried over from the neighbouring frames.
_POLE_EPS = 1e-9


@dataclass(frozen=True)
class RetargetConfig:
    """How motions become arm angles; defaults match params.yaml `retarget:`."""

    max_nan_gap_s: float = 0.1  # NaN gaps up to this long (seconds) are interpolated; longer: error
    skeleton: str = "calibrated"  # bundled rest skeleton: calibrated (on AIST++ keypoints3d) or anthropometric
    smpl_model_dir: str | None = None  # folder with SMPL_<GENDER>.pkl for exact joints; None: the bundled skeleton
    smpl_gender: str = "neutral"  # which SMPL model file (neutral, male, female)
    jobs: int = 0  # worker processes over tracks; 0 = all cores

    def __post_init__(self) -> None:
        if not self.max_nan_gap_s >= 0:
            raise ValueError(f"retarget.max_nan_gap_s must be >= 0, got {self.max_nan_gap_s}")
        if self.skeleton not in BUNDLED_SKELETONS:
            raise ValueError(f"retarget.skeleton must be one of {', '.join(BUNDLED_SKELETONS)}, got {self.skeleton!r}")
        if self.smpl_gender not in ("neutral", "male", "female"):
            raise ValueError(f"retarget.smpl_gender must be neutral, male or female, got {self.smpl_gender!r}")
        if self.jobs < 0:
            raise ValueError(f"retarget.jobs must be >= 0 (0 = all cores), got {self.jobs}")


# --- Geometry ----------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of `v` scaled to unit length; NaN where a row has zero length (degenerate geometry)."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, v / norm, np.nan)


def base_frames(joints: np.ndarray) -> np.ndarray:
    """Robot base frames (N, 3, 3) in world coordinates: columns x0, y0, z0 = -x, z, y of the torso.

    Built directly from the shoulders and the pelvis (module docstring); a proper rotation
    (determinant +1) for every non-degenerate frame.
    """
    right, left, pelvis = joints[:, RIGHT_SHOULDER], joints[:, LEFT_SHOULDER], joints[:, PELVIS]
    x = _unit(right - left)
    spine = 0.5 * (right + left) - pelvis
    y = _unit(spine - np.sum(spine * x, axis=-1, keepdims=True) * x)
    z = np.cross(x, y)
    return np.stack([-x, z, y], axis=-1)


def _fill_undefined(values: np.ndarray, defined: np.ndarray) -> np.ndarray:
    """`values` with undefined entries replaced by the previous defined one (the first, at the start)."""
    if not defined.any():
        return np.zeros_like(values)
    index = np.where(defined, np.arange(len(values)), -1)
    index = np.maximum.accumulate(index)
    index[index < 0] = np.argmax(defined)
    return values[index]


def pan_lift(upper_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q1, q2) over a sequence of unit upper-arm directions (N, 3) in the robot base frame.

    Exact per frame (u(q1, q2) equals the direction), continuous over the sequence: see the
    module docstring for the convention.
    """
    vx, vy, vz = upper_arm[:, 0], upper_arm[:, 1], upper_arm[:, 2]
    azimuth = np.arctan2(-vy, -vx)  # 0: along -x0 (sideways out), +π/2: along -y0 (forward)
    plane = _fill_undefined(azimuth, np.hypot(vx, vy) > _POLE_EPS)
    plane = np.unwrap(plane, period=np.pi)  # a pass through the pole changes branch, not the plane
    if len(plane):
        plane -= np.pi * np.round((np.median(plane) - HOME_PLANE) / np.pi)
    # Along the plane's lift-zero direction h = Rz(plane)(-1, 0, 0): u = cos q2 h - sin q2 z0.
    along = -(vx * np.cos(plane) + vy * np.sin(plane))
    lift = np.unwrap(np.arctan2(-vz, along))
    if len(lift):
        lift -= 2 * np.pi * np.round(np.median(lift) / (2 * np.pi))
    return plane, lift


def _angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in [0, π] between unit rows; the dot product clipped so rounding never gives NaN."""
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def arm_angles(joints: np.ndarray, hand: np.ndarray | None = None) -> np.ndarray:
    """q1..q4 (N, 4) radians of the right arm over a sequence of SMPL joints (N, 24, 3).

    `hand` (N, 3) replaces joint 23 as the end of the hand (the index fingertip with the SMPL model).
    The frames must be in time order (q1, q2 are made continuous over them) and finite.
    """
    joints = np.asarray(joints, dtype=np.float64)
    n = len(joints)
    if joints.ndim != 3 or joints.shape[1:] != (24, 3):
        raise ValueError(f"joints must be (N, 24, 3), got {joints.shape}")
    hand_end = joints[:, RIGHT_HAND] if hand is None else np.asarray(hand, dtype=np.float64)
    if hand_end.shape != (n, 3):
        raise ValueError(f"hand must be ({n}, 3), got {hand_end.shape}")
    frames = base_frames(joints)
    upper = _unit(joints[:, RIGHT_ELBOW] - joints[:, RIGHT_SHOULDER])
    forearm = _unit(joints[:, RIGHT_WRIST] - joints[:, RIGHT_ELBOW])
    hand_dir = _unit(hand_end - joints[:, RIGHT_WRIST])
    bad = ~np.isfinite(frames).all(axis=(1, 2)) | ~np.isfinite(np.hstack([upper, forearm, hand_dir])).all(axis=1)
    if bad.any():
        where = np.flatnonzero(bad)
        raise ValueError(
            f"{len(where)} frames (first: {where[:5].tolist()}) have NaN joints or coincident shoulders, "
            "pelvis or arm joints; fill NaN gaps first (retarget_motion does)"
        )
    q1, q2 = pan_lift(np.einsum("nij,ni->nj", frames, upper))  # upper arm in the base frame
    q3 = -_angle_between(upper, forearm)
    q4 = _angle_between(forearm, hand_dir) - np.pi / 2
    return np.stack([q1, q2, q3, q4], axis=1)


def arm_agreement(joints: np.ndarray, keypoints: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame angles (degrees) between the right arm of SMPL joints (N, 24, 3) and of COCO-17
    keypoints (N, 17, 3) of the same motion: how true a rest skeleton is to the dancer.

    upper_arm: shoulder-to-elbow directions in the world; upper_arm_base, forearm_base: the same and
    elbow-to-wrist in each one's robot base frame (what q1, q2 and the arm plane encode; the keypoints'
    pelvis is their hips' midpoint); elbow: the difference of the elbow flexion angles (what q3 encodes).
    """
    coco = np.zeros((len(keypoints), 24, 3))
    for name, index in COCO_FOR_SMPL.items():
        coco[:, SMPL_JOINT_NAMES.index(name)] = keypoints[:, index]
    coco[:, PELVIS] = 0.5 * (keypoints[:, COCO_FOR_SMPL["left_hip"]] + keypoints[:, COCO_FOR_SMPL["right_hip"]])
    arms = []
    for points in (np.asarray(joints, dtype=np.float64), coco):
        upper = _unit(points[:, RIGHT_ELBOW] - points[:, RIGHT_SHOULDER])
        forearm = _unit(points[:, RIGHT_WRIST] - points[:, RIGHT_ELBOW])
        frames = base_frames(points)
        arms.append((upper, forearm, np.einsum("nij,ni->nj", frames, upper), np.einsum("nij,ni->nj", frames, forearm)))
    (upper, forearm, upper_base, forearm_base), (k_upper, k_forearm, k_upper_base, k_forearm_base) = arms
    return {
        name: np.degrees(value)
        for name, value in (
            ("upper_arm", _angle_between(upper, k_upper)),
            ("upper_arm_base", _angle_between(upper_base, k_upper_base)),
            ("forearm_base", _angle_between(forearm_base, k_forearm_base)),
            ("elbow", np.abs(_angle_between(upper, forearm) - _angle_between(k_upper, k_forearm))),
        )
    }


# --- Motions -----------------------------------------------------------------------------------


@functools.lru_cache(maxsize=2)
def _smpl_model(model_dir: str, gender: str):
    return load_smpl_model(model_dir, gender)  # loaded once per process, not once per motion


def motion_joints(motion: Motion, config: RetargetConfig) -> tuple[np.ndarray, np.ndarray | None]:
    """Joints (N, 24, 3) of a motion, and the index fingertip (N, 3) when the SMPL model is used."""
    if config.smpl_model_dir is None:
        joints, _ = forward_kinematics(motion.poses, motion.trans, bundled_rest_joints(config.skeleton))
        return joints, None
    return smpl_model_joints(motion.poses, motion.trans, _smpl_model(config.smpl_model_dir, config.smpl_gender))


def nan_gaps(bad: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in a boolean frame mask as (start, stop) index pairs, stop exclusive."""
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _fill_gaps(points: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Points (N, ...) linearly interpolated over the bad frames (held constant at the ends)."""
    frames = np.arange(len(points))
    flat = points.reshape(len(points), -1).copy()
    for column in range(flat.shape[1]):
        flat[bad, column] = np.interp(frames[bad], frames[~bad], flat[~bad, column])
    return flat.reshape(points.shape)


def joints_and_angles(
    motion: Motion, config: RetargetConfig
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, str | None]:
    """Joints (NaN gaps filled), fingertip or None, angles (N, 4), and a report of the gaps filled."""
    bad = ~(np.isfinite(motion.poses).all(axis=(1, 2)) & np.isfinite(motion.trans).all(axis=1))
    gaps = nan_gaps(bad)
    if bad.all():
        raise ValueError(f"{motion.name}: every frame has NaN poses or translations")
    longest = max((stop - start for start, stop in gaps), default=0)
    if longest / motion.fps > config.max_nan_gap_s:
        too_long = [(a, b) for a, b in gaps if (b - a) / motion.fps > config.max_nan_gap_s]
        listed = ", ".join(f"{a}-{b - 1}" for a, b in too_long[:5])
        raise ValueError(
            f"{motion.name}: NaN gap of {longest} frames ({longest / motion.fps:.3f} s) is longer than "
            f"retarget.max_nan_gap_s = {config.max_nan_gap_s} s; frames {listed}"
        )
    joints, hand = motion_joints(motion, config)
    report = None
    if gaps:
        joints = _fill_gaps(joints, bad)
        hand = None if hand is None else _fill_gaps(hand, bad)
        listed = ", ".join(f"{a}-{b - 1}" for a, b in gaps[:10]) + (" ..." if len(gaps) > 10 else "")
        plural = "s" if len(gaps) > 1 else ""
        report = f"{motion.name}: filled {int(bad.sum())} NaN frames in {len(gaps)} gap{plural} (frames {listed})"
    return joints, hand, arm_angles(joints, hand), report


def retarget_motion(motion: Motion, config: RetargetConfig = RetargetConfig()) -> np.ndarray:
    """q1..q4 (N, 4) radians of a motion at its own frame rate; filled NaN gaps are warned about."""
    *_, angles, report = joints_and_angles(motion, config)
    if report:
        warnings.warn(report, stacklevel=2)
    return angles


def angles_table(track: str, angles: np.ndarray, times: np.ndarray) -> pd.DataFrame:
    """The angles table of one track: `track`, `frame`, `t` (seconds), `q1..q4` (radians, float32)."""
    if len(times) != len(angles):
        raise ValueError(f"{track}: {len(times)} frame times for {len(angles)} frames of angles")
    table = pd.DataFrame({"track": track, "frame": np.arange(len(angles), dtype=np.int64), "t": times})
    for i, name in enumerate(ANGLE_COLUMNS):
        table[name] = angles[:, i].astype(np.float32)
    return table


# --- Data sets ---------------------------------------------------------------------------------


def _dance_table(
    dataset: str, config: RetargetConfig, track: Track, other: OtherDance | None = None
) -> tuple[pd.DataFrame, str | None]:
    """The angles rows of a track's own dance, or of `other` (another dance of its music) with `dancer`."""
    motion = (
        load_track_motion(dataset, track, rest_joints(config)) if other is None else load_other_motion(dataset, other)
    )
    *_, angles, report = joints_and_angles(motion, config)
    table = angles_table(track.track, angles, motion.frame_times())
    if other is not None:
        table.insert(1, "dancer", other.sequence)
    return table, report


def retarget_dataset(
    dataset: str, raw_dir: str | Path, config: RetargetConfig = RetargetConfig(), progress: bool = True
) -> pd.DataFrame:
    """The angles table of every track of a raw data set folder, in parallel over tracks.

    Tracks come from `mdlt.data.dataset.list_tracks`, sorted by name; each at its motion's own rate.
    """
    return retarget_with_dancers(dataset, raw_dir, config, progress, others=False)[0]


def retarget_with_dancers(
    dataset: str,
    raw_dir: str | Path,
    config: RetargetConfig = RetargetConfig(),
    progress: bool = True,
    others: bool = True,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """`retarget_dataset`'s angles table and the dancers table of the tracks' other dances (`Track.others`),
    in one pool of workers.

    The dancers table holds the angles rows of every other dance, `track` its music id and `dancer` its
    sequence name, sorted by track then dancer; it has no rows where there are no other dances
    (PhantomDance), or when `others` is False (they are then not retargeted).
    """
    tracks = list_tracks(dataset, raw_dir)
    if not tracks:
        raise ValueError(f"{raw_dir}: no tracks to retarget")
    calls = [(dataset, config, t, None) for t in tracks]
    calls += [(dataset, config, t, o) for t in tracks for o in t.others] if others else []
    workers = min(resolve_jobs(config.jobs, "retarget.jobs"), len(calls))
    # spawn: fresh workers, since forking a process that has run torch's thread pool can hang
    results = parallel_map(_dance_table, calls, workers, "spawn", one_torch_thread)
    tables: list[pd.DataFrame | None] = [None] * len(calls)
    unit = "dance" if others else "track"
    for i, (table, report) in tqdm(
        results, total=len(calls), desc=f"retarget {dataset}", unit=unit, disable=not progress
    ):
        tables[i] = table
        if report:
            warnings.warn(report, stacklevel=3)
    dancers = tables[len(tracks) :]
    return (
        pd.concat(tables[: len(tracks)], ignore_index=True),
        pd.concat(dancers, ignore_index=True) if dancers else empty_dancers(),
    )


def load_motion_file(path: str | Path, config: RetargetConfig = RetargetConfig()) -> Motion:
    """A motion file by its suffix: an AIST++ motion pickle (`.pkl`) or a PhantomDance `.json`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such motion file")
    if path.suffix == ".pkl":
        # AIST++ layout: the frame timestamps live in annotations/keypoints2d/<seq>.pkl
        keypoints2d = path.parent.parent / "keypoints2d" / path.name
        return load_aistpp(path, keypoints2d if keypoints2d.is_file() else None)
    if path.suffix == ".json":
        return load_phantomdance(path, rest_joints(config))
    raise ValueError(
        f"{path}: unknown motion file type {path.suffix!r}; expected .pkl (AIST++) or .json (PhantomDance)"
    )


def rest_joints(config: RetargetConfig) -> np.ndarray:
    """The rest skeleton (24, 3) in use: the SMPL model's when configured, else the bundled one."""
    if config.smpl_model_dir is None:
        return bundled_rest_joints(config.skeleton)
    return smpl_model_rest_joints(_smpl_model(config.smpl_model_dir, config.smpl_gender))


def retarget_files(paths: Sequence[str | Path], config: RetargetConfig = RetargetConfig()) -> pd.DataFrame:
    """The angles table of motion files; each file's track name is its file stem."""
    tables = []
    for path in tqdm(paths, desc="retarget", unit="file", disable=len(paths) < 2):
        motion = load_motion_file(path, config)
        tables.append(angles_table(motion.name, retarget_motion(motion, config), motion.frame_times()))
    return pd.concat(tables, ignore_index=True)
