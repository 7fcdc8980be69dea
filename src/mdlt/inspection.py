"""`mdlt inspect`: a readable summary (and a plot) of any of the project's tables and fold files."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd

from mdlt.data.schema import ANGLE_COLUMNS, beat_frames, detect_kind, validate
from mdlt.folds import read_folds

# Feature families by column-name prefix, in table order.
FAMILIES = (
    ("mfcc", r"mfcc_\d+"),
    ("dmfcc", r"dmfcc_\d+"),
    ("chroma", r"chroma_\d+"),
    ("onset", r"onset"),
    ("beat", r"beat"),
    ("tempo", r"tempo_\d+"),
    ("angles", r"q[1-4]"),
)


def column_families(columns: list[str]) -> dict[str, list[str]]:
    """Value columns grouped by feature family (and the angles), skipping empty families."""
    groups = {name: [c for c in columns if re.fullmatch(pattern, c)] for name, pattern in FAMILIES}
    return {name: cols for name, cols in groups.items() if cols}


def _load(path: Path) -> tuple[pd.DataFrame, str]:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        table = pd.read_parquet(path)
    except Exception as err:
        raise ValueError(f"{path}: not a readable parquet file ({err})") from err
    return table, detect_kind([str(c) for c in table.columns])


def summarise_table(path: str | Path, track: str | None = None) -> str:
    """A text summary of a features, angles, pairs or dancers table (optionally one track of it).

    Validation problems are reported in the summary rather than raised, so that a broken table
    can still be looked at.
    """
    path = Path(path)
    table, kind = _load(path)
    try:
        validate(table, kind, path)
        status = "valid"
    except ValueError as err:
        status = f"INVALID: {err}"
    if track is not None:
        if track not in set(table["track"]):
            raise ValueError(f"{path}: no track {track!r} (tracks: {sorted(set(table['track']))[:10]}…)")
        table = table[table["track"] == track]
    if table.empty:  # a dancers table of a data set without other dances
        return f"{path}: {kind} table, {status}\nrows 0: no other dances"
    frames = table.groupby("track").size()
    durations = table.groupby("track")["t"].agg(lambda t: float(t.max() - t.min()))
    step = float(np.median(np.diff(table["t"].to_numpy()[:1000]))) if len(table) > 1 else 0.0
    lines = [
        f"{path}: {kind} table, {status}",
        f"rows {len(table)}, tracks {len(frames)}, frame step {step * 1000:.2f} ms"
        + (f" ({1 / step:.1f} fps)" if step > 0 else ""),
        f"frames per track: min {frames.min()}, median {int(frames.median())}, max {frames.max()}",
        f"duration: {durations.sum():.1f} s in all, per track {durations.min():.1f}–{durations.max():.1f} s",
    ]
    if "dancer" in table:
        dances = table.groupby("track")["dancer"].nunique()
        lines.append(
            f"other dances: {int(dances.sum())} (per track {dances.min()}–{dances.max()}); "
            "frames per track count every dancer's"
        )
    if "genre" in table and table["genre"].notna().any():
        genres = table.groupby("genre")["track"].nunique()
        lines.append("genres: " + ", ".join(f"{g} ({n} tracks)" for g, n in genres.items()))
    lines.append(f"{'family':8} {'columns':>7} {'min':>10} {'mean':>10} {'max':>10} {'NaN':>6}")
    for family, cols in column_families([str(c) for c in table.columns]).items():
        values = table[cols].to_numpy(dtype=np.float64)
        nans = int(np.isnan(values).sum())
        finite = values[np.isfinite(values)]
        low, mean, high = (finite.min(), finite.mean(), finite.max()) if finite.size else (np.nan,) * 3
        lines.append(f"{family:8} {len(cols):7d} {low:10.4g} {mean:10.4g} {high:10.4g} {nans:6d}")
    if len(frames) <= 30:
        lines.append("tracks: " + ", ".join(f"{t} ({n})" for t, n in frames.items()))
    return "\n".join(lines)


def summarise_folds(path: str | Path) -> str:
    """A text summary of a folds file: protocol, folds, the sizes of their sets and their pieces."""
    path = Path(path)
    folds = read_folds(path)
    protocol = json.loads(path.read_text()).get("protocol", "?")
    tracks = sorted({t for f in folds for t in f["train"] + f["select"] + f["test"]})
    lines = [f"{path}: {len(folds)} folds of protocol {protocol} over {len(tracks)} tracks"]
    for fold in folds:
        test = ", ".join(fold["test"][:8]) + (" …" if len(fold["test"]) > 8 else "")
        lines.append(
            f"  {fold['name']:>8}: train {len(fold['train']):3d}, select {len(fold['select']):3d} "
            f"({', '.join(fold['select'][:8])}), test {len(fold['test']):3d}: {test}"
        )
    return "\n".join(lines)


def summarise(path: str | Path, track: str | None = None) -> str:
    """The summary of a table (`.parquet`) or a folds file (`.json`)."""
    return summarise_folds(path) if Path(path).suffix == ".json" else summarise_table(path, track)


def plot_track(path: str | Path, out: str | Path, track: str | None = None) -> Path:
    """Draw one track of a table over time: angles, onset with beats, MFCC and chroma, tempogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    table, kind = _load(path)
    if table.empty:
        raise ValueError(f"{path}: the {kind} table has no rows to plot")
    track = track if track is not None else sorted(set(table["track"]))[0]
    rows = table[table["track"] == track].sort_values("frame")
    if rows.empty:
        raise ValueError(f"{path}: no track {track!r}")
    if "dancer" in rows:  # a dancers table: the track's first other dance
        rows = rows[rows["dancer"] == min(rows["dancer"])]
    families = column_families([str(c) for c in table.columns])
    panels = [name for name in ("angles", "onset", "mfcc", "chroma", "tempo") if name in families]
    fig, axes = plt.subplots(len(panels), 1, figsize=(11, 2.2 * len(panels) + 0.6), sharex=True, squeeze=False)
    t = rows["t"].to_numpy()
    extent = [t[0], t[-1], 0, 1]
    for ax, name in zip(axes[:, 0], panels):
        if name == "angles":
            for column in ANGLE_COLUMNS:
                ax.plot(t, rows[column], label=column, lw=1)
            ax.set_ylabel("angle (rad)")
            ax.legend(loc="upper right", ncol=4, fontsize=8)
        elif name == "onset":
            ax.plot(t, rows["onset"], color="k", lw=0.8, label="onset strength")
            for beat in t[beat_frames(rows["beat"])]:
                ax.axvline(beat, color="tab:red", lw=0.6, alpha=0.6)
            ax.set_ylabel("onset\n(red: beats)")
        else:
            values = rows[families[name]].to_numpy().T
            extent[3] = values.shape[0]
            ax.imshow(values, aspect="auto", origin="lower", extent=extent, cmap="magma", interpolation="nearest")
            ax.set_ylabel({"mfcc": "MFCC", "chroma": "chroma", "tempo": "tempogram\nlag"}[name])
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(f"{path.name} ({kind}): track {track}")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
