"""Features of audio files, one piece per worker process, as the `features` table (parquet)."""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from mdlt.audio.files import BadAudioError, check_finite, load_audio
from mdlt.audio.recipe import CHUNK_SECONDS, FeatureConfig, check_chunk_seconds, features_from_signal
from mdlt.data.schema import SCHEMA_VERSION, write_table
from mdlt.fileio import atomic_path, check_outputs
from mdlt.workers import parallel_map, resolve_jobs

__all__ = ["SkippedAudioWarning", "extract_features", "features_table", "write_features"]


class SkippedAudioWarning(UserWarning):
    """A piece left out of a features table because `features.skip_bad` is on."""


def extract_features(
    audio_path: str | Path, config: FeatureConfig = FeatureConfig(), chunk_seconds: float = CHUNK_SECONDS
) -> np.ndarray:
    """The raw (unnormalised) (T, 438) float32 features of an audio file; frame i is at time i/fps.

    Errors as `load_audio`, plus BadAudioError if the recipe produced a non-finite value.
    """
    return check_finite(features_from_signal(load_audio(audio_path, config), config, chunk_seconds), str(audio_path))


def _compile_in_parent(config: FeatureConfig) -> None:
    """Run the recipe once on four seconds of noise before starting workers.

    librosa's numba functions are compiled on first use and cached on disk. Workers that compile
    them at the same moment can write a corrupt cache that later crashes every process that loads
    it (seen as a segfault in the beat tracker on a fresh environment). Compiled here, in the
    parent, the forked workers inherit the compiled code and never write the cache.
    """
    noise = np.random.default_rng(0).uniform(-0.5, 0.5, 4 * config.sample_rate).astype(np.float32)
    with warnings.catch_warnings():  # whatever librosa says about noise is not the user's concern
        warnings.simplefilter("ignore")
        features_from_signal(noise, config)


def _extract_all(
    tracks: Sequence[tuple[str, str | Path]],
    config: FeatureConfig,
    jobs: int | None,
    chunk_seconds: float,
    progress: bool,
) -> tuple[dict[str, np.ndarray], list[dict[str, str]]]:
    """Features of every piece, in parallel processes; skipped pieces with their errors."""
    from tqdm import tqdm

    results: dict[str, np.ndarray] = {}
    skipped: list[dict[str, str]] = []

    def collect(name: str, path: Path, features: np.ndarray | None, error: Exception | None) -> None:
        if error is None:
            results[name] = features
            return
        if not config.skip_bad:
            raise error
        warnings.warn(f"features: skipped piece {name}: {error}", SkippedAudioWarning, stacklevel=3)
        skipped.append({"track": name, "audio_path": str(path), "error": str(error)})

    workers = min(resolve_jobs(jobs, "features.jobs"), len(tracks))
    if workers > 1:
        _compile_in_parent(config)
    with tqdm(total=len(tracks), desc="features", unit="piece", disable=not progress) as bar:
        arguments = [(path, config, chunk_seconds) for _, path in tracks]
        for i, (features, error) in parallel_map(_features_or_error, arguments, workers):
            name, path = tracks[i]
            collect(name, Path(path), features, error)
            bar.update()
    return results, skipped


def _features_or_error(
    path: str | Path, config: FeatureConfig, chunk_seconds: float
) -> tuple[np.ndarray | None, Exception | None]:
    """A worker's result: the features, or the bad-audio error that `collect` may skip."""
    try:
        return extract_features(path, config, chunk_seconds), None
    except (BadAudioError, FileNotFoundError) as err:
        return None, err


def features_table(
    tracks: Sequence[tuple[str, str | Path]],
    config: FeatureConfig = FeatureConfig(),
    jobs: int | None = None,
    progress: bool = True,
    chunk_seconds: float = CHUNK_SECONDS,
) -> pd.DataFrame:
    """One row per frame of every piece: `track`, `frame`, `t` (s), then the raw feature columns.

    `tracks` are (track name, audio path) pairs; rows follow their order. Pieces run in `jobs`
    processes (None or 0: all cores), each in chunks of `chunk_seconds`. With `config.skip_bad`, bad
    pieces are left out with a SkippedAudioWarning and listed in `table.attrs["skipped"]` (track,
    audio_path, error); without it the first bad piece raises. ValueError if no piece is left.
    """
    names = [name for name, _ in tracks]
    if not names:
        raise ValueError("features: no pieces given")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"features: track names must be unique, repeated: {repeated}")
    check_chunk_seconds(chunk_seconds)
    results, skipped = _extract_all(tracks, config, jobs, chunk_seconds, progress)
    skipped.sort(key=lambda entry: names.index(entry["track"]))  # input order, not completion order
    kept = [n for n in names if n in results]
    if not kept:
        raise ValueError(f"features: none of the {len(names)} pieces could be read: {skipped}")
    lengths = [len(results[n]) for n in kept]
    frame = np.concatenate([np.arange(n, dtype=np.int64) for n in lengths])
    index = pd.DataFrame({"track": np.repeat(kept, lengths), "frame": frame, "t": frame / config.fps})
    values = pd.DataFrame(np.concatenate([results[n] for n in kept]), columns=list(config.columns))
    table = pd.concat([index, values], axis=1)
    table.attrs["skipped"] = skipped
    return table


def write_features(
    tracks: Sequence[tuple[str, str | Path]],
    config: FeatureConfig,
    out: str | Path,
    report: str | Path | None = None,
    jobs: int | None = None,
    progress: bool = True,
    chunk_seconds: float = CHUNK_SECONDS,
) -> pd.DataFrame:
    """`features_table` written to `out` (parquet, schema `features` of mdlt.data.schema) and, if
    given, a JSON report to `report`: the skipped pieces with their errors and the frames of every
    kept piece. Both are written atomically; nothing is written if the table cannot be built.
    """
    check_outputs(
        {f"the audio of {name}": path for name, path in tracks}, {"the features table": out, "the report": report}
    )
    table = features_table(tracks, config, jobs, progress, chunk_seconds)
    write_table(table, out, "features")
    if report is not None:
        frames = table.groupby("track", sort=False).size()
        summary = {
            "schema_version": SCHEMA_VERSION,
            "fps": config.fps,
            "pieces": len(frames),
            "frames": int(frames.sum()),
            "skipped": table.attrs["skipped"],
            "frames_per_piece": {str(k): int(v) for k, v in frames.items()},
        }
        with atomic_path(report) as tmp:
            tmp.write_text(json.dumps(summary, indent=1) + "\n")
    return table
