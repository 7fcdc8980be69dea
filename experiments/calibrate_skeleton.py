"""Calibrate the bundled rest skeleton on AIST++ keypoints3d (docs/retargeting.md, section 1).

Fits `mdlt.skeleton.fit_rest_joints` on the three 576-frame sequences of the shared AIST++ sample,
writes src/mdlt/skeleton_aistpp.json, and prints, per sequence, how far the right arm of each rest
skeleton is from the data set's own keypoints3d_optim; `gJS_sFM_cAll_d02_mJS4_ch09` (another dancer,
free style) is kept out of the fit as the check.

    python experiments/calibrate_skeleton.py [--sample ../shared/data/aistpp-sample] [--write]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mdlt.data import safe_pickle
from mdlt.retarget import arm_agreement
from mdlt.skeleton import (
    CALIBRATED_SKELETON,
    SMPL_JOINT_NAMES,
    anthropometric_rest_joints,
    fit_rest_joints,
    forward_kinematics,
    rest_joints_from_offsets,
)

FIT = ("gBR_sBM_cAll_d04_mBR2_ch08", "gBR_sBM_cAll_d06_mBR2_ch06", "gJS_sBM_cAll_d03_mJS2_ch07")
CHECK = ("gJS_sFM_cAll_d02_mJS4_ch09",)
RIDGE = 1e-4  # per frame and keypoint, towards the anthropometric offsets (fixed before fitting)


def sample_sequence(sample: Path, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(poses (N, 24, 3), trans (N, 3), keypoints3d_optim (N, 17, 3)), both in SMPL model units.

    AIST++ fits SMPL at a per-sequence scale: keypoints (cm) ≈ smpl_scaling × FK(poses, smpl_trans /
    smpl_scaling), so both divide by smpl_scaling.
    """
    motion = safe_pickle.load(sample / "annotations" / "motions" / f"{name}.pkl")
    points = safe_pickle.load(sample / "annotations" / "keypoints3d" / f"{name}.pkl")["keypoints3d_optim"]
    scale = float(np.asarray(motion["smpl_scaling"]).ravel()[0])
    poses = np.asarray(motion["smpl_poses"], dtype=np.float64).reshape(-1, 24, 3)
    return poses, np.asarray(motion["smpl_trans"], dtype=np.float64) / scale, np.asarray(points, np.float64) / scale


def agreement_table(sample: Path, skeletons: dict[str, np.ndarray]) -> list[dict]:
    """Median per-frame angles (degrees) of `arm_agreement`, per skeleton and sequence."""
    rows = []
    for name in FIT + CHECK:
        poses, trans, keypoints = sample_sequence(sample, name)
        for skeleton, rest in skeletons.items():
            joints, _ = forward_kinematics(poses, trans, rest)
            medians = {k: float(np.median(v)) for k, v in arm_agreement(joints, keypoints).items()}
            rows.append({"skeleton": skeleton, "sequence": name, "role": "fit" if name in FIT else "check", **medians})
    return rows


def calibrate(sample: Path) -> np.ndarray:
    return fit_rest_joints([sample_sequence(sample, name) for name in FIT], anthropometric_rest_joints(), RIDGE)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sample", type=Path, default=Path("../shared/data/aistpp-sample"))
    parser.add_argument(
        "--smpl-reference",
        type=Path,
        default=Path("../shared/data/smpl-skeleton/skel_smpl_neutral.npz"),
        help="SMPL's neutral rest skeleton, compared against only (never bundled)",
    )
    parser.add_argument("--write", action="store_true", help=f"write the fit to {CALIBRATED_SKELETON}")
    args = parser.parse_args()
    rest = calibrate(args.sample)
    if args.write:
        head = json.dumps(
            {
                "about": "mdlt's rest skeleton calibrated on AIST++ keypoints3d_optim "
                "(experiments/calibrate_skeleton.py); "
                "AIST++ annotations CC BY 4.0, Li et al., AI Choreographer, ICCV 2021",
                "fitted_on": list(FIT),
                "ridge": RIDGE,
                "units": "SMPL model units (metres of the fitted body)",
                "joints": list(SMPL_JOINT_NAMES),
            },
            indent=1,
        )
        rows = ",\n".join(f"  {json.dumps(np.round(joint, 6).tolist())}" for joint in rest)  # a joint per line
        CALIBRATED_SKELETON.write_text(f'{head[:-2]},\n "rest_joints": [\n{rows}\n ]\n}}\n')
    skeletons = {"anthropometric": anthropometric_rest_joints(), "calibrated": rest}
    if args.smpl_reference.is_file():
        skeletons["SMPL reference"] = rest_joints_from_offsets(np.load(args.smpl_reference)["offsets"])
    rows = agreement_table(args.sample, skeletons)
    columns = ("upper_arm", "upper_arm_base", "forearm_base", "elbow")
    print(f"| skeleton | sequence | role | {' | '.join(columns)} |")
    print("|---|---|---|" + "---|" * len(columns))
    for row in rows:
        print(
            f"| {row['skeleton']} | {row['sequence']} | {row['role']} | "
            + " | ".join(f"{row[c]:.1f}°" for c in columns)
            + " |"
        )


if __name__ == "__main__":
    main()
