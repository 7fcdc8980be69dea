"""The `sync` stage: pair every audio frame with the motion frame of nearest timestamp.

Audio frame i is at time i / fps. Its pose is the motion frame whose timestamp (AIST++ keypoints2d
`timestamps`, else frame / motion fps, as the angles table's `t` records) is nearest. Audio frames
after the end of the motion (more than half a motion frame past its last timestamp) are dropped,
never padded with a repeated pose; a motion longer than its music ends with the music.

The other dances of a music piece (the dancers table of `retarget`) are paired to the same audio
frames by the same rule (`sync_dancers`); `second_dancer` gives the evaluation one of them, aligned to
a track's frames, as the human reference.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mdlt.data.aistpp import SequenceName
from mdlt.data.schema import ANGLE_COLUMNS, SCHEMA_VERSION, empty_dancers, read_table, write_table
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


def _paired(features: pd.DataFrame, angles: pd.DataFrame, what: str) -> tuple[np.ndarray, pd.DataFrame, np.ndarray]:
    """The audio frames within the motion (mask), those feature rows, and the angles (K, 4) paired to them."""
    audio_t = features["t"].to_numpy()
    motion_t = angles["t"].to_numpy()
    # A motion frame covers half an interval either side of its timestamp.
    half = 0.5 * float(np.median(np.diff(motion_t))) if len(motion_t) > 1 else 0.0
    keep = audio_t <= motion_t[-1] + half
    if not keep.any():
        raise ValueError(f"{what}: no audio frame falls within its motion ({motion_t[0]:.3f}–{motion_t[-1]:.3f} s)")
    kept = features[keep].reset_index(drop=True)
    return keep, kept, angles[list(ANGLE_COLUMNS)].to_numpy()[nearest_frames(kept["t"].to_numpy(), motion_t)]


def pair_track(
    features: pd.DataFrame, angles: pd.DataFrame, track: str, genre: str | None
) -> tuple[pd.DataFrame, TrackSync]:
    """The pairs rows of one track from its features rows and angles rows."""
    keep, kept, poses = _paired(features, angles, f"track {track!r}")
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
        raise ValueError(
            f"the angles table holds several dances to the same music {', '.join(clashes)}; "
            "keep one sequence per music id (the paper's rule: data/aistpp.select_pairs)"
        )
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
            f"only in features {sorted(audio_tracks - motion_tracks)}, "
            f"only in angles {sorted(motion_tracks - audio_tracks)}"
        )
    by_track = angles.groupby("track", sort=False)
    pieces, report = [], []
    for track, rows in features.groupby("track", sort=True):
        motion = by_track.get_group(track).sort_values("frame")
        paired, info = pair_track(rows.sort_values("frame"), motion, str(track), genre_of(dataset, str(track)))
        pieces.append(paired)
        report.append(info)
    return pd.concat(pieces, ignore_index=True), report


def write_pairs(
    features_path: str | Path, angles_path: str | Path, dataset: str, fps: float, out: str | Path, sidecar: str | Path
) -> pd.DataFrame:
    """Read the features and angles tables, pair them, write the pairs parquet and its JSON sidecar."""
    check_outputs(
        {"the features table": features_path, "the angles table": angles_path},
        {"the pairs table": out, "the sidecar": sidecar},
    )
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


def sync_dancers(features: pd.DataFrame, dancers: pd.DataFrame) -> pd.DataFrame:
    """The other dances (a dancers table of motion frames) paired to their tracks' audio frames.

    Each dance as `pair_track` pairs a track's own: audio frame i gets the motion frame of nearest
    timestamp, audio frames after its end are dropped. Rows `track`, `dancer`, `frame`, `t` (the audio
    frame's), `q1..q4`, sorted by track, dancer, frame. A dance whose track has no features is an error.
    """
    missing = sorted(set(dancers["track"]) - set(features["track"]))
    if missing:
        raise ValueError(f"the dancers table has tracks the features table lacks: {missing[:10]}")
    audio = {track: rows.sort_values("frame") for track, rows in features[["track", "frame", "t"]].groupby("track")}
    pieces = []
    for (track, dancer), motion in dancers.groupby(["track", "dancer"], sort=True):
        _, kept, poses = _paired(audio[track], motion.sort_values("frame"), f"track {track!r} dancer {dancer!r}")
        rows = kept.assign(dancer=str(dancer))[["track", "dancer", "frame", "t"]]
        pieces.append(pd.concat([rows, pd.DataFrame(poses.astype(np.float32), columns=list(ANGLE_COLUMNS))], axis=1))
    return pd.concat(pieces, ignore_index=True) if pieces else empty_dancers()


def write_dancer_pairs(features_path: str | Path, dancers_path: str | Path, out: str | Path) -> pd.DataFrame:
    """Read the features table and the dancers table of `retarget`, pair them (`sync_dancers`), write `out`."""
    check_outputs({"the features table": features_path, "the dancers table": dancers_path}, {"the dancers pairs": out})
    pairs = sync_dancers(read_table(features_path, "features"), read_table(dancers_path, "dancers"))
    write_table(pairs, out, "dancers")
    return pairs


def second_dancer(dancers: pd.DataFrame, track: str, n_frames: int) -> np.ndarray | None:
    """Another dancer's dance of `track`'s music as (n_frames, 4) float64 angles on the track's frames 0..n-1.

    `dancers` is the sync stage's dancers table (data/pairs/<dataset>.dancers.parquet); the dance is
    its first dancer of `track` by name. A recorded dance ends up to 0.5 s before its music, so frames
    it lacks at the end hold its last pose (and frames beyond `n_frames` are cut). None when the track
    has no other dancer.
    """
    if n_frames < 1:
        raise ValueError(f"second_dancer: n_frames must be >= 1, got {n_frames}")
    rows = dancers[dancers["track"] == track]
    if rows.empty:
        return None
    first = min(rows["dancer"])
    rows = rows[rows["dancer"] == first].sort_values("frame")
    if not np.array_equal(rows["frame"].to_numpy(), np.arange(len(rows))):
        raise ValueError(f"track {track!r} dancer {first!r}: frames are not 0..{len(rows) - 1} without gaps")
    angles = rows[list(ANGLE_COLUMNS)].to_numpy(np.float64)
    return angles[np.minimum(np.arange(n_frames), len(angles) - 1)]
