"""The PhantomDance reader: bone names and tree, Unity frame and quaternion order, FK round trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdlt.data.dataset import list_tracks, load_track_motion
from mdlt.data.phantomdance import (
    MOTION_FPS,
    PHANTOMDANCE_BONES,
    PhantomDanceLayout,
    load_motion,
    locate_release,
    read_motion_json,
)
from mdlt.skeleton import (
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
    bundled_rest_joints,
    forward_kinematics,
    rest_joints_from_offsets,
)

MIRROR_X = np.diag([-1.0, 1.0, 1.0])  # SMPL's right-handed frame <-> Unity's left-handed one


@pytest.fixture(scope="module")
def rest_joints(shared_data: Path) -> np.ndarray:
    """SMPL neutral rest joints from the shared skeleton figures (loaded in the test only)."""
    return rest_joints_from_offsets(np.load(shared_data / "smpl-skeleton" / "skel_smpl_neutral.npz")["offsets"])


def known_poses(n: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Smooth SMPL local axis-angle poses (n, 24, 3) with large turns, and a wandering translation."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)[:, None, None]
    swing = rng.uniform(-0.6, 0.6, (1, 24, 3)) * np.sin(6 * t + rng.uniform(0, 6, (1, 24, 3)))
    poses = rng.uniform(-0.8, 0.8, (1, 24, 3)) + swing
    poses[:, 0] = Rotation.from_euler("y", np.linspace(0, 2.5 * np.pi, n)[:, None]).as_rotvec()  # more than a full turn
    trans = np.column_stack([np.sin(3 * t[:, 0, 0]), 0.9 + 0.05 * t[:, 0, 0], np.cos(2 * t[:, 0, 0])])
    return poses, trans


def write_phantomdance(path: Path, joints: np.ndarray, global_rot: np.ndarray, order: list[int] | None = None) -> None:
    """Write FK output in the PhantomDance format: Unity frame (x mirrored), world quaternions x, y, z, w."""
    order = order if order is not None else list(range(24))
    unity_rot = MIRROR_X @ global_rot @ MIRROR_X
    quats = Rotation.from_matrix(unity_rot.reshape(-1, 3, 3)).as_quat().reshape(len(joints), 24, 4)  # x, y, z, w
    data = {
        "bone_name": [PHANTOMDANCE_BONES[j] for j in order],
        "root_positions": (joints[:, 0] @ MIRROR_X).tolist(),
        "rotations": quats[:, order].tolist(),
    }
    path.write_text(json.dumps(data))


def test_bone_names_and_tree_match_the_data_sets_bone_map(shared_data: Path) -> None:
    bone_map = json.loads((shared_data / "phantomdance-format" / "Official_SMPL_bone_map.json").read_text())
    assert tuple(b["boneName"] for b in bone_map) == PHANTOMDANCE_BONES
    for j, bone in enumerate(bone_map):
        # Names: L_/R_ are SMPL's left_/right_ joints, in SMPL's order.
        smpl = bone["boneName"].replace("L_", "left_").replace("R_", "right_").lower()
        assert smpl == SMPL_JOINT_NAMES[j]
        # Tree: the bone's Unity parent is its SMPL parent.
        parent = bone["bonePath"].split("/")[-2].removeprefix("m_avg_")
        assert (PHANTOMDANCE_BONES.index(parent) if parent != "root" else -1) == SMPL_PARENTS[j]
        # The rig's rest is the identity, so world rotations are relative to the T-pose.
        assert bone["initialRotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def test_reads_back_the_forward_kinematics_of_known_poses(tmp_path: Path, rest_joints: np.ndarray) -> None:
    poses, trans = known_poses()
    joints, global_rot = forward_kinematics(poses, trans, rest_joints)
    path = tmp_path / "dance.json"
    # Columns in a shuffled bone order: the reader must follow bone_name, not assume SMPL's order.
    order = list(np.random.default_rng(1).permutation(24))
    write_phantomdance(path, joints, global_rot, order)

    motion = load_motion(path, rest_joints)
    assert motion.name == "dance" and motion.fps == MOTION_FPS == 30.0 and motion.timestamps is None
    assert motion.poses.shape == (40, 24, 3) and motion.poses.dtype == np.float32
    read_joints, read_rot = forward_kinematics(motion.poses, motion.trans, rest_joints)
    assert np.abs(read_joints - joints).max() < 1e-5
    assert np.abs(read_rot - global_rot).max() < 1e-5
    # The pelvis lands on the file's root position (mirrored back to the right-handed frame).
    assert np.abs(read_joints[:, 0] - joints[:, 0]).max() < 1e-6
    # The same rotations as the source poses (axis-angle may differ by 2*pi, rotations may not).
    same = Rotation.from_rotvec(motion.poses.reshape(-1, 3)).inv() * Rotation.from_rotvec(poses.reshape(-1, 3))
    assert same.magnitude().max() < 1e-5


def test_identity_rotations_are_the_smpl_rest_pose(tmp_path: Path, rest_joints: np.ndarray) -> None:
    path = tmp_path / "rest.json"
    path.write_text(
        json.dumps(
            {
                "bone_name": list(PHANTOMDANCE_BONES),
                "root_positions": [[0.5, 0.95, -1.0]] * 3,
                "rotations": [[[0.0, 0.0, 0.0, 1.0]] * 24] * 3,
            }
        )
    )
    motion = load_motion(path, rest_joints)
    assert np.abs(motion.poses).max() == 0.0
    joints, _ = forward_kinematics(motion.poses, motion.trans, rest_joints)
    pelvis = np.array([-0.5, 0.95, -1.0])  # Unity x right -> SMPL's -x
    np.testing.assert_allclose(joints, np.broadcast_to(rest_joints - rest_joints[0] + pelvis, joints.shape), atol=1e-6)


def test_a_turn_to_the_right_in_unity_is_a_turn_to_the_right_in_smpl(tmp_path: Path, rest_joints: np.ndarray) -> None:
    """Unity: +90 deg about y turns forward (+z) to the right (+x). The dancer then faces its right."""
    s = np.sqrt(0.5)
    path = tmp_path / "turn.json"
    path.write_text(
        json.dumps(
            {
                "bone_name": list(PHANTOMDANCE_BONES),
                "root_positions": [[0.0, 1.0, 0.0]],
                "rotations": [[[0.0, s, 0.0, s]] * 24],  # x, y, z, w: every bone turned with the pelvis
            }
        )
    )
    joints, _ = forward_kinematics(*(lambda m: (m.poses, m.trans))(load_motion(path, rest_joints)), rest_joints)
    left_hip = joints[0, 1] - joints[0, 0]
    # SMPL faces +z with its left at +x; facing its right (-x), its left is +z.
    assert left_hip[2] == pytest.approx(rest_joints[1, 0] - rest_joints[0, 0], abs=1e-6)
    assert abs(left_hip[0]) < 0.03  # only the small forward offset of the rest hip remains in x
    nose_direction = joints[0, 15] - joints[0, 12]  # head above neck stays up
    assert nose_direction[1] > 0


def test_wrong_bone_count_or_names_refused(tmp_path: Path, rest_joints: np.ndarray) -> None:
    path = tmp_path / "bones.json"
    base = {"root_positions": [[0.0, 1.0, 0.0]], "rotations": [[[0.0, 0.0, 0.0, 1.0]] * 23]}
    path.write_text(json.dumps({**base, "bone_name": list(PHANTOMDANCE_BONES[:23])}))
    with pytest.raises(ValueError, match=r"bones\.json.*24 SMPL bones.*got 23 names.*missing \['R_Hand'\]"):
        load_motion(path, rest_joints)
    names = list(PHANTOMDANCE_BONES[:23]) + ["Tail"]
    path.write_text(json.dumps({**base, "rotations": [[[0.0, 0.0, 0.0, 1.0]] * 24], "bone_name": names}))
    with pytest.raises(ValueError, match=r"bones\.json.*unknown \['Tail'\]"):
        load_motion(path, rest_joints)


@pytest.mark.parametrize(
    ("rotations", "positions", "message"),
    [
        ([[[0.0, 0.0, 0.0, 1.0]] * 24], [[0.0, 1.0]], r"root_positions must be T x 3"),
        ([[[0.0, 0.0, 1.0]] * 24], [[0.0, 1.0, 0.0]], r"rotations must be T x 24 x 4"),
        ([[[0.0, 0.0, 0.0, 1.0]] * 23 + [[0.0, 0.0, 1.0]]], [[0.0, 1.0, 0.0]], r"rotations is not a rectangular array"),
        ([[[0.0, 0.0, 0.0, 2.0]] * 24], [[0.0, 1.0, 0.0]], r"rotations must be unit quaternions; frame 0, bone Pelvis"),
    ],
)
def test_wrong_shapes_refused(tmp_path: Path, rest_joints: np.ndarray, rotations, positions, message: str) -> None:
    path = tmp_path / "shape.json"
    data = {"bone_name": list(PHANTOMDANCE_BONES), "root_positions": positions, "rotations": rotations}
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=rf"shape\.json: {message}"):
        read_motion_json(path)


def test_layout_pairs_and_dataset_view(tmp_path: Path, rest_joints: np.ndarray) -> None:
    root = tmp_path / "unpacked" / "PhantomDance"
    (root / "motion").mkdir(parents=True)
    (root / "music").mkdir()
    poses, trans = known_poses(12)
    joints, global_rot = forward_kinematics(poses, trans, rest_joints)
    for track in ("002", "001"):
        write_phantomdance(root / "motion" / f"{track}.json", joints, global_rot)
        (root / "music" / f"{track}.wav").write_bytes(b"")  # the layout only pairs names
    assert locate_release(tmp_path / "unpacked") == root
    tracks = list_tracks("phantomdance", root)
    assert [t.track for t in tracks] == ["001", "002"] and all(t.genre is None for t in tracks)
    assert tracks[0].audio_path == root / "music" / "001.wav"
    motion = load_track_motion("phantomdance", tracks[1], rest_joints)
    assert np.abs(forward_kinematics(motion.poses, motion.trans, rest_joints)[0] - joints).max() < 1e-5
    # Without a rest skeleton, `trans` is for the bundled one: its pelvis lands on the root position.
    default = load_track_motion("phantomdance", tracks[1])
    pelvis = forward_kinematics(default.poses, default.trans, bundled_rest_joints())[0][:, 0]
    assert np.abs(pelvis - joints[:, 0]).max() < 1e-6

    (root / "music" / "003.wav").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match=r"1 unpaired file\(s\): music/003\.wav has no motion/003\.json"):
        PhantomDanceLayout(root).pairs()
    with pytest.raises(FileNotFoundError, match=r"not a PhantomDance folder: no motion/ or music/"):
        PhantomDanceLayout(tmp_path)
