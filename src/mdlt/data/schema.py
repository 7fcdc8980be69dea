"""The schemas of the project's parquet tables, used by every writer and reader.

Four tables, documented column by column in docs/data.md:

    features  track, frame, t, <feature columns>                 data/features/<dataset>.parquet
    angles    track, frame, t, q1..q4                             data/angles/<dataset>.parquet
    pairs     track, genre, frame, t, <feature columns>, q1..q4   data/pairs/<dataset>.parquet
    dancers   track, dancer, frame, t, q1..q4                     data/angles/<dataset>.dancers.parquet
                                                                  data/pairs/<dataset>.dancers.parquet

The feature columns are `mfcc_00..`, `dmfcc_00..`, `chroma_00..11`, `onset`, `beat`, `tempo_000..`
(438 with the default recipe). A table is refused, with a message naming the file and the problem,
when a column is missing or extra, a dtype is wrong, a value is NaN or infinite, or a (track, frame)
key repeats (a (track, dancer, frame) key in a dancers table). A dancers table, the other dances of
each music piece (`dancer`: the sequence name), may have no rows: PhantomDance has no other dances.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from mdlt.fileio import atomic_path

SCHEMA_VERSION = 1
ANGLE_COLUMNS = ("q1", "q2", "q3", "q4")
KINDS = ("features", "angles", "pairs", "dancers")
_INDEX = {
    "features": ("track", "frame", "t"),
    "angles": ("track", "frame", "t"),
    "pairs": ("track", "genre", "frame", "t"),
    "dancers": ("track", "dancer", "frame", "t"),
}
_STRINGS = ("track", "genre", "dancer")  # the string columns a table may have


def feature_columns(n_mfcc: int = 20, tempogram_win: int = 384) -> tuple[str, ...]:
    """The feature column names in order: MFCC, MFCC delta, chroma, onset, beat, tempogram."""
    return (
        *(f"mfcc_{i:02d}" for i in range(n_mfcc)),
        *(f"dmfcc_{i:02d}" for i in range(n_mfcc)),
        *(f"chroma_{i:02d}" for i in range(12)),
        "onset",
        "beat",
        *(f"tempo_{i:03d}" for i in range(tempogram_win)),
    )


FEATURE_COLUMNS = feature_columns()


def beat_frames(beat: np.ndarray | pd.Series) -> np.ndarray:
    """The frame indices a `beat` column marks: one-hot (1 on a beat), so above 0.5, also normalised."""
    return np.flatnonzero(np.asarray(beat) > 0.5)


def _feature_columns_in(columns: list[str]) -> tuple[str, ...]:
    """The recipe's feature columns for the MFCC and tempogram sizes that `columns` use."""
    n_mfcc = sum(1 for c in columns if re.fullmatch(r"mfcc_\d{2}", c))
    win = sum(1 for c in columns if re.fullmatch(r"tempo_\d{3}", c))
    return feature_columns(n_mfcc, win) if n_mfcc and win else FEATURE_COLUMNS


def expected_columns(kind: str, columns: list[str] | None = None) -> tuple[str, ...]:
    """The columns a table of `kind` must have, in order (feature sizes taken from `columns`)."""
    if kind not in KINDS:
        raise ValueError(f"unknown table kind {kind!r}: expected one of {', '.join(KINDS)}")
    features = _feature_columns_in(columns or [])
    body = {
        "features": features,
        "angles": ANGLE_COLUMNS,
        "pairs": (*features, *ANGLE_COLUMNS),
        "dancers": ANGLE_COLUMNS,
    }[kind]
    return (*_INDEX[kind], *body)


def empty_dancers() -> pd.DataFrame:
    """A dancers table with no rows (a data set without other dances), its columns of the right dtypes."""
    table = pd.DataFrame(
        {
            "track": pd.Series([], dtype=str),
            "dancer": pd.Series([], dtype=str),
            "frame": pd.Series([], dtype=np.int64),
            "t": pd.Series([], dtype=np.float64),
        }
    )
    for name in ANGLE_COLUMNS:
        table[name] = pd.Series([], dtype=np.float32)
    return table


def detect_kind(columns: list[str]) -> str:
    """Which of the project's tables has these columns (by their index and value columns)."""
    has_features = "mfcc_00" in columns
    has_angles = "q1" in columns
    if has_features and has_angles:
        return "pairs"
    if has_features:
        return "features"
    if has_angles:
        return "dancers" if "dancer" in columns else "angles"
    raise ValueError(f"not one of the project's tables (features, angles, pairs, dancers): columns {columns[:8]}…")


def validate(table: pd.DataFrame, kind: str, source: str | Path = "table") -> pd.DataFrame:
    """Check `table` against the schema of `kind`; ValueError naming `source` and what is wrong."""
    columns = [str(c) for c in table.columns]
    expected = expected_columns(kind, columns)
    missing = [c for c in expected if c not in columns]
    extra = [c for c in columns if c not in expected]
    if missing or extra:
        parts = ([f"missing columns {missing[:10]}"] if missing else []) + (
            [f"extra columns {extra[:10]}"] if extra else []
        )
        raise ValueError(f"{source}: not a valid {kind} table: {'; '.join(parts)}")
    if columns != list(expected):
        raise ValueError(f"{source}: {kind} columns are out of order (expected {list(expected[:6])}…)")
    if len(table) == 0 and kind != "dancers":
        raise ValueError(f"{source}: the {kind} table has no rows")

    def dtype_error(column: str, want: str) -> ValueError:
        return ValueError(f"{source}: column {column!r} must be {want}, got {table[column].dtype}")

    for column in _STRINGS:
        if column in table and not (pd.api.types.is_string_dtype(table[column]) or table[column].isna().all()):
            raise dtype_error(column, "strings")
    for column in ("track", "dancer"):
        if column in table and table[column].isna().any():
            raise ValueError(f"{source}: column {column!r} has missing values")
    if not pd.api.types.is_integer_dtype(table["frame"]):
        raise dtype_error("frame", "integers")
    if (table["frame"] < 0).any():
        raise ValueError(f"{source}: column 'frame' has negative values")
    if table["t"].dtype != np.float64:
        raise dtype_error("t", "float64 (seconds)")
    values = [c for c in expected if c not in _INDEX[kind]]
    wrong = [c for c in values if table[c].dtype != np.float32]
    if wrong:
        raise dtype_error(wrong[0], "float32")
    for group, names in (
        ("angle", [c for c in values if c in ANGLE_COLUMNS]),
        ("feature", [c for c in values if c not in ANGLE_COLUMNS]),
    ):
        if not names:
            continue
        bad = ~np.isfinite(table[names].to_numpy())
        if bad.any():
            rows, cols = np.nonzero(bad)
            first = table.iloc[rows[0]]
            raise ValueError(
                f"{source}: {int(bad.sum())} NaN/inf values in {group} columns "
                f"(first: {names[cols[0]]!r} at track {first['track']!r} frame {int(first['frame'])})"
            )
    if not np.isfinite(table["t"].to_numpy()).all():
        raise ValueError(f"{source}: column 't' has NaN/inf values")
    key = [c for c in ("track", "dancer", "frame") if c in _INDEX[kind]]
    duplicated = table.duplicated(key)
    if duplicated.any():
        first = table[duplicated].iloc[0]
        shown = ", ".join(repr(first[c]) if c != "frame" else str(int(first[c])) for c in key)
        raise ValueError(f"{source}: {int(duplicated.sum())} duplicate ({', '.join(key)}) keys, first ({shown})")
    return table


def read_table(path: str | Path, kind: str | None = None) -> pd.DataFrame:
    """Read and validate one of the project's parquet tables (kind detected from its columns)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such table")
    try:
        table = pd.read_parquet(path)
    except Exception as err:  # pyarrow raises several types for a file that is not parquet
        raise ValueError(f"{path}: not a readable parquet file ({err})") from err
    return validate(table, kind or detect_kind([str(c) for c in table.columns]), path)


def write_table(table: pd.DataFrame, path: str | Path, kind: str) -> Path:
    """Validate `table` as `kind` and write it to `path` as parquet, atomically."""
    validate(table, kind, path)
    floats = [str(c) for c in table.columns if table[c].dtype in (np.float32, np.float64)]
    strings = [c for c in _STRINGS if c in table]
    with atomic_path(path) as tmp:
        # Byte-stream split suits float columns (about half the size of dictionary encoding).
        table.to_parquet(tmp, index=False, compression="zstd", use_dictionary=strings, use_byte_stream_split=floats)
    return Path(path)
