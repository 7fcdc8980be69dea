"""Retargeting: known poses, the UR3 round trip, invariance, continuity, NaN gaps, skeletons, the stage."""

from __future__ import annotations

import importlib.util
import pickle
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.spatial.transform import Rotation

from mdlt.cli import main
from mdlt.data.aistpp import load_motion
from mdlt.data.dataset import list_tracks, load_track_motion
from mdlt.data.motion import Motion
from mdlt.project import ProjectConfig
from mdlt.retarget import (
    RetargetConfig,
    arm_angles,
    base_frames,
    load_motion_file,
    retarget_dataset,
    retarget_motion,
)
from mdlt.robot import Ur3, dh_forward
from mdlt.skeleton import (
    BODY_HEIGHT_M,
    COCO_FOR_SMPL,
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
    anthropometric_rest_joints,
    calibrated_rest_joints,
    fit_rest_joints,
    forward_kinematics,
    rest_joints_from_offsets,
)

ROOT = Path(__file__).resolve().parents[1]
REST = anthropometric_rest_joints()  # the T-pose skeleton: known poses give known angles
QUARTER = np.pi / 2  # a quarter turn


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread():
    """Forward kinematics of small batches runs ~3x faster on one thread on this 2-core machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def sample_motions(aistpp_sample: Path) -> list[Motion]:
    paths = sorted((aistpp_sample / "annotations" / "motions").glob("*.pkl"))
    assert len(paths) == 4
    return [load_motion(p) for p in paths]


def _angles(poses: np.ndarray, trans: np.ndarray | None = None, rest: np.ndarray = REST) -> np.ndarray:
    trans = np.zeros((len(poses), 3)) if trans is None else trans
    joints, _ = forward_kinematics(poses, trans, rest)
    return arm_angles(joints)


def _pose(**rotvecs: tuple[float, float, float]) -> np.ndarray:
    """One frame (1, 24, 3) of local axis-angle rotations, e.g. _pose(j17=(0, 0, QUARTER))."""
    poses = np.zeros((1, 24, 3))
    for name, rotvec in rotvecs.items():
        poses[0, int(name[1:])] = rotvec
    return poses


def _turned(poses: np.ndarray, trans: np.ndarray, rotation: Rotation, shift) -> tuple[np.ndarray, np.ndarray]:
    """The same motion with its global orientation and path turned by `rotation`, then shifted."""
    poses = poses.astype(np.float64).copy()
    poses[:, 0] = (rotation * Rotation.from_rotvec(poses[:, 0])).as_rotvec()
    return poses, rotation.apply(trans) + shift


def _robot_arm(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The UR3's upper-arm, forearm and wrist-link directions (DH frames 1->2, 2->3, 4->5)."""
    configs = np.hstack([q, np.zeros((len(q), 2))])
    origins = dh_forward(configs)[:, :, :3, 3]
    unit = lambda v: v / np.linalg.norm(v, axis=1, keepdims=True)  # noqa: E731
    return unit(origins[:, 1] - origins[:, 0]), unit(origins[:, 2] - origins[:, 1]), unit(origins[:, 4] - origins[:, 3])


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


# --- Known poses -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("pose", "expected_deg"),
    [
        (_pose(), (0, 0, 0, -90)),  # SMPL rest: arm straight out sideways, wrist straight
        (_pose(j17=(0, 0, QUARTER)), (None, 90, 0, -90)),  # hanging down (pan undefined)
        (_pose(j17=(0, 0, -QUARTER)), (None, -90, 0, -90)),  # straight up
        (_pose(j17=(0, QUARTER, 0)), (90, 0, 0, -90)),  # forward, horizontal
        (_pose(j17=(0, 0, QUARTER / 2)), (0, 45, 0, -90)),  # sideways, 45° down
        (_pose(j17=(0, QUARTER / 2, 0)), (45, 0, 0, -90)),  # horizontal, half way to the front
        (_pose(j19=(0, QUARTER, 0)), (0, 0, -90, -90)),  # elbow at 90° (forearm forward)
        (_pose(j19=(0, 0, -QUARTER)), (0, 0, -90, -90)),  # elbow at 90° (forearm up): same flexion
        (_pose(j17=(0, 0, QUARTER), j19=(0, QUARTER, 0)), (None, 90, -90, -90)),  # hanging, forearm forward
        (_pose(j21=(0, np.pi / 4, 0)), (0, 0, 0, -45)),  # wrist flexed 45°
        (_pose(j21=(0, 0, -np.pi / 3)), (0, 0, 0, -30)),  # wrist bent 60° the other way
    ],
)
def test_known_poses_give_known_angles(pose: np.ndarray, expected_deg: tuple) -> None:
    q = np.degrees(_angles(pose)[0])
    for got, want in zip(q, expected_deg):
        if want is not None:
            assert got == pytest.approx(want, abs=1e-6)


def test_known_poses_hold_for_any_heading_and_place() -> None:
    pose = _pose(j17=(0, QUARTER / 2, 0), j19=(0, QUARTER, 0))  # arm half way forward, elbow at 90°
    for heading in (0, 90, 200, 359):
        poses, trans = _turned(pose, np.zeros((1, 3)), Rotation.from_euler("y", heading, degrees=True), [3, 1, -2])
        assert np.degrees(_angles(poses, trans)[0]) == pytest.approx([45, 0, -90, -90], abs=1e-6)


def test_torso_frame_is_a_proper_rotation_even_when_tilted() -> None:
    # The published code aligned the torso with a mirror (det -1); this frame is built directly.
    rng = np.random.default_rng(1)
    poses = rng.normal(0, 0.3, (200, 24, 3))
    joints, _ = forward_kinematics(poses, rng.normal(size=(200, 3)), REST)
    frames = base_frames(joints)
    assert np.allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    assert np.allclose(np.einsum("nji,njk->nik", frames, frames), np.eye(3), atol=1e-12)


# --- Round trip through the UR3 ------------------------------------------------------------------


def _random_arms(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random bodies and right arms as joints (n, 24, 3), with the upper arm in the robot base frame
    and the elbow and wrist flexions they were built with."""

    def unit(v: np.ndarray) -> np.ndarray:
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def bent(direction: np.ndarray, angle: np.ndarray) -> np.ndarray:
        """`direction` turned by `angle` about a random axis perpendicular to it."""
        axis = unit(np.cross(direction, rng.normal(size=direction.shape)))
        return Rotation.from_rotvec(axis * angle[:, None]).apply(direction)

    upper = unit(rng.normal(size=(n, 3)))
    upper[:4] = [[0, -1, 0], [0, 1, 0], [0, -1, 0], [0, 1, 0]]  # exactly down and up, too
    elbow_flexion, wrist_flexion = rng.uniform(0, np.pi, n), rng.uniform(0, QUARTER, n)
    forearm = bent(upper, elbow_flexion)
    hand = bent(forearm, wrist_flexion)
    # Body coordinates as SMPL's (x left, y up, z forward): the torso frame is then known exactly.
    body = np.zeros((n, 24, 3))
    body[:, 16], body[:, 17] = (0.19, 0.42, 0.0), (-0.19, 0.42, 0.0)
    body[:, 19] = body[:, 17] + 0.27 * upper
    body[:, 21] = body[:, 19] + 0.25 * forearm
    body[:, 23] = body[:, 21] + 0.09 * hand
    rotation = Rotation.random(n, random_state=rng)
    joints = np.stack([rotation[i].apply(body[i]) for i in range(n)]) + rng.normal(0, 2, (n, 1, 3))
    in_base = np.stack([upper[:, 0], -upper[:, 2], upper[:, 1]], axis=1)  # (x0, y0, z0) = (left, back, up)
    return joints, in_base, elbow_flexion, wrist_flexion


def test_round_trip_through_the_mujoco_ur3() -> None:
    joints, in_base, elbow_flexion, wrist_flexion = _random_arms(np.random.default_rng(2), 1000)
    q = arm_angles(joints)
    with Ur3() as robot:
        origins = robot.link_frames(q)[:, :, :3, 3]  # MuJoCo sites on DH frames 1..6
    upper, forearm, wrist_link = (
        origins[:, 1] - origins[:, 0],
        origins[:, 2] - origins[:, 1],
        origins[:, 4] - origins[:, 3],
    )
    assert _angle(upper, in_base).max() < 1e-6
    assert np.abs(_angle(upper, forearm) - elbow_flexion).max() < 1e-6
    assert np.abs(_angle(forearm, wrist_link) - wrist_flexion).max() < 1e-6


# --- Invariance ------------------------------------------------------------------------------------

TURNS = [Rotation.from_euler("y", h, degrees=True) for h in (0, 45, 90, 135, 180, 225, 270, 315, 359)] + [
    Rotation.from_euler(axes, tilt, degrees=True) * Rotation.from_euler("y", heading, degrees=True)
    for axes, tilt, heading in (("x", 20, 30), ("x", -20, 250), ("z", 20, 120), ("z", -20, 300), ("xz", (14, -14), 75))
]


def test_invariant_to_heading_tilt_and_translation_on_synthetic_poses() -> None:
    rng = np.random.default_rng(3)
    poses = np.cumsum(rng.normal(0, 0.04, (300, 24, 3)), axis=0)  # a smooth random dance
    trans = np.cumsum(rng.normal(0, 0.01, (300, 3)), axis=0)
    reference = _angles(poses, trans)
    for turn in TURNS:
        turned = _angles(*_turned(poses, trans, turn, rng.normal(0, 5, 3)))
        assert np.abs(turned - reference).max() < 1e-6


def test_invariant_to_heading_tilt_and_translation_on_real_aistpp(sample_motions: list[Motion]) -> None:
    rng = np.random.default_rng(4)
    for motion in sample_motions:
        reference = retarget_motion(motion)  # the default, calibrated skeleton
        for turn in TURNS[1::2]:  # headings 45..315 and three of the tilts
            poses, trans = _turned(motion.poses, motion.trans, turn, rng.normal(0, 5, 3))
            assert np.abs(_angles(poses, trans, calibrated_rest_joints()) - reference).max() < 1e-6, (
                motion.name,
                turn.as_euler("yxz", degrees=True),
            )


# --- Continuity --------------------------------------------------------------------------------------


def _check_continuity(joints: np.ndarray, q: np.ndarray) -> None:
    """No jump in q beyond what the arm itself does between frames (bounds in docs/retargeting.md).

    q2 moves no more than the upper arm (relative to the torso), plus twice its distance from
    vertical where it passes a pole; the pan times the arm's horizontal extent no more than π/2
    times the arm's motion (the pan is fast only near vertical); q3 and q4 no more than the
    flexions, which move no more than the two segments they join.
    """
    frames = base_frames(joints)
    seg = lambda a, b: joints[:, b] - joints[:, a]  # noqa: E731
    upper = np.einsum("nij,ni->nj", frames, seg(17, 19))
    upper /= np.linalg.norm(upper, axis=1, keepdims=True)
    step = lambda v: _angle(v[1:], v[:-1])  # noqa: E731
    arc = step(upper)
    pole = np.arccos(np.abs(upper[:, 2]))  # angular distance to straight up or down
    horizontal = np.hypot(upper[:, 0], upper[:, 1])
    dq = np.abs(np.diff(q, axis=0))
    tol = 1e-9
    assert dq.max() < np.pi, "a 2π-type jump"
    assert np.all(dq[:, 1] <= arc + 2 * np.minimum(pole[1:], pole[:-1]) + tol)
    assert np.all(dq[:, 0] * np.minimum(horizontal[1:], horizontal[:-1]) <= QUARTER * arc + tol)
    forearm_arc, hand_arc = step(seg(19, 21)), step(seg(21, 23))
    upper_world = step(seg(17, 19))
    assert np.all(dq[:, 2] <= upper_world + forearm_arc + tol)
    assert np.all(dq[:, 3] <= forearm_arc + hand_arc + tol)


def test_continuous_on_real_aistpp_motions(sample_motions: list[Motion]) -> None:
    for motion in sample_motions:
        joints, _ = forward_kinematics(motion.poses, motion.trans, REST)
        q = arm_angles(joints)
        _check_continuity(joints, q)


def _sweep(points_body: np.ndarray) -> np.ndarray:
    """Joints (N, 24, 3) of an upright body whose right upper arm points along `points_body`."""
    joints = np.zeros((len(points_body), 24, 3))
    joints[:, 16], joints[:, 17] = (0.19, 0.42, 0.0), (-0.19, 0.42, 0.0)
    joints[:, 19] = joints[:, 17] + 0.27 * points_body
    joints[:, 21] = joints[:, 19] + 0.25 * points_body
    joints[:, 23] = joints[:, 21] + 0.09 * points_body
    return joints


def test_windmill_through_straight_down_and_up_is_continuous() -> None:
    # Arm circling in the sagittal plane: forward, down, back, up, forward again (twice).
    t = np.radians(np.arange(0, 720, 0.5))
    joints = _sweep(np.stack([np.zeros_like(t), -np.sin(t), np.cos(t)], axis=1))
    q = arm_angles(joints)
    assert np.allclose(q[:, 0], QUARTER, atol=1e-9)  # one arm plane throughout: no flip at the poles
    assert np.allclose(np.diff(q[:, 1]), np.radians(0.5), atol=1e-9)  # lift runs on, no 2π jump
    _check_continuity(joints, q)


def test_pass_near_straight_down_is_exact_and_bounded() -> None:
    # The arm swings forward-to-back 2° beside the vertical: the pan must turn quickly there.
    t = np.radians(np.arange(-80, 80, 0.5))
    offset = np.radians(2.0)
    direction = np.stack([np.sin(offset) * np.ones_like(t), -np.cos(offset) * np.cos(t), np.cos(offset) * np.sin(t)], 1)
    joints = _sweep(direction)
    q = arm_angles(joints)
    upper, _, _ = _robot_arm(q)
    assert _angle(upper, np.stack([direction[:, 0], -direction[:, 2], direction[:, 1]], 1)).max() < 1e-9
    _check_continuity(joints, q)


# --- NaN gaps ------------------------------------------------------------------------------------


def _with_nan(motion: Motion, frames: slice) -> Motion:
    poses = motion.poses.copy()
    poses[frames, 17] = np.nan  # the right shoulder's rotation
    return Motion(motion.name, poses, motion.trans, motion.fps)


def test_short_nan_gap_is_filled_and_reported(sample_motions: list[Motion]) -> None:
    clean_motion = sample_motions[0]
    clean = retarget_motion(clean_motion)
    with pytest.warns(UserWarning, match=r"filled 5 NaN frames in 2 gaps \(frames 0-1, 100-102\)"):
        filled = retarget_motion(_with_nan(_with_nan(clean_motion, slice(100, 103)), slice(0, 2)))
    assert np.isfinite(filled).all()
    keep = np.ones(len(clean), bool)
    keep[[0, 1, 100, 101, 102]] = False
    assert np.abs(filled[keep] - clean[keep]).max() < 1e-9
    assert np.abs(filled[100:103] - clean[100:103]).max() < 0.05  # three frames at 60 fps


def test_long_nan_gap_is_an_error(sample_motions: list[Motion]) -> None:
    motion = _with_nan(sample_motions[0], slice(200, 210))  # 10 frames = 0.167 s > 0.1 s
    with pytest.raises(ValueError, match=r"NaN gap of 10 frames \(0.167 s\) .*max_nan_gap_s = 0.1 s; frames 200-209"):
        retarget_motion(motion)
    with pytest.warns(UserWarning, match=r"filled 10 NaN frames in 1 gap \(frames 200-209\)"):
        assert np.isfinite(retarget_motion(motion, RetargetConfig(max_nan_gap_s=0.2))).all()
    with pytest.raises(ValueError, match="every frame"):
        retarget_motion(_with_nan(sample_motions[0], slice(None)))


def test_nan_joints_are_refused_not_passed_on() -> None:
    joints, _ = forward_kinematics(np.zeros((3, 24, 3)), np.zeros((3, 3)), REST)
    joints[1, 19] = np.nan
    with pytest.raises(ValueError, match=r"1 frames \(first: \[1\]\) have NaN joints"):
        arm_angles(joints)
    joints[1, 19] = joints[1, 17]  # a zero-length upper arm
    with pytest.raises(ValueError, match="coincident"):
        arm_angles(joints)


# --- Skeletons ------------------------------------------------------------------------------------


def test_anthropometric_skeleton_is_symmetric_with_the_tabulated_arm() -> None:
    rest = anthropometric_rest_joints()
    left = [1, 4, 7, 10, 13, 16, 18, 20, 22]  # each right joint is the next index
    assert np.allclose(rest[left] * [-1, 1, 1], rest[[i + 1 for i in left]])
    arm = np.diff(rest[[17, 19, 21]], axis=0)
    assert np.allclose(arm[:, 1:], 0)  # T-pose: the arm straight out sideways
    assert np.linalg.norm(arm, axis=1) / BODY_HEIGHT_M == pytest.approx([0.186, 0.146])


def test_bundled_skeleton_against_the_smpl_reference_on_real_motions(shared_data: Path, sample_motions) -> None:
    # How far the default (calibrated) skeleton's angles are from those of SMPL's own rest skeleton
    # (the figures quoted in docs/retargeting.md); the reference is only compared against, never bundled.
    offsets = np.load(shared_data / "smpl-skeleton" / "skel_smpl_neutral.npz")["offsets"]
    reference = rest_joints_from_offsets(offsets)
    arm_error, elbow_error, wrist_error = [], [], []
    for motion in sample_motions:
        q_own = retarget_motion(motion)
        q_ref = _angles(motion.poses, motion.trans, reference)
        arm_error.append(_angle(_robot_arm(q_own)[0], _robot_arm(q_ref)[0]))
        elbow_error.append(np.abs(q_own[:, 2] - q_ref[:, 2]))
        wrist_error.append(np.abs(q_own[:, 3] - q_ref[:, 3]))
    arm, elbow, wrist = (np.degrees(np.concatenate(e)) for e in (arm_error, elbow_error, wrist_error))
    assert np.median(arm) < 4 and np.percentile(arm, 95) < 5.5
    assert np.median(elbow) < 3 and np.percentile(elbow, 95) < 4
    assert np.median(wrist) < 8 and np.percentile(wrist, 95) < 8.5


def test_the_fit_recovers_a_known_rest_skeleton_from_its_own_keypoints(shared_data: Path, sample_motions) -> None:
    # Keypoints made by forward kinematics of real poses on a known skeleton (SMPL's reference): the
    # fit, started from the anthropometric prior, must find that skeleton's arm, shoulder and hip joints.
    truth = rest_joints_from_offsets(np.load(shared_data / "smpl-skeleton" / "skel_smpl_neutral.npz")["offsets"])
    truth = truth - truth[0]
    sequences = []
    for motion in sample_motions[:2]:
        joints, _ = forward_kinematics(motion.poses, motion.trans, truth)
        keypoints = np.zeros((len(joints), 17, 3))
        for name, index in COCO_FOR_SMPL.items():
            keypoints[:, index] = joints[:, SMPL_JOINT_NAMES.index(name)]
        sequences.append((motion.poses, motion.trans, keypoints))
    fitted = fit_rest_joints(sequences, anthropometric_rest_joints(), ridge=1e-12)
    for name in COCO_FOR_SMPL:
        j = SMPL_JOINT_NAMES.index(name)
        assert np.allclose(fitted[j], truth[j], atol=1e-6), name
    hand, wrist, elbow = (fitted[SMPL_JOINT_NAMES.index(f"right_{n}")] for n in ("hand", "wrist", "elbow"))
    assert _angle(hand - wrist, wrist - elbow) < 1e-9  # a straight wrist at rest
    assert np.linalg.norm(hand - wrist) == pytest.approx(0.5 * 0.108 * BODY_HEIGHT_M)


def _calibration_script():
    spec = importlib.util.spec_from_file_location("calibrate_skeleton", ROOT / "experiments" / "calibrate_skeleton.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_calibrated_skeleton_is_true_to_the_dancer_on_the_held_out_sequence_too(aistpp_sample: Path) -> None:
    script = _calibration_script()
    assert "gJS_sFM_cAll_d02_mJS4_ch09" in script.CHECK and "gJS_sFM_cAll_d02_mJS4_ch09" not in script.FIT
    assert np.allclose(script.calibrate(aistpp_sample), calibrated_rest_joints(), atol=1e-6)  # the committed fit
    rows = script.agreement_table(
        aistpp_sample, {"calibrated": calibrated_rest_joints(), "anthropometric": anthropometric_rest_joints()}
    )
    calibrated = [r for r in rows if r["skeleton"] == "calibrated"]
    assert [r["role"] for r in calibrated] == ["fit", "fit", "fit", "check"]
    for row in calibrated:  # median degrees per sequence (docs/retargeting.md)
        assert row["elbow"] < 3 and row["upper_arm"] < 3, row
        assert row["upper_arm_base"] < 6.5 and row["forearm_base"] < 5, row
    old = {r["sequence"]: r for r in rows if r["skeleton"] == "anthropometric"}
    assert all(
        r["elbow"] < old[r["sequence"]]["elbow"] and r["upper_arm"] < old[r["sequence"]]["upper_arm"]
        for r in calibrated
    )


def _fake_smpl_file(folder: Path, rest: np.ndarray, fingertip: np.ndarray) -> None:
    """A model file in SMPL's format whose joints are `rest` and whose fingertip vertex is rigid
    with the right hand: real SMPL files are licensed and not available here."""
    n_vertices = 6890
    v_template = np.zeros((n_vertices, 3))
    v_template[:24] = rest
    v_template[5782] = fingertip
    regressor = np.zeros((24, n_vertices))
    regressor[np.arange(24), np.arange(24)] = 1.0
    weights = np.zeros((n_vertices, 24))
    weights[:, 0] = 1.0
    weights[5782] = np.eye(24)[23]
    kintree = np.array([[4294967295, *SMPL_PARENTS[1:]], list(range(24))], dtype=np.int64)
    model = {
        "v_template": v_template,
        "J_regressor": regressor,
        "weights": weights,
        "kintree_table": kintree,
        "posedirs": np.zeros((n_vertices, 3, 207)),
        "shapedirs": np.zeros((n_vertices, 3, 10)),
        "f": np.array([[0, 1, 2]], dtype=np.int64),
    }
    with open(folder / "SMPL_NEUTRAL.pkl", "wb") as f:
        pickle.dump(model, f)


def test_smpl_model_path_uses_smplx_joints_and_the_fingertip(tmp_path: Path, sample_motions) -> None:
    # smplx reads model arrays as float32: compare against the same figures rounded so.
    rest = REST.astype(np.float32).astype(np.float64)
    fingertip = (REST[23] + [-0.1, -0.02, 0.01]).astype(np.float32).astype(np.float64)
    _fake_smpl_file(tmp_path, rest, fingertip)
    motion = Motion("m", sample_motions[0].poses[:120], sample_motions[0].trans[:120], 60.0)
    joints, rotations = forward_kinematics(motion.poses, motion.trans, rest)
    tip = joints[:, 23] + np.einsum("nij,j->ni", rotations[:, 23], fingertip - rest[23])
    q = retarget_motion(motion, RetargetConfig(smpl_model_dir=str(tmp_path)))
    assert np.abs(q - arm_angles(joints, hand=tip)).max() < 1e-9
    assert np.abs(q[:, 3] - arm_angles(joints)[:, 3]).max() > 0.01  # the fingertip, not joint 23
    with pytest.raises(FileNotFoundError, match="SMPL_FEMALE.pkl"):
        retarget_motion(motion, RetargetConfig(smpl_model_dir=str(tmp_path), smpl_gender="female"))


# --- Configuration, the stage and the command line -----------------------------------------------


def test_config_checks_its_values() -> None:
    with pytest.raises(ValueError, match=r"retarget: unknown key\(s\) max_gap"):
        ProjectConfig.from_params({"retarget": {"max_gap": 3}})
    with pytest.raises(ValueError, match="max_nan_gap_s"):
        RetargetConfig(max_nan_gap_s=-1)


def test_dataset_table_in_parallel_matches_per_motion(synthetic_root: Path) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        table = retarget_dataset("synthetic", synthetic_root, RetargetConfig(jobs=2), progress=False)
    assert not [w for w in caught if "NaN" in str(w.message)]  # synthetic motions have no NaN gaps
    tracks = list_tracks("synthetic", synthetic_root)
    assert list(table.columns) == ["track", "frame", "t", "q1", "q2", "q3", "q4"]
    assert table["track"].unique().tolist() == [t.track for t in tracks]
    for track in tracks:
        motion = load_track_motion("synthetic", track)
        rows = table[table["track"] == track.track]
        assert rows["frame"].tolist() == list(range(motion.n_frames))
        assert np.allclose(rows["t"], motion.frame_times())
        expected = retarget_motion(motion).astype(np.float32)
        assert np.array_equal(rows[["q1", "q2", "q3", "q4"]].to_numpy(), expected)


def test_cli_retarget_writes_a_table_and_refuses_unknown_files(aistpp_sample: Path, tmp_path: Path, capsys) -> None:
    motions = sorted((aistpp_sample / "annotations" / "motions").glob("*BR*.pkl"))
    out = tmp_path / "angles.parquet"
    assert main(["retarget", *map(str, motions), "--out", str(out), "--params", str(ROOT / "params.yaml")]) == 0
    table = pd.read_parquet(out)
    assert table.groupby("track").size().to_dict() == {m.stem: 576 for m in motions}
    first = load_motion_file(motions[0])
    assert first.timestamps is not None  # the keypoints2d timestamps were found beside it
    assert np.allclose(table.loc[table.track == motions[0].stem, "t"], first.frame_times())
    assert main(["retarget", str(ROOT / "params.yaml"), "--out", str(tmp_path / "x.parquet")]) == 2
    assert "unknown motion file type '.yaml'" in capsys.readouterr().err
    assert not (tmp_path / "x.parquet").exists()


def test_cli_show_pose_writes_a_picture(aistpp_sample: Path, tmp_path: Path) -> None:
    motion = next((aistpp_sample / "annotations" / "motions").glob("*mJS2*.pkl"))
    out = tmp_path / "pose.png"
    assert main(["show-pose", str(motion), "--frames", "0", "300", "--out", str(out)]) == 0
    from PIL import Image

    image = np.asarray(Image.open(out).convert("RGB")).astype(int)
    assert image.shape[1] > 500
    red = (image[..., 0] > 180) & (image[..., 1] < 90) & (image[..., 2] < 90)
    assert red.sum() > 200  # the highlighted arm, in both panels
    assert main(["show-pose", str(motion), "--frames", "9999", "--out", str(out)]) == 2


def test_cli_retarget_reads_phantomdance_json(tmp_path: Path) -> None:
    import json

    from mdlt.data.phantomdance import PHANTOMDANCE_BONES

    # Frame 0: the rest pose (identity world rotations); frame 1: the right arm hanging down, i.e.
    # its bones' world rotations a quarter turn about z (Unity's left-handed frame: -90°).
    rotations = np.tile([0.0, 0.0, 0.0, 1.0], (2, 24, 1))
    rotations[1, [17, 19, 21, 23]] = [0.0, 0.0, -np.sin(np.pi / 4), np.cos(np.pi / 4)]
    path = tmp_path / "dance.json"
    path.write_text(
        json.dumps(
            {
                "bone_name": list(PHANTOMDANCE_BONES),
                "root_positions": [[0, 1, 0], [0.1, 1, 0]],
                "rotations": rotations.tolist(),
            }
        )
    )
    out = tmp_path / "angles.parquet"
    params = tmp_path / "params.yaml"  # the T-pose skeleton, whose rest angles are known exactly
    params.write_text("dataset: phantomdance\nretarget:\n  skeleton: anthropometric\n")
    assert main(["retarget", str(path), "--out", str(out), "--params", str(params)]) == 0
    table = pd.read_parquet(out)
    assert table["t"].tolist() == [0.0, 1 / 30]  # PhantomDance is 30 fps
    q = np.degrees(table[["q1", "q2", "q3", "q4"]].to_numpy())
    assert q[0] == pytest.approx([0, 0, 0, -90], abs=1e-4)
    assert q[1, 1:] == pytest.approx([90, 0, -90], abs=1e-4)


def test_a_payload_in_an_smpl_model_file_never_runs(tmp_path: Path, sample_motions) -> None:
    """SMPL model files go through the restricted unpickler like every other pickle."""
    import os

    from mdlt.data.safe_pickle import UnsafePickleError

    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    with open(tmp_path / "SMPL_NEUTRAL.pkl", "wb") as f:
        pickle.dump({"v_template": Payload()}, f)
    motion = Motion("m", sample_motions[0].poses[:10], sample_motions[0].trans[:10], 60.0)
    with pytest.raises(UnsafePickleError, match="SMPL_NEUTRAL.pkl.*posix.system|SMPL_NEUTRAL.pkl.*os.system"):
        retarget_motion(motion, RetargetConfig(smpl_model_dir=str(tmp_path)))
    assert not marker.exists()


def test_an_smpl_file_with_a_sparse_regressor_loads_as_smplx_would(tmp_path: Path, sample_motions) -> None:
    """Real SMPL files hold J_regressor as a scipy CSC matrix: read as a dense array, same joints."""
    import scipy.sparse

    rest = REST.astype(np.float32).astype(np.float64)
    _fake_smpl_file(tmp_path, rest, rest[23])
    dense = pickle.loads((tmp_path / "SMPL_NEUTRAL.pkl").read_bytes())
    (tmp_path / "sparse").mkdir()
    with open(tmp_path / "sparse" / "SMPL_NEUTRAL.pkl", "wb") as f:
        pickle.dump({**dense, "J_regressor": scipy.sparse.csc_matrix(dense["J_regressor"])}, f, protocol=2)
    motion = Motion("m", sample_motions[0].poses[:30], sample_motions[0].trans[:30], 60.0)
    a = retarget_motion(motion, RetargetConfig(smpl_model_dir=str(tmp_path)))
    b = retarget_motion(motion, RetargetConfig(smpl_model_dir=str(tmp_path / "sparse")))
    np.testing.assert_array_equal(a, b)
