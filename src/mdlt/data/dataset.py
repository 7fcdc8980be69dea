"""One view of every data set: the music–dance tracks of a raw folder and their motions.

Later stages (features, retarget, sync) list tracks and load motions only through here, so they do
not care which data set they get. A track is one music piece with its one selected dance; its name
is the music id (AIST++ and synthetic, e.g. `mBR2`) or the PhantomDance id. Where a music piece has
more dances (AIST++ and synthetic: other dancers, other choreographies), the track lists them as
`others`, the human reference the evaluation scores against the selected one; PhantomDance has none.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdlt.config import DATASETS
from mdlt.data.aistpp import AistppLayout
from mdlt.data.aistpp import load_motion as load_aistpp
from mdlt.data.motion import Motion
from mdlt.data.phantomdance import PhantomDanceLayout
from mdlt.data.phantomdance import load_motion as load_phantomdance


@dataclass(frozen=True)
class OtherDance:
    """Another dance of a track's music: a listed, not ignored sequence after the pair rule's first."""

    sequence: str  # AIST++ sequence name, e.g. gBR_sBM_cAll_d05_mBR2_ch09
    motion_path: Path
    keypoints2d_path: Path | None = None  # its frame timestamps, when present


@dataclass(frozen=True)
class Track:
    """One music–dance pair of a raw data set folder."""

    track: str  # music id (AIST++, synthetic) or PhantomDance id
    genre: str | None  # AIST++ genre code; None where the data set has no genres
    audio_path: Path
    motion_path: Path
    keypoints2d_path: Path | None = None  # AIST++ frame timestamps, when present
    others: tuple[OtherDance, ...] = ()  # the music's other dances, sorted by sequence name


def list_tracks(dataset: str, raw_dir: str | Path) -> list[Track]:
    """The tracks of `raw_dir` (the `download` stage's output for `dataset`), sorted by name."""
    if dataset not in DATASETS:
        raise ValueError(f"unknown dataset {dataset!r}: expected one of {', '.join(DATASETS)}")
    if dataset in ("synthetic", "aistpp"):
        layout = AistppLayout(raw_dir)
        others = layout.others()
        return [
            Track(
                p.music_id,
                p.genre,
                p.audio_path,
                p.motion_path,
                p.keypoints2d_path,
                tuple(OtherDance(*dance) for dance in others.get(p.music_id, [])),
            )
            for p in layout.pairs()
        ]
    return [Track(p.track, None, p.audio_path, p.motion_path) for p in PhantomDanceLayout(raw_dir).pairs()]


def load_track_motion(dataset: str, track: Track, rest_joints: np.ndarray | None = None) -> Motion:
    """The dance of `track` as a Motion (SMPL local rotations, metres, its own frame rate).

    PhantomDance records the pelvis position, not SMPL's translation, so its `trans` depends on the
    rest skeleton (24, 3) the caller uses for forward kinematics: pass it as `rest_joints` (default:
    the bundled skeleton, `mdlt.skeleton.bundled_rest_joints`). AIST++ records the translation and
    ignores it.
    """
    if dataset in ("synthetic", "aistpp"):
        return load_aistpp(track.motion_path, track.keypoints2d_path)
    if dataset == "phantomdance":
        return load_phantomdance(track.motion_path, rest_joints)
    raise ValueError(f"unknown dataset {dataset!r}: expected one of {', '.join(DATASETS)}")


def load_other_motion(dataset: str, other: OtherDance) -> Motion:
    """Another dance of a track's music (`Track.others`) as a Motion named by its sequence."""
    if dataset in ("synthetic", "aistpp"):
        return load_aistpp(other.motion_path, other.keypoints2d_path)
    raise ValueError(f"dataset {dataset!r} has one dance per music piece: no other dances to load")
