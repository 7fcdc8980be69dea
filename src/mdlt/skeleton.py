"""The SMPL kinematic tree and vectorised forward kinematics over pose sequences.

Joint positions come from chaining each joint's rotation down the SMPL tree with rest-pose bone
offsets (`smplx.lbs.batch_rigid_transform`), vectorised over frames. Readers, retargeting and tests
all use this one implementation. The rest skeleton is either the project's own
(`bundled_rest_joints`, from published anthropometric proportions) or, when the user has the SMPL
model files, the model's exact one (`load_smpl_model`, `smpl_model_joints`); the model files are
licensed by their authors and never bundled.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from smplx.lbs import batch_rigid_transform, batch_rodrigues

SMPL_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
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


def forward_kinematics(
    poses: np.ndarray, trans: np.ndarray, rest_joints: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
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
    "shoulder_height": 0.818, "chest_height": 0.720, "hip_height": 0.530, "knee_height": 0.285,
    "ankle_height": 0.039, "chin_height": 0.870, "shoulder_breadth": 0.259, "hip_breadth": 0.191,
    "upper_arm": 0.186, "forearm": 0.146, "hand": 0.108, "foot_length": 0.152,
}


def bundled_rest_joints() -> np.ndarray:
    """Rest-pose joint positions (24, 3) in metres of the bundled skeleton (pelvis at the origin)."""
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

    from mdlt.data import safe_pickle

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
        return smplx.SMPL(str(path.parent), data_struct=Struct(**data), gender=gender, num_betas=SMPL_NUM_BETAS,
                          dtype=torch.float64)
    except (ValueError, TypeError, IndexError, RuntimeError) as err:
        raise ValueError(f"{path}: not a usable SMPL model file ({type(err).__name__}: {err})") from err


def smpl_model_rest_joints(model) -> np.ndarray:
    """Rest-pose joints (24, 3) of an `smplx.SMPL` model with zero shape (J_regressor · v_template)."""
    return (model.J_regressor @ model.v_template).detach().numpy().astype(np.float64)


def smpl_model_joints(
    poses: np.ndarray, trans: np.ndarray, model, chunk: int = 1024
) -> tuple[np.ndarray, np.ndarray]:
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
                global_orient=p[:, :3], body_pose=p[:, 3:], transl=t,
                betas=torch.zeros(len(p), SMPL_NUM_BETAS, dtype=torch.float64),
            )
            joints.append(out.joints[:, :24])
            tips.append(out.vertices[:, RIGHT_INDEX_TIP_VERTEX])
    return torch.cat(joints).numpy(), torch.cat(tips).numpy()
