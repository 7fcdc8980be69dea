"""The `sync` stage: pair every audio frame with the motion frame of nearest timestamp.

Audio frame i is at time i / fps. Its pose is the motion frame whose timestamp (AIST++ keypoints2d
`timestamps`, else frame / motion fps, as the angles table's `t` records) is nearest. Audio frames
after the end of the motion (more than half a motion frame past its last timestamp) are dropped,
never padded with a repeated pose; a motion longer than its music ends with the music.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mdlt.data.aistpp import SequenceName
from mdlt.data.schema import ANGLE_COLUMNS, SCHEMA_VERSION, read_table, write_table
from mdlt.fileio import atomic_path, check_outputs


@dataclass(frozen=True)
class TrackSync:
    """What pairing did to one track."""

    track: str
    frames: int  # audio frames kept, each with its pose
    dropped: int  # audio frames after the end of the motion


def nearest_frames(audio_times: np.ndarray, motion_times: np.ndarray) -> np.ndarray:
    """Index of the motion timestamp nearest to each audio time (ties go to the earlier frame)."""
    if len(motion_times) == 0:
        raise ValueError("a motion with no frames cannot be paired")
    if np.any(np.diff(motion_times) <= 0):
        raise ValueError("motion timestamps must be strictly increasing")
    if len(motion_times) == 1:
        return np.zeros(len(audio_times), dtype=np.int64)
    right = np.clip(np.searchsorted(motion_times, audio_times), 1, len(motion_times) - 1)
    left = right - 1
    take_right = np.abs(motion_times[right] - audio_times) < np.abs(audio_times - motion_times[left])
    return np.where(take_right, right, left).astype(np.int64)


def genre_of(dataset: str, track: str) -> str | None:
    """The genre code of a track: the music id's (`mBR2` -> BR) for AIST++ and synthetic, else None."""
    return track[1:3] if dataset in ("synthetic", "aistpp") else None


def pair_track(features: pd.DataFrame, angles: pd.DataFrame, track: str, genre: str | None) -> tuple[pd.DataFrame, TrackSync]:
    """The pairs rows of one track from its features rows and angles rows."""
    audio_t = features["t"].to_numpy()
    motion_t = angles["t"].to_numpy()
    # A motion frame covers half an interval either side of its timestamp.
    half = 0.5 * float(np.median(np.diff(motion_t))) if len(motion_t) > 1 else 0.0
    keep = audio_t <= motion_t[-1] + half
    if not keep.any():
        raise ValueError(f"track {track!r}: no audio frame falls within its motion ({motion_t[0]:.3f}–{motion_t[-1]:.3f} s)")
    kept = features[keep].reset_index(drop=True)
    poses = angles[list(ANGLE_COLUMNS)].to_numpy()[nearest_frames(kept["t"].to_numpy(), motion_t)]
    rows = pd.concat(
        [
            kept[["track"]],
            pd.DataFrame({"genre": pd.Series([genre] * len(kept), dtype="str" if genre else object)}),
            kept.drop(columns=["track"]),
            pd.DataFrame(poses.astype(np.float32), columns=list(ANGLE_COLUMNS)),
        ],
        axis=1,
    )
    return rows, TrackSync(track, int(keep.sum()), int((~keep).sum()))


def music_id_tracks(angles: pd.DataFrame) -> pd.DataFrame:
    """AIST++ angles with sequence-name tracks (`mdlt retarget` names tracks by file) renamed to their
    music ids, as the features table names them; tracks that are already music ids stay."""
    names = {str(track) for track in angles["track"].unique()}
    renamed = {name: SequenceName.parse(name).music_id for name in names if name.startswith("g")}
    if not renamed:
        return angles
    targets = [renamed.get(name, name) for name in names]
    clashes = sorted({music for music in targets if targets.count(music) > 1})
    if clashes:
        raise ValueError(f"the angles table holds several dances to the same music {', '.join(clashes)}; "
                         "keep one sequence per music id (the paper's rule: data/aistpp.select_pairs)")
    return angles.assign(track=angles["track"].map(lambda track: renamed.get(str(track), str(track))))


def sync_tables(features: pd.DataFrame, angles: pd.DataFrame, dataset: str) -> tuple[pd.DataFrame, list[TrackSync]]:
    """The pairs table of every track present in both tables, and what pairing did per track.

    A track in only one of the two tables is an error: it would silently vanish from training.
    """
    if dataset == "aistpp":
        angles = music_id_tracks(angles)
    audio_tracks, motion_tracks = set(features["track"]), set(angles["track"])
    if audio_tracks != motion_tracks:
        raise ValueError(
            "features and angles cover different tracks: "
            f"only in features {sorted(audio_tracks - motion_tracks)}, only in angles {sorted(motion_tracks - audio_tracks)}"
        )
    by_track = angles.groupby("track", sort=False)
    pieces, report = [], []
    for track, rows in features.groupby("track", sort=True):
        motion = by_track.get_group(track).sort_values("frame")
        paired, info = pair_track(rows.sort_values("frame"), motion, str(track), genre_of(dataset, str(track)))
        pieces.append(paired)
        report.append(info)
    return pd.concat(pieces, ignore_index=True), report


def write_pairs(features_path: str | Path, angles_path: str | Path, dataset: str, fps: float,
                out: str | Path, sidecar: str | Path) -> pd.DataFrame:
    """Read the features and angles tables, pair them, write the pairs parquet and its JSON sidecar."""
    check_outputs({"the features table": features_path, "the angles table": angles_path},
                  {"the pairs table": out, "the sidecar": sidecar})
    features = read_table(features_path, "features")
    angles = read_table(angles_path, "angles")
    pairs, report = sync_tables(features, angles, dataset)
    write_table(pairs, out, "pairs")
    info = {
        "schema_version": SCHEMA_VERSION,
        "dataset": dataset,
        "fps": fps,
        "tracks": len(report),
        "frames": int(len(pairs)),
        "dropped_frames": int(sum(r.dropped for r in report)),
        "per_track": {r.track: {"frames": r.frames, "dropped": r.dropped} for r in report},
    }
    with atomic_path(sidecar) as tmp:
        tmp.write_text(json.dumps(info, indent=1) + "\n")
    return pairs
