"""The PhantomDance reader: Unity world quaternions to SMPL local rotations, as a `Motion`.

On disk, as the data set ships (SPEC §2.2): `motion/<id>.json` and `music/<id>.wav` (16 kHz).
A motion file is a JSON object with

    bone_name       the 24 SMPL bone names (PHANTOMDANCE_BONES), in the order of the columns below
    root_positions  T x 3, the pelvis (root bone) position in metres
    rotations       T x 24 x 4, each bone's WORLD rotation as a quaternion in x, y, z, w order

at 30 fps, in Unity3D's left-handed frame (x right, y up, z forward), with the rig in the SMPL
T-pose when every world rotation is the identity (the data set's bone map gives every bone an
identity initial rotation).

Conversion, in this order:
1. Frame. Unity's FBX importer brings a right-handed model in by negating x, so we negate x back:
   p = (-x, y, z). A rotation R becomes M R M with M = diag(-1, 1, 1), which for a quaternion is
   (x, y, z, w) -> (x, -y, -z, w). The result is SMPL's right-handed y-up frame, in which the
   identity pose is SMPL's own rest pose (left hip at +x, facing +z), so SMPL rest offsets apply.
2. Local rotations over the SMPL tree (`mdlt.skeleton.SMPL_PARENTS`): local_j = W_parent(j)^-1 W_j,
   and the pelvis keeps its world rotation as the global orientation, the inverse of what forward
   kinematics chains.
3. Translation. A `Motion`'s `trans` is SMPL's `transl` (added to every joint, as for AIST++), so
   that `forward_kinematics(poses, trans, rest_joints)` puts the pelvis at the file's root position:
   trans = root_position - rest_joints[0]. It therefore depends on the rest skeleton used for the
   joint positions: the caller passes it, and the project's bundled one
   (`mdlt.skeleton.bundled_rest_joints`, pelvis at the origin) is the default.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mdlt.data.motion import N_SMPL_JOINTS, Motion

# PhantomDance's names of the 24 SMPL bones; position i is SMPL joint i (mdlt.skeleton.SMPL_JOINT_NAMES).
PHANTOMDANCE_BONES = (
    "Pelvis",
    "L_Hip",
    "R_Hip",
    "Spine1",
    "L_Knee",
    "R_Knee",
    "Spine2",
    "L_Ankle",
    "R_Ankle",
    "Spine3",
    "L_Foot",
    "R_Foot",
    "Neck",
    "L_Collar",
    "R_Collar",
    "Head",
    "L_Shoulder",
    "R_Shoulder",
    "L_Elbow",
    "R_Elbow",
    "L_Wrist",
    "R_Wrist",
    "L_Hand",
    "R_Hand",
)
MOTION_FPS = 30.0
MUSIC_SAMPLE_RATE = 16_000
# A quaternion further than this from unit length is not a rotation but a wrong file or field order.
_UNIT_TOLERANCE = 1e-2
# Unity (x right, y up, z forward, left-handed) -> SMPL (right-handed, y up): negate x.
UNITY_TO_SMPL_POSITION = np.array([-1.0, 1.0, 1.0])
UNITY_TO_SMPL_QUATERNION = np.array([1.0, -1.0, -1.0, 1.0])  # (x, y, z, w) -> (x, -y, -z, w)


@dataclass(frozen=True)
class PhantomDanceFrames:
    """A motion file's content, checked and put in SMPL joint order, still in Unity's frame."""

    name: str
    root_positions: np.ndarray  # (T, 3) float64 metres, Unity frame
    rotations: np.ndarray  # (T, 24, 4) float64 unit quaternions x, y, z, w, world, Unity frame


def _array(data: dict, key: str, path: Path) -> np.ndarray:
    try:
        return np.asarray(data[key], dtype=np.float64)
    except (ValueError, TypeError) as err:
        raise ValueError(f"{path}: {key} is not a rectangular array of numbers ({err})") from err


# An hour at 30 fps of 24 quaternions and a root position is about 180 000 numbers a minute, some
# 200 MiB of JSON text. Larger files are refused unread rather than loaded whole into memory.
MAX_MOTION_JSON_BYTES = 256 << 20


def read_motion_json(path: str | Path) -> PhantomDanceFrames:
    """Read and check a PhantomDance motion file; ValueError naming the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    size = path.stat().st_size
    if size > MAX_MOTION_JSON_BYTES:
        raise ValueError(
            f"{path}: {size / 2**20:.0f} MiB is more than a PhantomDance motion file holds "
            f"(at most {MAX_MOTION_JSON_BYTES >> 20} MiB, over an hour at 30 fps); not read"
        )
    text = path.read_text(encoding="utf-8", errors="replace")
    if not text.strip():
        raise ValueError(f"{path}: empty file, expected a PhantomDance motion JSON")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err
    except RecursionError as err:  # nesting deeper than Python's parser goes: no motion file is like that
        raise ValueError(f"{path}: not a PhantomDance motion file (JSON nested too deeply)") from err
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
    missing = [k for k in ("bone_name", "root_positions", "rotations") if k not in data]
    if missing:
        raise ValueError(f"{path}: missing keys {missing} (has {sorted(data)})")

    names = data["bone_name"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{path}: bone_name must be a list of strings")
    if len(names) != N_SMPL_JOINTS or set(names) != set(PHANTOMDANCE_BONES):
        unknown = sorted(set(names) - set(PHANTOMDANCE_BONES))
        absent = sorted(set(PHANTOMDANCE_BONES) - set(names))
        raise ValueError(
            f"{path}: bone_name must list the 24 SMPL bones once each, got {len(names)} names"
            + (f"; unknown {unknown}" if unknown else "")
            + (f"; missing {absent}" if absent else "")
        )

    positions = _array(data, "root_positions", path)
    rotations = _array(data, "rotations", path)
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) == 0:
        raise ValueError(f"{path}: root_positions must be T x 3 with T > 0, got shape {positions.shape}")
    if rotations.ndim != 3 or rotations.shape[1:] != (N_SMPL_JOINTS, 4):
        raise ValueError(f"{path}: rotations must be T x 24 x 4 (quaternions x, y, z, w), got shape {rotations.shape}")
    if len(rotations) != len(positions):
        raise ValueError(f"{path}: root_positions has {len(positions)} frames but rotations has {len(rotations)}")
    for key, array in (("root_positions", positions), ("rotations", rotations)):
        bad = ~np.isfinite(array)
        if bad.any():
            frame = int(np.argwhere(bad)[0][0])
            raise ValueError(f"{path}: {key} has {int(bad.sum())} NaN/inf values (first in frame {frame})")
    norms = np.linalg.norm(rotations, axis=-1)
    off = np.abs(norms - 1.0) > _UNIT_TOLERANCE
    if off.any():
        frame, bone = np.argwhere(off)[0]
        raise ValueError(
            f"{path}: rotations must be unit quaternions; frame {frame}, bone {names[bone]} has norm "
            f"{norms[frame, bone]:.4g}"
        )
    order = [names.index(b) for b in PHANTOMDANCE_BONES]  # file column of each SMPL joint
    return PhantomDanceFrames(path.stem, positions, rotations[:, order] / norms[:, order, None])


def local_rotations(world: np.ndarray) -> np.ndarray:
    """Local axis-angle (T, 24, 3) over the SMPL tree from world quaternions (T, 24, 4) x, y, z, w."""
    from mdlt.skeleton import SMPL_PARENTS  # imported here: it loads torch, which checking files does not need

    n = len(world)
    flat = Rotation.from_quat(world.reshape(-1, 4))
    frames = np.arange(n)[:, None] * N_SMPL_JOINTS
    child = (frames + np.arange(1, N_SMPL_JOINTS)).ravel()
    parent = (frames + np.asarray(SMPL_PARENTS[1:])).ravel()
    local = np.empty((n, N_SMPL_JOINTS, 3))
    local[:, 0] = flat[frames.ravel()].as_rotvec()
    local[:, 1:] = (flat[parent].inv() * flat[child]).as_rotvec().reshape(n, N_SMPL_JOINTS - 1, 3)
    return local


def to_motion(frames: PhantomDanceFrames, rest_joints: np.ndarray | None = None) -> Motion:
    """The checked file content as a Motion in SMPL's frame (see the module docstring).

    `rest_joints` (24, 3): the rest skeleton `trans` is for; None = the bundled one.
    """
    if rest_joints is None:
        from mdlt.skeleton import bundled_rest_joints

        rest_joints = bundled_rest_joints()
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    if rest_joints.shape != (N_SMPL_JOINTS, 3):
        raise ValueError(f"rest joints must be (24, 3), got {rest_joints.shape}")
    pelvis = frames.root_positions * UNITY_TO_SMPL_POSITION
    poses = local_rotations(frames.rotations * UNITY_TO_SMPL_QUATERNION)
    return Motion(
        name=frames.name,
        poses=poses.astype(np.float32),
        trans=(pelvis - rest_joints[0]).astype(np.float32),
        fps=MOTION_FPS,
    )


def load_motion(path: str | Path, rest_joints: np.ndarray | None = None) -> Motion:
    """A PhantomDance motion file as a Motion: SMPL local rotations, 30 fps, `trans` for `rest_joints`
    (the rest skeleton used for forward kinematics; None = the bundled one)."""
    return to_motion(read_motion_json(path), rest_joints)


@dataclass(frozen=True)
class PhantomDancePair:
    """One music–dance pair of a folder in the PhantomDance layout."""

    track: str
    motion_path: Path
    audio_path: Path


class PhantomDanceLayout:
    """Paths of a folder in the PhantomDance layout (`motion/<id>.json`, `music/<id>.wav`)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        absent = [d for d in ("motion", "music") if not (self.root / d).is_dir()]
        if absent:
            raise FileNotFoundError(
                f"{self.root}: not a PhantomDance folder: no {' or '.join(d + '/' for d in absent)} "
                "(expected motion/<id>.json and music/<id>.wav)"
            )

    def pairs(self) -> list[PhantomDancePair]:
        """Every id with both a motion and a music file, sorted; an id with only one of them is an error."""
        motions = {p.stem: p for p in (self.root / "motion").glob("*.json")}
        music = {p.stem: p for p in (self.root / "music").glob("*.wav")}
        unpaired = [f"motion/{i}.json has no music/{i}.wav" for i in sorted(set(motions) - set(music))]
        unpaired += [f"music/{i}.wav has no motion/{i}.json" for i in sorted(set(music) - set(motions))]
        if unpaired:
            raise FileNotFoundError(
                f"{self.root}: {len(unpaired)} unpaired file(s): "
                + "; ".join(unpaired[:10])
                + (" ..." if len(unpaired) > 10 else "")
            )
        if not motions:
            raise ValueError(f"{self.root}: no motion/<id>.json files")
        return [PhantomDancePair(i, motions[i], music[i]) for i in sorted(motions)]


def locate_release(path: str | Path, depth: int = 2) -> Path:
    """The folder at or below `path` (up to `depth` levels) that holds motion/ and music/."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder")
    found = []
    level = [path]
    for _ in range(depth + 1):
        found = [d for d in level if (d / "motion").is_dir() and (d / "music").is_dir()]
        if found:
            break
        level = [c for d in level for c in sorted(d.iterdir()) if c.is_dir() and not c.is_symlink()]
    if len(found) != 1:
        raise FileNotFoundError(
            f"{path}: {'several folders' if found else 'no folder'} with motion/ and music/ "
            f"(found {[str(f) for f in found]}); point at the unpacked PhantomDance folder"
        )
    return found[0]
