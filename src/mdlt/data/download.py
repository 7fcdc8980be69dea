"""The `download` stage: every data set into its raw layout under data/raw/<dataset>/.

* synthetic: generated (AIST++ layout).
* aistpp: from a local copy (`root`) or downloaded (annotation archive + music), either way checked
  and trimmed to what the pipeline reads, in the AIST++ layout:
      annotations/motions/<seq>.pkl       the selected sequences' SMPL motions, byte for byte
      annotations/keypoints2d/<seq>.pkl   their frame `timestamps` only (the 2-d keypoints are unused)
      annotations/splits/*.txt            the split lists (restricted to the chosen genres)
      annotations/ignore_list.txt         the ignore list
      audio/<music_id>.wav (or .mp3)      the music of the selected pairs
      aistpp.json                         where it came from, and each pair's frames and music
* phantomdance: from the unpacked folder (`root`) or the downloaded zip (`archive`), every pair
  checked, in its own layout: motion/<id>.json, music/<id>.wav, phantomdance.json.

Every output folder is built beside its destination and moved into place only when complete.
"""

from __future__ import annotations

import json
import pickle
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import soundfile as sf
from tqdm import tqdm

from mdlt.data.aistpp import (
    SPLIT_FILES,
    AistppLayout,
    check_genres,
    load_motion,
    select_pairs,
    validate_release,
)
from mdlt.data.archive import SafeArchive, check_archive
from mdlt.data.fetch import FetchConfig, Manifest, Remote, default_download_dir, fetch, sha256_of
from mdlt.data.phantomdance import PhantomDanceLayout, locate_release, read_motion_json
from mdlt.data.synthetic import SynthConfig, generate
from mdlt.fileio import atomic_dir

# Official addresses (docs/data.md): the AIST++ annotation release (Google, CC BY 4.0) and the
# AIST Dance Video Database's music (AIST, its own terms of use).
AISTPP_ANNOTATIONS_URL = "https://storage.googleapis.com/aist_plusplus_public/20210308/fullset.zip"
AISTDANCEDB_MUSIC_URL = "https://aistdancedb.ongaaccel.jp/v1.0.0/audio/wav.zip"
PHANTOMDANCE_PAGE = "https://github.com/libuyu/PhantomDanceDataset"


@dataclass(frozen=True)
class AistppSource:
    """Where AIST++ comes from (defaults match params.yaml `data.aistpp`)."""

    root: Path | None = None  # an unpacked release (annotations/, audio/); None = download
    genres: tuple[str, ...] | None = None  # genre codes to keep; None = all 10 (60 pairs)
    download_dir: Path | None = None  # where downloads are kept and resumed; None = ~/.cache/mdlt
    manifest: Path = Path("manifests/downloads.json")  # recorded sizes and SHA-256 of downloads
    annotations: Remote = Remote("aistpp_fullset.zip", (AISTPP_ANNOTATIONS_URL,))
    music: Remote = Remote("aistdancedb_wav.zip", (AISTDANCEDB_MUSIC_URL,))
    fetch: FetchConfig = field(default_factory=FetchConfig)

    def __post_init__(self) -> None:
        check_genres(self.genres)


@dataclass(frozen=True)
class PhantomDanceSource:
    """Where PhantomDance comes from (defaults match params.yaml `data.phantomdance`)."""

    root: Path | None = None  # the unpacked data set (a folder holding motion/ and music/)
    archive: Path | None = None  # or the zip downloaded from the data set's page


DataSource = SynthConfig | AistppSource | PhantomDanceSource  # params.yaml `data.<dataset>`


def acquire(source: DataSource, out_dir: str | Path, progress: bool = True) -> Path:
    """Write the data set `source` describes to `out_dir` in its raw layout (the download stage)."""
    if isinstance(source, SynthConfig):
        return generate(out_dir, source, progress=progress)
    if isinstance(source, AistppSource):
        if source.root is not None:
            return import_aistpp(source.root, out_dir, source.genres, progress=progress)
        return download_aistpp(source, out_dir, progress)
    if isinstance(source, PhantomDanceSource):
        return import_phantomdance(source, out_dir, progress)
    raise TypeError(f"not a data source: {source!r}")


# ----------------------------------------------------------------------------------------------
# Checks shared by both data sets


def _check_audio(path: Path) -> dict[str, float]:
    """Sample rate and duration of a music file; ValueError naming it if unreadable or empty."""
    try:
        info = sf.info(str(path))
    except (RuntimeError, sf.LibsndfileError) as err:
        raise ValueError(f"{path}: not a readable audio file ({err})") from err
    if info.frames <= 0 or info.samplerate <= 0:
        raise ValueError(f"{path}: audio file holds no samples")
    return {"sample_rate": info.samplerate, "seconds": round(info.frames / info.samplerate, 3)}


def _write_json(path: Path, obj: dict) -> None:
    path.write_text(json.dumps(obj, indent=1) + "\n")


# ----------------------------------------------------------------------------------------------
# AIST++


def import_aistpp(
    root: str | Path,
    out_dir: str | Path,
    genres: tuple[str, ...] | None = None,
    source: dict[str, Any] | None = None,
    progress: bool = True,
) -> Path:
    """Check the AIST++ copy at `root` and write what the pipeline uses to `out_dir` (module docstring).

    Every selected pair's motion (and timestamps) is read with the same reader the pipeline uses and
    its music is opened, so a missing, truncated or hostile file stops the stage here, named.
    """
    release = validate_release(root, genres)
    pairs = release.pairs
    if release.dropped:
        tqdm.write(
            f"aistpp: {root}: {len(pairs)} of {len(pairs) + len(release.dropped)} music pieces have a pair; "
            f"the other {len(release.dropped)} are dropped (listed in aistpp.json)",
            file=sys.stderr,
        )
    layout = AistppLayout(root)
    with atomic_dir(out_dir) as tmp:
        ann = tmp / "annotations"
        for sub in ("motions", "keypoints2d", "splits"):
            (ann / sub).mkdir(parents=True)
        (tmp / "audio").mkdir()
        records = []
        for pair in tqdm(pairs, desc="checking AIST++ pairs", unit="pair", disable=not progress):
            motion = load_motion(pair.motion_path, pair.keypoints2d_path)
            music = _check_audio(pair.audio_path)
            shutil.copyfile(pair.motion_path, ann / "motions" / pair.motion_path.name)
            if motion.timestamps is not None:
                stamps = {"timestamps": motion.timestamps}
                (ann / "keypoints2d" / f"{pair.sequence}.pkl").write_bytes(pickle.dumps(stamps, protocol=4))
            shutil.copyfile(pair.audio_path, tmp / "audio" / pair.audio_path.name)
            records.append(
                {
                    "music_id": pair.music_id,
                    "sequence": pair.sequence,
                    "frames": motion.n_frames,
                    "timestamps": motion.timestamps is not None,
                    "music": pair.audio_path.name,
                    **music,
                }
            )
        kept = {pair.sequence for pair in pairs}  # the lists name the imported dances only: the copy is whole
        for name in SPLIT_FILES:
            split = layout.annotations / "splits" / name
            if split.is_file():
                names = [n for n in split.read_text().split() if n in kept]
                (ann / "splits" / name).write_text("".join(f"{n}\n" for n in names))
        shutil.copyfile(layout.annotations / "ignore_list.txt", ann / "ignore_list.txt")
        _write_json(
            tmp / "aistpp.json",
            {
                "dataset": "aistpp",
                "source": source or {"root": str(root)},
                "genres": list(genres) if genres is not None else "all",
                "note": "keypoints2d pickles hold only the frame timestamps; see docs/data.md",
                "pairs": records,
                "dropped": release.dropped,  # music id -> why this copy gives it no pair
                "substituted": release.substituted,  # music id -> the dance used instead of the paper's
            },
        )
    return Path(out_dir)


def _archive_prefix(names: list[str], pattern: str, archive: Path) -> str:
    """The one folder of `archive` under which entries match `(prefix)pattern`."""
    prefixes = {m[1] or "" for n in names if (m := re.fullmatch(rf"(.*/)?{pattern}", n))}
    if len(prefixes) != 1:
        raise ValueError(
            f"{archive}: expected one folder holding {pattern!r} entries, found {sorted(prefixes) or 'none'}"
        )
    return prefixes.pop()


def unpack_aistpp(annotations: Path, music: Path, release: Path, genres: tuple[str, ...] | None = None) -> None:
    """Extract from the two archives only what the selected pairs need, as a release at `release`.

    The split and ignore lists come first, the pair rule picks the sequences, and only their motion
    and keypoints2d files and their music leave the archives.
    """
    with SafeArchive(annotations) as archive:
        names = list(archive.files)
        prefix = _archive_prefix(names, r"motions/[^/]+\.pkl", annotations)
        lists = [n for n in names if re.fullmatch(rf"{re.escape(prefix)}(ignore_list|splits/[^/]+)\.txt", n)]
        archive.extract(lists, release / "annotations", strip=prefix)
        layout = AistppLayout(release)
        selected = select_pairs(layout.sequences(), layout.ignore_list())
        selected = {m: s for m, s in selected.items() if genres is None or m[1:3] in genres}
        motions = [f"{prefix}motions/{s}.pkl" for s in selected.values()]
        absent = [n for n in motions if n not in archive.files]
        if absent:
            raise ValueError(f"{annotations}: lacks {len(absent)} selected motion(s), e.g. {absent[0]!r}")
        stamps = [n for s in selected.values() if (n := f"{prefix}keypoints2d/{s}.pkl") in archive.files]
        archive.extract(motions + stamps, release / "annotations", strip=prefix)
    with SafeArchive(music) as archive:
        found: dict[str, list[str]] = {}
        for name in archive.files:
            stem, _, suffix = name.rpartition("/")[2].rpartition(".")
            if stem in selected and suffix.lower() in ("wav", "mp3"):
                found.setdefault(stem, []).append(name)
        absent = sorted(set(selected) - set(found))
        if absent:
            raise ValueError(f"{music}: no music file for {absent}")
        for music_id, candidates in found.items():
            wavs = [c for c in candidates if c.lower().endswith(".wav")] or candidates
            if len(wavs) > 1:
                raise ValueError(f"{music}: several files for {music_id}: {wavs}")
            folder = wavs[0].rpartition("/")[0]
            archive.extract(wavs, release / "audio", strip=f"{folder}/" if folder else "")


def download_aistpp(source: AistppSource, out_dir: str | Path, progress: bool = True) -> Path:
    """Download (or reuse) the annotation archive and the music, verify, unpack, and import them."""
    out_dir = Path(out_dir)
    where = source.download_dir or default_download_dir()
    manifest = Manifest(source.manifest)
    archives = []
    for remote, what in ((source.annotations, "the AIST++ annotations"), (source.music, "the AIST Dance DB music")):
        hint = (
            f"To work offline: download {what} from {remote.mirrors[0]} yourself and save it as "
            f"{where / remote.file} (it is verified and used from there), or point data.aistpp.root "
            "at an unpacked AIST++ copy with annotations/ and audio/ (docs/data.md)."
        )
        check = partial(check_archive, progress=progress)
        archives.append(fetch(remote, where, manifest, source.fetch, check=check, hint=hint, progress=progress))
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{out_dir.name}.release.", dir=out_dir.parent) as release:
        unpack_aistpp(archives[0], archives[1], Path(release), source.genres)
        provenance = {
            remote.file: {"sha256": manifest.entries[remote.file]["sha256"], "mirrors": list(remote.mirrors)}
            for remote in (source.annotations, source.music)
        }
        return import_aistpp(release, out_dir, source.genres, provenance, progress)


# ----------------------------------------------------------------------------------------------
# PhantomDance

PHANTOMDANCE_HOWTO = (
    "PhantomDance is distributed through file-hosting links, so the pipeline cannot fetch it: download "
    f"the zip from the links on {PHANTOMDANCE_PAGE} (Google Drive or Baidu NetDisk), then set "
    "data.phantomdance.archive to the zip, or unpack it and set data.phantomdance.root to the folder "
    "holding motion/ and music/ (or run `mdlt fetch phantomdance --archive ZIP --out DIR`)."
)


def import_phantomdance(source: PhantomDanceSource, out_dir: str | Path, progress: bool = True) -> Path:
    """Check every PhantomDance pair of `source` and write them to `out_dir` (module docstring)."""
    out_dir = Path(out_dir)
    if source.root is not None and source.archive is not None:
        raise ValueError("data.phantomdance: set root or archive, not both")
    if source.root is not None:
        return _copy_phantomdance(locate_release(source.root), out_dir, {"root": str(source.root)}, progress)
    if source.archive is None:
        raise FileNotFoundError(f"dataset phantomdance: no data given. {PHANTOMDANCE_HOWTO}")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with (
        SafeArchive(source.archive) as archive,
        tempfile.TemporaryDirectory(prefix=f".{out_dir.name}.unpacked.", dir=out_dir.parent) as unpacked,
    ):
        names = list(archive.files)
        prefix = _archive_prefix(names, r"motion/[^/]+\.json", source.archive)
        wanted = [n for n in names if re.fullmatch(rf"{re.escape(prefix)}(motion/[^/]+\.json|music/[^/]+\.wav)", n)]
        archive.extract(wanted, unpacked, strip=prefix)
        provenance = {"archive": str(source.archive), "sha256": sha256_of(source.archive)}
        try:
            return _copy_phantomdance(Path(unpacked), out_dir, provenance, progress)
        except (ValueError, FileNotFoundError) as err:
            raise type(err)(f"{source.archive} (unpacked): {err}") from err


def _copy_phantomdance(root: Path, out_dir: Path, source: dict[str, Any], progress: bool) -> Path:
    pairs = PhantomDanceLayout(root).pairs()
    with atomic_dir(out_dir) as tmp:
        (tmp / "motion").mkdir()
        (tmp / "music").mkdir()
        records = []
        for pair in tqdm(pairs, desc="checking PhantomDance pairs", unit="pair", disable=not progress):
            frames = read_motion_json(pair.motion_path)
            music = _check_audio(pair.audio_path)
            shutil.copyfile(pair.motion_path, tmp / "motion" / pair.motion_path.name)
            shutil.copyfile(pair.audio_path, tmp / "music" / pair.audio_path.name)
            records.append({"track": pair.track, "frames": len(frames.rotations), **music})
        _write_json(tmp / "phantomdance.json", {"dataset": "phantomdance", "source": source, "pairs": records})
    return out_dir
