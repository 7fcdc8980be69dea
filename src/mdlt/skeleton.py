"""The SMPL kinematic tree and vectorised forward kinematics over pose sequences.

Joint positions come from chaining each joint's rotation down the SMPL tree with rest-pose bone
offsets (`smplx.lbs.batch_rigid_transform`), vectorised over frames. Readers, retargeting and tests
all use this one implementation. The rest skeleton is one of the project's own (`bundled_rest_joints`:
by default calibrated on AIST++ keypoints3d, or from published anthropometric proportions) or, when
the user has the SMPL model files, the model's exact one (`load_smpl_model`, `smpl_model_joints`); the
model files are licensed by their authors and never bundled.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from smplx.lbs import batch_rigid_transform, batch_rodrigues

from mdlt.data import safe_pickle

SMPL_JOINT_NAMES = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)


def rest_joints_from_offsets(offsets: np.ndarray) -> np.ndarray:
    """Rest-pose joint positions (24, 3) from per-joint offsets to the parent (offset 0 = pelvis)."""
    offsets = np.asarray(offsets, dtype=np.float64)
    if offsets.shape != (24, 3):
        raise ValueError(f"rest offsets must be (24, 3), got {offsets.shape}")
    joints = np.zeros_like(offsets)
    for j, parent in enumerate(SMPL_PARENTS):
        joints[j] = offsets[j] + (joints[parent] if parent >= 0 else 0.0)
    return joints


def forward_kinematics(poses: np.ndarray, trans: np.ndarray, rest_joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions and global joint rotations of an SMPL pose sequence.

    poses:       (N, 24, 3) axis-angle, each joint relative to its parent (0 = global orientation)
    trans:       (N, 3) pelvis translation (added to every joint, as SMPL's `transl`)
    rest_joints: (24, 3) rest-pose joint positions
    returns      joints (N, 24, 3) float64 and global rotations (N, 24, 3, 3) float64
    """
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    if poses.shape != (n, 24, 3):
        raise ValueError(f"poses must be (N, 24, 3), got {poses.shape}")
    if np.shape(trans) != (n, 3):
        raise ValueError(f"trans must be ({n}, 3), got {np.shape(trans)}")
    rot_mats = batch_rodrigues(torch.from_numpy(poses.reshape(-1, 3))).reshape(n, 24, 3, 3)
    rest = torch.from_numpy(np.asarray(rest_joints, dtype=np.float64)).expand(n, 24, 3)
    parents = torch.tensor(SMPL_PARENTS, dtype=torch.long)
    joints, _ = batch_rigid_transform(rot_mats, rest, parents, dtype=torch.float64)
    # Global rotations: the same chain over the rotations alone.
    global_rot = [rot_mats[:, 0]]
    for j in range(1, 24):
        global_rot.append(global_rot[SMPL_PARENTS[j]] @ rot_mats[:, j])
    return joints.numpy() + np.asarray(trans, dtype=np.float64)[:, None, :], torch.stack(global_rot, 1).numpy()


# --- The rest skeleton bundled with the project ------------------------------------------------
# SMPL's joint topology filled with the project's own figures: joint heights and breadths as
# fractions of body height from the anthropometric segment proportions of Drillis & Contini (1966),
# as tabulated in D. A. Winter, "Biomechanics and Motor Control of Human Movement" (fig. 4.1), for a
# body 1.70 m tall standing upright in SMPL's rest pose (T-pose, arms straight out sideways).
# Axes as SMPL's: x to the body's left, y up, z forward; the pelvis joint is the origin. Where the
# table gives no figure for an SMPL joint (pelvis, spine, collars, hand), the placement is the
# modelling choice stated beside it. Arm angles depend only on directions, not on body size.
BODY_HEIGHT_M = 1.70
_ANTHROPOMETRY = {  # fraction of body height
    "shoulder_height": 0.818,
    "chest_height": 0.720,
    "hip_height": 0.530,
    "knee_height": 0.285,
    "ankle_height": 0.039,
    "chin_height": 0.870,
    "shoulder_breadth": 0.259,
    "hip_breadth": 0.191,
    "upper_arm": 0.186,
    "forearm": 0.146,
    "hand": 0.108,
    "foot_length": 0.152,
}


def anthropometric_rest_joints() -> np.ndarray:
    """Rest-pose joint positions (24, 3) in metres of the anthropometric skeleton (pelvis at the origin)."""
    f = {k: v * BODY_HEIGHT_M for k, v in _ANTHROPOMETRY.items()}
    pelvis_height = f["hip_height"] + 0.05 * BODY_HEIGHT_M  # sacrum level, a little above the hips
    hip_x = 0.25 * f["hip_breadth"]  # hip joint centres: half way to the trochanters
    shoulder_x = 0.5 * f["shoulder_breadth"] - 0.02 * BODY_HEIGHT_M  # joint centre inside the acromion
    spine_step = (f["chest_height"] - pelvis_height) / 3  # spine1..spine3 evenly up to chest level
    neck_height = 0.5 * (f["shoulder_height"] + f["chin_height"])
    collar_height = f["shoulder_height"] - 0.018 * BODY_HEIGHT_M  # medial clavicle, below the acromion
    at = {  # (x, height above the floor, z)
        "pelvis": (0.0, pelvis_height, 0.0),
        "spine1": (0.0, pelvis_height + spine_step, 0.0),
        "spine2": (0.0, pelvis_height + 2 * spine_step, 0.0),
        "spine3": (0.0, f["chest_height"], 0.0),
        "neck": (0.0, neck_height, 0.0),
        "head": (0.0, f["chin_height"] + 0.03 * BODY_HEIGHT_M, 0.0),
    }
    for side, sign in (("left", 1.0), ("right", -1.0)):
        at[f"{side}_hip"] = (sign * hip_x, f["hip_height"], 0.0)
        at[f"{side}_knee"] = (sign * hip_x, f["knee_height"], 0.0)
        at[f"{side}_ankle"] = (sign * hip_x, f["ankle_height"], 0.0)
        at[f"{side}_foot"] = (sign * hip_x, 0.5 * f["ankle_height"], 0.5 * f["foot_length"])  # ball
        at[f"{side}_collar"] = (sign * 0.035 * BODY_HEIGHT_M, collar_height, 0.0)
        arm = sign * np.cumsum([shoulder_x, f["upper_arm"], f["forearm"], 0.5 * f["hand"]])
        for name, x in zip(("shoulder", "elbow", "wrist", "hand"), arm):  # hand: mid-palm
            at[f"{side}_{name}"] = (x, f["shoulder_height"], 0.0)
    joints = np.array([at[name] for name in SMPL_JOINT_NAMES], dtype=np.float64)
    return joints - joints[0]


# --- The rest skeleton calibrated on AIST++ keypoints3d (the default) ------------------------
# SMPL's pose parameters are rotations of SMPL's own rest skeleton, so the joint positions they give
# depend on the rest skeleton they are applied to. `fit_rest_joints` finds the rest skeleton whose
# forward kinematics of AIST++'s SMPL fits best reproduces the data set's own keypoints3d_optim (an
# independent measurement, triangulated from video): linear least squares, since every joint position
# is the pelvis plus a sum of rest offsets, each turned by its parent's global rotation. The fitted
# figures (AIST++ annotations, CC BY 4.0: Li et al., "AI Choreographer", ICCV 2021) are in
# `skeleton_aistpp.json`, written by experiments/calibrate_skeleton.py; docs/retargeting.md gives the
# fit and its check on a held-out sequence.
CALIBRATED_SKELETON = Path(__file__).with_name("skeleton_aistpp.json")
# The COCO-17 keypoints (AIST++ keypoints3d) that stand for SMPL joints in the fit.
COCO_FOR_SMPL = {
    "left_hip": 11,
    "right_hip": 12,
    "left_shoulder": 5,
    "right_shoulder": 6,
    "left_elbow": 7,
    "right_elbow": 8,
    "left_wrist": 9,
    "right_wrist": 10,
}


def _chain(joint: int) -> list[int]:
    """The joints from the pelvis down to `joint`, in order."""
    chain = []
    while joint >= 0:
        chain.append(joint)
        joint = SMPL_PARENTS[joint]
    return chain[::-1]


def rest_offsets(rest_joints: np.ndarray) -> np.ndarray:
    """Per-joint offsets (24, 3) to the parent of rest joints (24, 3); offset 0 = the pelvis position."""
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    parents = np.array([max(p, 0) for p in SMPL_PARENTS])
    offsets = rest_joints - rest_joints[parents]
    offsets[0] = rest_joints[0]
    return offsets


def fit_rest_joints(
    sequences: list[tuple[np.ndarray, np.ndarray, np.ndarray]], prior: np.ndarray, ridge: float = 1e-4
) -> np.ndarray:
    """The rest skeleton (24, 3), pelvis at the origin, whose forward kinematics best matches keypoints.

    sequences: (poses (N, 24, 3) axis-angle, trans (N, 3), keypoints (N, 17, 3) COCO-17) per sequence,
               trans and keypoints in the same units and world frame.
    prior:     rest joints (24, 3) whose offsets the fit is pulled towards, with weight `ridge` per
               frame, for directions the motions barely determine; it also gives the joints no
               keypoint constrains (legs below the hips, neck, head). Each hand keeps the prior's length,
               along the fitted forearm (a straight wrist at rest), as keypoints3d has no hand.
    """
    targets = {SMPL_JOINT_NAMES.index(name): coco for name, coco in COCO_FOR_SMPL.items()}
    free = sorted({k for joint in targets for k in _chain(joint)})
    column = {k: 3 * i for i, k in enumerate(free)}
    normal, right_side, frames = np.zeros((3 * len(free),) * 2), np.zeros(3 * len(free)), 0
    for poses, trans, keypoints in sequences:
        _, rotations = forward_kinematics(poses, trans, prior)  # global rotations: the rest does not matter
        n = len(poses)
        for joint, coco in targets.items():
            design = np.zeros((n, 3, 3 * len(free)))  # joint - trans = sum over the chain of G_parent @ offset
            for k in _chain(joint):
                design[:, :, column[k] : column[k] + 3] = np.eye(3) if k == 0 else rotations[:, SMPL_PARENTS[k]]
            design = design.reshape(3 * n, -1)
            normal += design.T @ design
            right_side += design.T @ (np.asarray(keypoints, np.float64)[:, coco] - trans).reshape(-1)
        frames += n
    prior_offsets = rest_offsets(prior)
    pull = ridge * frames * len(targets)
    solution = np.linalg.solve(
        normal + pull * np.eye(len(normal)), right_side + pull * np.concatenate([prior_offsets[k] for k in free])
    )
    offsets = prior_offsets.copy()
    for k in free:
        offsets[k] = solution[column[k] : column[k] + 3]
    for wrist, hand in (
        (SMPL_JOINT_NAMES.index("left_wrist"), SMPL_JOINT_NAMES.index("left_hand")),
        (SMPL_JOINT_NAMES.index("right_wrist"), SMPL_JOINT_NAMES.index("right_hand")),
    ):
        offsets[hand] = np.linalg.norm(prior_offsets[hand]) * offsets[wrist] / np.linalg.norm(offsets[wrist])
    joints = rest_joints_from_offsets(offsets)
    return joints - joints[0]


def calibrated_rest_joints() -> np.ndarray:
    """Rest-pose joints (24, 3) of the skeleton calibrated on AIST++ keypoints3d (pelvis at the origin)."""
    joints = np.asarray(json.loads(CALIBRATED_SKELETON.read_text())["rest_joints"], dtype=np.float64)
    if joints.shape != (24, 3):
        raise ValueError(f"{CALIBRATED_SKELETON}: rest_joints must be 24 × 3, got {joints.shape}")
    return joints


BUNDLED_SKELETONS = ("calibrated", "anthropometric")


def bundled_rest_joints(name: str = "calibrated") -> np.ndarray:
    """A bundled rest skeleton (24, 3), pelvis at the origin: `calibrated` on AIST++ keypoints3d (the
    default) or `anthropometric` (from published body proportions, the calibration's prior)."""
    if name == "calibrated":
        return calibrated_rest_joints()
    if name == "anthropometric":
        return anthropometric_rest_joints()
    raise ValueError(f"unknown bundled skeleton {name!r}; expected one of {', '.join(BUNDLED_SKELETONS)}")


# --- Exact joints from the SMPL model files (never bundled) -----------------------------------
# Vertex of the right index fingertip in SMPL's mesh topology (the "hand" end of the right arm
# when the model is present); smplx uses the same vertex for its `rindex` keypoint.
RIGHT_INDEX_TIP_VERTEX = 5782
SMPL_NUM_BETAS = 10


def load_smpl_model(model_dir: str | Path, gender: str = "neutral"):
    """The `smplx.SMPL` model in float64 from `model_dir/SMPL_<GENDER>.pkl` (files as smplx reads them).

    The file is read by the restricted unpickler (numpy arrays, plain containers, the sparse joint
    regressor as a dense array), never by smplx's plain `pickle.load`: a model file cannot run code.
    """
    import smplx
    from smplx.utils import Struct

    path = Path(model_dir).expanduser() / f"SMPL_{gender.upper()}.pkl"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no SMPL model file (retarget.smpl_model_dir = {model_dir}, gender {gender}); "
            "register at https://smpl.is.tue.mpg.de, download SMPL for Python and put the chumpy-free "
            f"SMPL_{gender.upper()}.pkl there, or set smpl_model_dir to null for the bundled skeleton"
        )
    data = safe_pickle.load(path, sparse=True)
    needed = ("v_template", "J_regressor", "weights", "kintree_table", "posedirs", "shapedirs", "f")
    missing = [key for key in needed if not isinstance(data, dict) or key not in data]
    if missing:
        raise ValueError(f"{path}: not an SMPL model file (lacks {', '.join(missing)})")
    try:
        return smplx.SMPL(
            str(path.parent), data_struct=Struct(**data), gender=gender, num_betas=SMPL_NUM_BETAS, dtype=torch.float64
        )
    except (ValueError, TypeError, IndexError, RuntimeError) as err:
        raise ValueError(f"{path}: not a usable SMPL model file ({type(err).__name__}: {err})") from err


def smpl_model_rest_joints(model) -> np.ndarray:
    """Rest-pose joints (24, 3) of an `smplx.SMPL` model with zero shape (J_regressor · v_template)."""
    return (model.J_regressor @ model.v_template).detach().numpy().astype(np.float64)


def smpl_model_joints(poses: np.ndarray, trans: np.ndarray, model, chunk: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Joints (N, 24, 3) and right index fingertip (N, 3) from the SMPL model, zero shape, float64.

    The full linear blend skinning of `smplx.SMPL`, in chunks of frames to bound memory.
    """
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    if poses.shape != (n, 24, 3) or np.shape(trans) != (n, 3):
        raise ValueError(f"poses must be (N, 24, 3) and trans (N, 3), got {poses.shape}, {np.shape(trans)}")
    flat = torch.from_numpy(poses.reshape(n, 72))
    transl = torch.from_numpy(np.asarray(trans, dtype=np.float64))
    joints, tips = [], []
    with torch.no_grad():
        for start in range(0, n, chunk):
            p, t = flat[start : start + chunk], transl[start : start + chunk]
            out = model(
                global_orient=p[:, :3],
                body_pose=p[:, 3:],
                transl=t,
                betas=torch.zeros(len(p), SMPL_NUM_BETAS, dtype=torch.float64),
            )
            joints.append(out.joints[:, :24])
            tips.append(out.vertices[:, RIGHT_INDEX_TIP_VERTEX])
    return torch.cat(joints).numpy(), torch.cat(tips).numpy()
