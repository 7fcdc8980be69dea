"""How far the arm moves when a model dances, on music the embedded generator did not make.

A model can score well on its test pieces, which the training generator made, and hardly move to a
real song. This runs `mdlt dance` (`mdlt.dance.dance`: offline, as params.yaml `dance` sets it, safety
filter included) on the clips of `mdlt.data.other_music` and measures, per clip:

    range         each joint's standard deviation as a share of the training dances' spread (q1..q4)
    swing         the same of the beat-scale motion: the angles less their centred moving mean over
                  `other_music.swing_seconds`, against the training dances' own swing
    filter_share  the share of frames the UR3 safety filter changed; filter_max_deg its largest change

For comparison it measures the same of the model's test pieces as the `evaluate` stage deployed them
(its `.deployed.parquet`: through the deployment chain, as `mdlt dance` does) and of those pieces' true
dances: how much of the training range one piece spans. The training dances are the checkpoint's own
training tracks in the pairs table.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.ndimage import uniform_filter1d
from tqdm import tqdm

from mdlt.checkpoint import load_checkpoint
from mdlt.dance import DanceConfig, dance
from mdlt.data.other_music import OtherMusicConfig
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.deploy import DeployConfig, dance_spread
from mdlt.fileio import atomic_path, check_outputs
from mdlt.robot import RobotConfig
from mdlt.workers import one_torch_thread, parallel_map, resolve_jobs

KINDS = ("true dance", "test piece", "other music")  # what a row measures, in the order the report shows them


def swing(arm: np.ndarray, fps: float, seconds: float) -> np.ndarray:
    """(T, J) angles less their centred moving mean over `seconds`: the motion on the scale of beats,
    without the slow moves of the arm's centre from section to section."""
    size = 2 * int(round(seconds * fps / 2)) + 1  # odd: centred on the frame
    return arm - uniform_filter1d(arm, size=size, axis=0, mode="nearest")


def training_spreads(
    pairs: pd.DataFrame, tracks: list[str], fps: float, seconds: float
) -> tuple[np.ndarray, np.ndarray]:
    """The training dances' spread per joint (`mdlt.deploy.dance_spread`, what `mdlt dance` reports
    against) and that of their beat-scale swing (each track's own)."""
    chosen = pairs[pairs["track"].isin(tracks)]
    if chosen.empty:
        raise ValueError(f"the pairs table has none of the checkpoint's training tracks ({', '.join(tracks[:3])}, ...)")
    arms = [g.sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy(np.float64) for _, g in chosen.groupby("track")]
    return dance_spread(arms), np.concatenate([swing(a, fps, seconds) for a in arms]).std(axis=0)


def motion_figures(
    arm: np.ndarray, fps: float, spreads: tuple[np.ndarray, np.ndarray], seconds: float
) -> dict[str, list[float]]:
    """`range` and `swing` of the angles `arm` (T, J): each joint's std as a share of `spreads`."""
    spread, swing_spread = (np.maximum(s, 1e-12) for s in spreads)
    return {
        "range": (arm.std(axis=0) / spread).tolist(),
        "swing": (swing(arm, fps, seconds).std(axis=0) / swing_spread).tolist(),
    }


def _danced(
    song: Path,
    checkpoint_path: Path,
    config: DanceConfig,
    robot: RobotConfig,
    spreads: tuple[np.ndarray, np.ndarray],
    seconds: float,
    chain: DeployConfig,
) -> dict[str, Any]:
    """One clip danced: its figures (a worker's task)."""
    made = dance(song, checkpoint_path, config, robot, progress=False, chain=chain)
    arm = made.table[list(ANGLE_COLUMNS)].to_numpy(np.float64)
    return {
        **motion_figures(arm, made.fps, spreads, seconds),
        "filter_share": made.safety.frames_changed / max(made.safety.frames, 1),
        "filter_max_deg": float(np.degrees(made.safety.max_deviation)),
    }


def dance_range(
    checkpoint_path: str | Path,
    clips: dict[str, Path],
    pairs: pd.DataFrame,
    generated: pd.DataFrame,
    config: DanceConfig = DanceConfig(),
    robot: RobotConfig = RobotConfig(),
    other: OtherMusicConfig = OtherMusicConfig(),
    progress: bool = True,
    chain: DeployConfig = DeployConfig(),
) -> dict[str, Any]:
    """The figures (module docstring) of the checkpoint dancing to each of `clips` (name -> audio), of
    its `generated` test pieces (an angles table) and of their true dances in `pairs`."""
    checkpoint_path = Path(checkpoint_path)
    checkpoint = load_checkpoint(checkpoint_path)
    fps = checkpoint.feature_recipe(checkpoint_path).fps
    seen = sorted(set(generated["track"]) & (set(checkpoint.train_tracks) | set(checkpoint.select_tracks)))
    if seen:
        raise ValueError(
            f"{checkpoint_path}: the generated test pieces include tracks it was trained or selected on "
            f"({', '.join(seen)}); they would not be held out"
        )
    spreads = training_spreads(pairs, list(checkpoint.train_tracks), fps, other.swing_seconds)
    workers = min(resolve_jobs(other.jobs, "params.yaml: other_music.jobs"), len(clips))
    names = list(clips)
    calls = [(clips[n], checkpoint_path, config, robot, spreads, other.swing_seconds, chain) for n in names]
    # spawn: fresh workers, since forking a process that has run torch's thread pool can hang
    done = parallel_map(_danced, calls, workers, "spawn", one_torch_thread)
    figures = dict(
        tqdm(
            done,
            total=len(calls),
            desc=f"{checkpoint.variant} dancing to other music",
            unit="clip",
            disable=not progress,
        )
    )
    rows = [{"music": n, "kind": "other music", **figures[i]} for i, n in enumerate(names)]
    for track, table in generated.groupby("track", sort=True):
        truth = pairs[pairs["track"] == track].sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy(np.float64)
        if not len(truth):
            raise ValueError(f"the generated test piece {track} is not in the pairs table")
        mine = table.sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy(np.float64)
        rows.append({"music": track, "kind": "test piece", **motion_figures(mine, fps, spreads, other.swing_seconds)})
        rows.append({"music": track, "kind": "true dance", **motion_figures(truth, fps, spreads, other.swing_seconds)})
    return {
        "checkpoint": str(checkpoint_path),
        "variant": checkpoint.variant,
        "swing_seconds": other.swing_seconds,
        "rows": rows,
    }


def dance_range_files(
    model_path: str | Path,
    clips_dir: str | Path,
    pairs_path: str | Path,
    generated_path: str | Path,
    out: str | Path,
    config: DanceConfig = DanceConfig(),
    robot: RobotConfig = RobotConfig(),
    other: OtherMusicConfig = OtherMusicConfig(),
    progress: bool = True,
    chain: DeployConfig = DeployConfig(),
) -> dict[str, Any]:
    """`dance_range` on files: every .wav in `clips_dir`, the pairs table, the `evaluate` stage's angles
    table; the result written atomically as JSON to `out`."""
    clips_dir = Path(clips_dir)
    if not clips_dir.is_dir():
        raise FileNotFoundError(f"{clips_dir}: no such folder of clips (the other_music stage writes it)")
    clips = {p.stem: p for p in sorted(clips_dir.glob("*.wav"))}
    if not clips:
        raise ValueError(f"{clips_dir}: no .wav clips in it")
    check_outputs(
        {
            "the checkpoint": model_path,
            "the pairs table": pairs_path,
            "the generated angles": generated_path,
            **{f"the clip {name}": path for name, path in clips.items()},
        },
        {"the result": out},
    )
    load_checkpoint(model_path)  # a bad checkpoint is named before the tables are read
    result = dance_range(
        model_path,
        clips,
        read_table(pairs_path, "pairs"),
        read_table(generated_path, "angles"),
        config,
        robot,
        other,
        progress,
        chain,
    )
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(result, indent=1) + "\n")
    return result


def format_rows(rows: list[dict[str, Any]]) -> str:
    """The figures as a text table, a row per piece."""

    def shares(values: list[float]) -> str:
        return " ".join(f"{100 * v:4.0f}" for v in values)

    lines = [f"{'music':28} {'kind':12} {'range % (q1..q4)':>20} {'swing % (q1..q4)':>20} {'filter changed':>15}"]
    for row in rows:
        changed = f"{100 * row['filter_share']:.1f} %, {row['filter_max_deg']:.1f} deg" if "filter_share" in row else ""
        lines.append(
            f"{row['music']:28} {row['kind']:12} {shares(row['range']):>20} {shares(row['swing']):>20} {changed:>15}"
        )
    return "\n".join(lines)


__all__ = ["KINDS", "dance_range", "dance_range_files", "format_rows", "motion_figures", "swing", "training_spreads"]
