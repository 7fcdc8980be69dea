"""The AIST++ reader: sequence names, pair selection, motions, keypoints and timestamps.

It reads any folder in the AIST++ on-disk layout, the real release and the synthetic set alike:

    annotations/motions/<seq>.pkl       smpl_poses (N,72), smpl_trans (N,3) scaled, smpl_scaling (1,)
    annotations/keypoints3d/<seq>.pkl   keypoints3d, keypoints3d_optim (N,17,3) cm (optional)
    annotations/keypoints2d/<seq>.pkl   timestamps (N,) int64 µs (optional)
    annotations/splits/crossmodal_{train,val,test}.txt, annotations/ignore_list.txt
    audio/<music_id>.wav (or .mp3)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdlt.data import safe_pickle
from mdlt.data.motion import N_SMPL_JOINTS, Motion

GENRES = ("BR", "PO", "LO", "MH", "LH", "HO", "WA", "KR", "JS", "JB")
PIECES_PER_GENRE = 6
MOTION_FPS = 60.0
SPLIT_FILES = ("crossmodal_train.txt", "crossmodal_val.txt", "crossmodal_test.txt")
AUDIO_SUFFIXES = (".wav", ".mp3")

_NAME = re.compile(
    r"^g(?P<genre>[A-Z]{2})_s(?P<situation>BM|FM)_c(?P<camera>\w+?)_d(?P<dancer>\d+)"
    r"_m(?P<music_genre>[A-Z]{2})(?P<index>\d)_ch(?P<choreo>\d+)$"
)


@dataclass(frozen=True)
class SequenceName:
    """The parts of `g<GG>_s<BM|FM>_c<cam>_d<dancer>_m<GG><idx>_ch<choreo>`."""

    name: str
    genre: str
    situation: str
    camera: str
    dancer: int
    music_id: str
    choreo: int

    @classmethod
    def parse(cls, name: str) -> SequenceName:
        match = _NAME.match(name)
        if match is None:
            raise ValueError(f"{name!r} is not an AIST++ sequence name (g<GG>_s<BM|FM>_c.._d.._m<GG><i>_ch..)")
        music_id = f"m{match['music_genre']}{match['index']}"
        check_music_id(music_id)
        return cls(
            name=name,
            genre=match["genre"],
            situation=match["situation"],
            camera=match["camera"],
            dancer=int(match["dancer"]),
            music_id=music_id,
            choreo=int(match["choreo"]),
        )


def check_music_id(music_id: str) -> tuple[str, int]:
    """Split a music id like `mBR2` into (genre, index); ValueError for an unknown id."""
    match = re.fullmatch(r"m([A-Z]{2})(\d)", music_id)
    if match is None or match[1] not in GENRES or int(match[2]) >= PIECES_PER_GENRE:
        raise ValueError(
            f"unknown AIST++ music id {music_id!r}: expected m<genre><0-5> with genre in {', '.join(GENRES)}"
        )
    return match[1], int(match[2])


def music_tempo(music_id: str) -> float:
    """The tempo (BPM) AIST++ encodes in a music id: 80 + 10·idx, House 110 + 5·idx."""
    genre, index = check_music_id(music_id)
    return 110.0 + 5.0 * index if genre == "HO" else 80.0 + 10.0 * index


def _read_name_list(path: Path) -> list[str]:
    names = [line.strip() for line in path.read_text().splitlines()]
    return [n for n in names if n]


def select_pairs(sequences: list[str], ignore: list[str]) -> dict[str, str]:
    """The paper's one choreography per music piece: music id -> sequence name.

    Sequences in `ignore` are removed, the rest sorted by name, and for each music id the first
    one is kept.
    """
    ignored = set(ignore)
    pairs: dict[str, str] = {}
    for name in sorted(set(sequences) - ignored):
        pairs.setdefault(SequenceName.parse(name).music_id, name)
    return dict(sorted(pairs.items()))


def select_others(sequences: list[str], ignore: list[str]) -> dict[str, list[str]]:
    """The other dances of each music piece: music id -> the usable sequences `select_pairs` does not keep.

    The same rule's candidates (not in `ignore`, sorted by name) after the first, which is the pair's
    own dance; music ids with a single usable sequence are absent.
    """
    ignored = set(ignore)
    by_music: dict[str, list[str]] = {}
    for name in sorted(set(sequences) - ignored):
        by_music.setdefault(SequenceName.parse(name).music_id, []).append(name)
    return {music: names[1:] for music, names in sorted(by_music.items()) if len(names) > 1}


@dataclass(frozen=True)
class Pair:
    """One selected music–dance pair and the files it lives in."""

    music_id: str
    sequence: str
    motion_path: Path
    audio_path: Path
    keypoints2d_path: Path | None

    @property
    def genre(self) -> str:
        return self.music_id[1:3]


class AistppLayout:
    """Paths and name lists of a folder in the AIST++ layout."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.annotations = self.root / "annotations"
        if not self.annotations.is_dir():
            raise FileNotFoundError(f"{self.annotations}: missing; not an AIST++ folder")

    def motion_path(self, sequence: str) -> Path:
        return self.annotations / "motions" / f"{sequence}.pkl"

    def keypoints2d_path(self, sequence: str) -> Path:
        return self.annotations / "keypoints2d" / f"{sequence}.pkl"

    def keypoints3d_path(self, sequence: str) -> Path:
        return self.annotations / "keypoints3d" / f"{sequence}.pkl"

    def audio_path(self, music_id: str) -> Path | None:
        for suffix in AUDIO_SUFFIXES:
            path = self.root / "audio" / f"{music_id}{suffix}"
            if path.is_file():
                return path
        return None

    def sequences(self) -> list[str]:
        """Union of the split lists present (train, val, test), sorted."""
        split_dir = self.annotations / "splits"
        files = [split_dir / f for f in SPLIT_FILES if (split_dir / f).is_file()]
        if not files:
            raise FileNotFoundError(f"{split_dir}: none of {', '.join(SPLIT_FILES)} found")
        names = sorted({n for f in files for n in _read_name_list(f)})
        if not names:
            raise ValueError(f"{split_dir}: the split lists are empty")
        return names

    def ignore_list(self) -> list[str]:
        path = self.annotations / "ignore_list.txt"
        return _read_name_list(path) if path.is_file() else []

    def pairs(self, genres: list[str] | None = None) -> list[Pair]:
        """The selected pairs (optionally of some genres), each checked to have its motion and music."""
        selected = select_pairs(self.sequences(), self.ignore_list())
        result = []
        for music_id, sequence in selected.items():
            if genres is not None and music_id[1:3] not in genres:
                continue
            motion = self.motion_path(sequence)
            if not motion.is_file():
                raise FileNotFoundError(f"{motion}: motion of selected sequence {sequence} is missing")
            audio = self.audio_path(music_id)
            if audio is None:
                raise FileNotFoundError(
                    f"{self.root / 'audio'}: no {music_id}.wav or {music_id}.mp3 for sequence {sequence}"
                )
            k2d = self.keypoints2d_path(sequence)
            result.append(Pair(music_id, sequence, motion, audio, k2d if k2d.is_file() else None))
        if not result:
            raise ValueError(f"{self.root}: no music–dance pairs selected (genres: {genres})")
        return result

    def others(self) -> dict[str, list[tuple[str, Path, Path | None]]]:
        """Music id -> its other dances (`select_others`) as (sequence, motion path, keypoints2d path or None),
        each checked to have its motion."""
        result = {}
        for music_id, sequences in select_others(self.sequences(), self.ignore_list()).items():
            dances = []
            for sequence in sequences:
                motion, k2d = self.motion_path(sequence), self.keypoints2d_path(sequence)
                if not motion.is_file():
                    raise FileNotFoundError(
                        f"{motion}: motion of listed sequence {sequence} (another dance of {music_id}) is missing"
                    )
                dances.append((sequence, motion, k2d if k2d.is_file() else None))
            result[music_id] = dances
        return result


def _require(obj: object, keys: tuple[str, ...], path: Path) -> dict:
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: expected a dict, got {type(obj).__name__}")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise ValueError(f"{path}: missing keys {missing} (has {sorted(obj)})")
    return obj


# No motion has joint rotations beyond this (axis-angle, rad): larger values are damage, not dance.
MAX_ROTATION_RAD = 1000.0


def _finite(array: np.ndarray, what: str, path: Path, bound: float | None = None) -> None:
    """ValueError naming `path` unless `array` holds real, finite numbers (within ±`bound`)."""
    if array.dtype.kind not in "fiu":  # bool, complex, strings and objects are not coordinates
        raise ValueError(f"{path}: {what} must hold real numbers, got dtype {array.dtype}")
    bad = ~np.isfinite(array)
    if bad.any():
        raise ValueError(f"{path}: {what} has {int(bad.sum())} NaN/inf values")
    if bound is not None and np.abs(array).max() > bound:
        raise ValueError(f"{path}: {what} reaches {np.abs(array).max():.3g}, beyond ±{bound:g}: not a motion")


def load_timestamps(path: str | Path) -> np.ndarray:
    """Frame timestamps (N,) int64 µs from a keypoints2d pickle; strictly increasing."""
    path = Path(path)
    data = _require(safe_pickle.load(path), ("timestamps",), path)
    stamps = np.asarray(data["timestamps"])
    if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
        raise ValueError(f"{path}: timestamps must be a 1-d integer array, got {stamps.dtype} {stamps.shape}")
    if len(stamps) > 1 and np.any(np.diff(stamps) <= 0):
        raise ValueError(f"{path}: timestamps are not strictly increasing")
    return stamps.astype(np.int64)


def fps_from_timestamps(stamps: np.ndarray) -> float:
    """Frame rate implied by µs timestamps (mean frame interval over the whole sequence)."""
    if len(stamps) < 2:
        raise ValueError("need at least two timestamps to measure a frame rate")
    return float((len(stamps) - 1) * 1e6 / (stamps[-1] - stamps[0]))


def load_motion(path: str | Path, keypoints2d_path: str | Path | None = None) -> Motion:
    """An SMPL motion pickle as a Motion in metres (trans / smpl_scaling), 60 fps.

    With `keypoints2d_path`, the frame timestamps come from that file and must match in count.
    """
    path = Path(path)
    data = _require(safe_pickle.load(path), ("smpl_poses", "smpl_trans", "smpl_scaling"), path)
    poses = np.asarray(data["smpl_poses"])
    trans = np.asarray(data["smpl_trans"])
    scaling = np.asarray(data["smpl_scaling"], dtype=np.float64).reshape(-1)
    if poses.ndim != 2 or poses.shape[1] != N_SMPL_JOINTS * 3 or len(poses) == 0:
        raise ValueError(f"{path}: smpl_poses must be (N, 72) with N > 0, got {poses.shape}")
    if trans.shape != (len(poses), 3):
        raise ValueError(f"{path}: smpl_trans must be ({len(poses)}, 3), got {trans.shape}")
    if scaling.shape != (1,) or not np.isfinite(scaling[0]) or scaling[0] <= 0:
        raise ValueError(f"{path}: smpl_scaling must be one positive number, got {data['smpl_scaling']!r}")
    _finite(poses, "smpl_poses", path, MAX_ROTATION_RAD)
    _finite(trans, "smpl_trans", path)
    timestamps = None
    if keypoints2d_path is not None:
        timestamps = load_timestamps(keypoints2d_path)
        if len(timestamps) != len(poses):
            raise ValueError(f"{keypoints2d_path}: {len(timestamps)} timestamps but {path} has {len(poses)} frames")
    return Motion(
        name=path.stem,
        poses=poses.astype(np.float32).reshape(-1, N_SMPL_JOINTS, 3),
        trans=(trans / scaling[0]).astype(np.float32),
        fps=fps_from_timestamps(timestamps) if timestamps is not None else MOTION_FPS,
        timestamps=timestamps,
    )


@dataclass(frozen=True)
class Keypoints3D:
    """COCO-17 joint positions in metres; `nan_frames` lists frames with any NaN in the raw array."""

    name: str
    points: np.ndarray  # (N, 17, 3) float64, metres, y up
    optimised: np.ndarray | None  # (N, 17, 3) the release's keypoints3d_optim, when present
    nan_frames: np.ndarray  # (M,) int indices of frames of `points` with a NaN


def load_keypoints3d(path: str | Path) -> Keypoints3D:
    """A keypoints3d pickle (centimetres in the file) in metres, with its NaN frames reported."""
    path = Path(path)
    data = _require(safe_pickle.load(path), ("keypoints3d",), path)
    points = np.asarray(data["keypoints3d"], dtype=np.float64)
    if points.ndim != 3 or points.shape[1:] != (17, 3):
        raise ValueError(f"{path}: keypoints3d must be (N, 17, 3), got {points.shape}")
    optimised = data.get("keypoints3d_optim")
    if optimised is not None:
        optimised = np.asarray(optimised, dtype=np.float64)
        if optimised.shape != points.shape:
            raise ValueError(f"{path}: keypoints3d_optim {optimised.shape} != keypoints3d {points.shape}")
        optimised = optimised / 100.0
    nan_frames = np.flatnonzero(np.isnan(points).any(axis=(1, 2)))
    return Keypoints3D(path.stem, points / 100.0, optimised, nan_frames)


def check_genres(genres: list[str] | tuple[str, ...] | None) -> tuple[str, ...] | None:
    """`genres` as a tuple of known AIST++ genre codes (None = all); ValueError for an unknown code."""
    if genres is None:
        return None
    unknown = [g for g in genres if g not in GENRES]
    if unknown or not genres:
        raise ValueError(f"genres {list(genres)!r}: expected some of {', '.join(GENRES)}")
    return tuple(genres)


@dataclass(frozen=True)
class ReleasePairs:
    """The pairs a local AIST++ copy yields, and why any music piece its split lists name is left out."""

    pairs: list[Pair]
    dropped: dict[str, str]  # music id -> why it has no pair
    substituted: dict[str, str]  # music id -> which dance stands in for the paper's absent one


def validate_release(root: str | Path, genres: list[str] | tuple[str, ...] | None = None) -> ReleasePairs:
    """The pairs of an AIST++ copy, whole or partial (optionally of some genres), after checking its layout.

    The rule for partial copies, which researchers often start from: the paper's pair rule
    (`select_pairs`) runs over the listed sequences whose motion file the copy has, so a whole copy
    gets exactly the paper's pairs, and a piece whose paper dance is absent gets its first present one
    (`substituted`). A piece with no motion file, or no music file, is dropped (`dropped`, with the
    reason). No pair at all is an error naming what is missing. The ignore list is required: without it
    the rule would silently pick other sequences than the paper's.
    """
    genres = check_genres(genres)
    layout = AistppLayout(root)
    ignore = layout.annotations / "ignore_list.txt"
    if not ignore.is_file():
        raise FileNotFoundError(f"{ignore}: missing; the pair selection needs the release's ignore list")
    listed, ignored = layout.sequences(), layout.ignore_list()
    paper = select_pairs(listed, ignored)
    present = select_pairs([s for s in listed if layout.motion_path(s).is_file()], ignored)
    if genres is not None:
        paper = {m: s for m, s in paper.items() if m[1:3] in genres}
    if not paper:
        raise ValueError(f"{layout.annotations / 'splits'}: the split lists name no sequence of genres {genres}")
    dropped, substituted, pairs = {}, {}, []
    for music_id, sequence in paper.items():
        audio = layout.audio_path(music_id)
        if music_id not in present:
            dropped[music_id] = f"no motion file (annotations/motions/{sequence}.pkl is the paper's dance)"
        elif audio is None:
            dropped[music_id] = f"no music file (audio/{music_id}.wav or .mp3)"
        else:
            chosen = present[music_id]
            if chosen != sequence:
                substituted[music_id] = f"{chosen} (the paper's {sequence} is absent)"
            k2d = layout.keypoints2d_path(chosen)
            pairs.append(Pair(music_id, chosen, layout.motion_path(chosen), audio, k2d if k2d.is_file() else None))
    if not pairs:
        shown = "\n  ".join(f"{m}: {why}" for m, why in list(dropped.items())[:12])
        more = f"\n  ... and {len(dropped) - 12} more" if len(dropped) > 12 else ""
        raise FileNotFoundError(
            f"{layout.root}: this AIST++ copy has no complete pair (motion and music) of the "
            f"{len(paper)} music pieces its split lists name:\n  {shown}{more}"
        )
    return ReleasePairs(pairs, dropped, substituted)
