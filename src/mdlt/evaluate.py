"""Evaluation of a trained model and three baselines on held-out tracks (SPEC §6, the `evaluate` stage).

The tracks scored are a fold's `test` pieces: never the checkpoint's training pieces, and never the
selection pieces its best.pt was chosen on (both refused). Scoring the selection pieces themselves is
allowed only when asked for (`allow_select`, `mdlt evaluate --select-pieces`): that is for tuning
decisions, and the result says so (`scored`).

Every method is scored the same way on the same tracks, with the checkpoint's own normaliser:

    model              the checkpoint, generating autoregressively from the music (`mdlt.generate`);
                       MDLT-T with each mode of `generation` from the same checkpoint: the first is
                       `model`, the others `model_<mode>` (an inference setting, no retraining)
    mean_pose, random_dance, nearest_neighbour   the baselines (`mdlt.baselines`), from the
                       checkpoint's training pieces
    random_dance_eased the random dance eased into the beats as the model is (with `beat_easing`):
                       what the easing alone brings to BAS
    ground_truth       the true dance, as a reference (its Div_k, BAS and feasibility are the targets)

Per track: AJE, the paper's FID (rad²), BAS and the feasibility figures. Per summary (all tracks,
and each genre): the means of those over tracks, plus FID_k and Div_k over the clips of its tracks.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from mdlt import metrics
from mdlt.baselines import BASELINES, mean_pose, nearest_neighbour, random_dance
from mdlt.checkpoint import Checkpoint, load_checkpoint
from mdlt.data.schema import ANGLE_COLUMNS, beat_frames, read_table, write_table
from mdlt.fileio import atomic_path, check_outputs
from mdlt.folds import fold_sets
from mdlt.generate import (SmoothingConfig, WideningConfig, arm_dynamics, beats_to_ease, dance_spread, ease_into_beats,
                           generate, smooth, torch_threads, widen_slow_moves)
from mdlt.models.transformer import check_generation
from mdlt.robot import RobotConfig, Ur3

RESULT_VERSION = 1
METHODS = ("model", *BASELINES, "ground_truth")
TRACK_METRICS = ("aje", "fid", "bas", "over_velocity", "over_acceleration", "jerk", "tracking_rms")
SUMMARY_METRICS = ("aje", "fid", "fid_k", "div_k", "bas", "over_velocity", "over_acceleration", "jerk", "tracking_rms")


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation settings; defaults match params.yaml `evaluate:`."""

    generation: tuple[str, ...] = ("crossfade", "sliding")  # MDLT-T's modes, each scored; the first is `model`
    seed: int = 0               # draws of the random-dance baseline
    nn_window: int = 60         # frames per retrieval window of the nearest-neighbour baseline
    clip_seconds: float = 2.0   # clip length for the kinetic features of FID_k and Div_k
    bas_sigma: float = 3.0      # frames; the tolerance of the beat alignment score
    beat_smoothing: float = 5.0  # frames; Gaussian σ applied to the angular speed before finding motion beats
    smoothing_s: float | SmoothingConfig = field(default_factory=SmoothingConfig)  # σ (s) of the zero-phase Gaussian
                                # on generated angles (mdlt.generate.smooth), per variant or one for both; 0 = off
    dynamics_fraction: float = 0.8  # generation keeps each frame within this fraction of the UR3 velocity and
                                    # acceleration limits, feeding that pose back (mdlt.generate); 0 = off
    widening: WideningConfig = field(default_factory=WideningConfig)  # after smoothing, the arm's slow moves
                                # widened to a share of the training dances' spread (mdlt.generate.widen_slow_moves)
    beat_easing: float = 0.9    # re-times the generated angles within each beat so the arm slows into the music's
                                # beats (mdlt.generate.ease_into_beats), after widening, at most this strength and
                                # less where the UR3's limits require; 0 = off (the paper)
    ease_weak_beats: bool = True  # the easing also into the weak beats of a quiet intro and ending that the `beat`
                                  # column drops (mdlt.audio.with_weak_edge_beats); BAS counts the column's either way
    device: str = "auto"        # generation device: auto (cuda if available), cpu or cuda
    threads: int = 1            # torch CPU threads while generating (small steps: more are slower); 0 = default

    def __post_init__(self) -> None:
        generation = (self.generation,) if isinstance(self.generation, str) else tuple(self.generation)
        object.__setattr__(self, "generation", generation)
        object.__setattr__(self, "smoothing_s", SmoothingConfig.of_setting(self.smoothing_s))
        if not generation or len(set(generation)) < len(generation):
            raise ValueError(f"params.yaml: evaluate.generation must list distinct modes, got {list(generation)}")
        for mode in generation:
            check_generation(mode, 2, "params.yaml: evaluate.generation")
        if (self.nn_window < 1 or self.clip_seconds <= 0 or self.bas_sigma <= 0 or self.beat_smoothing < 0
                or self.threads < 0 or not 0 <= self.dynamics_fraction <= 1 or not 0 <= self.beat_easing <= 1):
            raise ValueError("evaluate: need nn_window >= 1, clip_seconds > 0, bas_sigma > 0, beat_smoothing >= 0, "
                             f"threads >= 0, 0 <= dynamics_fraction <= 1, 0 <= beat_easing <= 1; got {self}")


# --- Scoring -------------------------------------------------------------------------------------


def score_track(q: np.ndarray, true: np.ndarray, music_beats: np.ndarray, fps: float,
                config: EvalConfig, robot) -> dict[str, float]:
    """The per-track metrics of generated angles `q` (T, 4) against the true ones."""
    limits = robot.config
    return {
        "aje": metrics.aje(q, true),
        "fid": metrics.fid_paper(q, true),
        "bas": metrics.beat_alignment(music_beats, metrics.motion_beats(q, config.beat_smoothing), config.bas_sigma),
        **metrics.feasibility(q, fps, limits.velocity_limits, limits.acceleration_limits),
        "tracking_rms": metrics.tracking_error(q, fps, robot),
    }


def summarise(per_track: dict[str, dict[str, float]], angles: dict[str, np.ndarray], true: dict[str, np.ndarray],
              tracks: list[str], fps: float, config: EvalConfig, wrists: tuple[float, float]) -> dict[str, float]:
    """Means over `tracks` of the per-track metrics (BAS over tracks with music beats), plus FID_k and
    Div_k of their clips (z-scored by the true clips); FID_k/Div_k are NaN with fewer than 2 clips."""
    summary = {}
    for name in TRACK_METRICS:
        values = np.array([per_track[t][name] for t in tracks], dtype=np.float64)
        summary[name] = float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")
    clip = max(3, int(round(config.clip_seconds * fps)))
    generated = metrics.clip_features([angles[t] for t in tracks], fps, clip, wrists)
    reference = metrics.clip_features([true[t] for t in tracks], fps, clip, wrists)
    enough = len(generated) >= 2 and len(reference) >= 2
    summary["fid_k"] = metrics.fid_k(generated, reference) if enough else float("nan")
    summary["div_k"] = metrics.div_k(generated, reference) if enough else float("nan")
    summary["clips"] = len(generated)
    return {name: summary[name] for name in (*SUMMARY_METRICS, "clips")}


def check_tracks(checkpoint: Checkpoint, pairs: pd.DataFrame, tracks: list[str],
                 allow_select: bool = False) -> tuple[list[str], list[str], list[str]]:
    """The evaluation tracks (sorted, unique), the checkpoint's training tracks and the selection tracks
    among the evaluation ones; ValueError if a track is missing or is a training (or, unless
    `allow_select`, a selection) track of the checkpoint."""
    tracks = sorted(dict.fromkeys(tracks))
    train_tracks = list(checkpoint.train_tracks)
    present = set(pairs["track"].unique())
    for what, names in (("evaluation", tracks), ("the checkpoint's training", train_tracks)):
        missing = sorted(set(names) - present)
        if not names or missing:
            raise ValueError(f"evaluate: {what} tracks {missing or '(none)'} are not in the pairs table")
    leaked = sorted(set(tracks) & set(train_tracks))
    if leaked:
        raise ValueError(f"evaluate: tracks {leaked} are among the checkpoint's training tracks")
    selected = sorted(set(tracks) & set(checkpoint.select_tracks))
    if selected and not allow_select:
        raise ValueError(f"evaluate: tracks {selected} are the selection tracks the checkpoint was chosen on; "
                         "a result needs other tracks (--select-pieces scores them for tuning only)")
    return tracks, train_tracks, selected


def trajectories(checkpoint: Checkpoint, norm: dict[str, np.ndarray], true: dict[str, np.ndarray],
                 beats: dict[str, np.ndarray], tracks: list[str], train_tracks: list[str], fps: float,
                 config: EvalConfig, robot_config: RobotConfig, progress: bool) -> tuple[dict[str, list[np.ndarray]], tuple]:
    """Every method's angles of `tracks`: the model in each generation mode (smoothed, widened and eased
    into the `beats`; the headline mode also without the widening, without the easing and as generated),
    the baselines (the random dance also eased) and the ground truth; and the modes, the headline first."""
    model = checkpoint.build_model("cpu")
    modes = config.generation if checkpoint.variant == "transformer" else (None,)  # MDLT-M has one mode
    dynamics = arm_dynamics(robot_config, config.dynamics_fraction, fps)
    with torch_threads(config.threads):
        runs = {mode: generate(model, [norm[t] for t in tracks], device=config.device, progress=progress,
                               generation=mode, dynamics=dynamics) for mode in modes}
    sigma = config.smoothing_s.of(checkpoint.variant) * fps
    smoothed = {mode: [smooth(q, sigma) for q in runs[mode]] for mode in modes}
    limits = arm_dynamics(robot_config, 1.0, fps)  # widening and easing add no frame beyond the UR3's limits
    train_angles = [true[t] for t in train_tracks]
    spread = np.asarray(checkpoint.dance_spread) if checkpoint.dance_spread else dance_spread(train_angles)
    widened = {mode: [widen_slow_moves(q, spread, config.widening, fps, limits) for q in smoothed[mode]]
               for mode in modes}

    def eased(angles: list[np.ndarray]) -> list[np.ndarray]:
        return [ease_into_beats(q, beats[t], config.beat_easing, limits) for t, q in zip(tracks, angles)]

    lengths = [len(true[t]) for t in tracks]
    random = random_dance(train_angles, lengths, np.random.default_rng(config.seed))
    methods = {
        "model": eased(widened[modes[0]]),
        **{f"model_{mode}": eased(widened[mode]) for mode in modes[1:]},
        **({"model_not_widened": eased(smoothed[modes[0]])} if config.widening.floor else {}),  # its own amplitude
        **({"model_not_eased": widened[modes[0]]} if config.beat_easing else {}),  # the model's own timing
        **({"model_unsmoothed": runs[modes[0]]}  # as generated
           if sigma or config.beat_easing or config.widening.floor else {}),
        "mean_pose": [np.tile(mean_pose(train_angles), (n, 1)) for n in lengths],
        "random_dance": random,
        # the same draws eased as the models are: what the easing brings without a model
        **({"random_dance_eased": eased(random)} if config.beat_easing else {}),
        "nearest_neighbour": nearest_neighbour([norm[t] for t in train_tracks], train_angles,
                                               [norm[t] for t in tracks], config.nn_window),
        "ground_truth": [true[t] for t in tracks],
    }
    return methods, modes


def evaluate(checkpoint: Checkpoint, pairs: pd.DataFrame, tracks: list[str], config: EvalConfig = EvalConfig(),
             robot_config=None, progress: bool = True, allow_select: bool = False) -> tuple[dict[str, Any], pd.DataFrame]:
    """Generate `tracks` with the checkpoint's model, score it and the baselines on them.

    Returns the result (JSON-ready: per-track and summary metrics per method) and the generated angles
    (of `model`) as an angles table. The checkpoint's normaliser is applied to every method's audio; its
    training tracks (which must be in `pairs` and disjoint from `tracks`) feed the baselines. `tracks`
    must not hold the checkpoint's selection tracks either, unless `allow_select` (tuning only).
    """
    robot_config = robot_config or RobotConfig()
    tracks, train_tracks, selected = check_tracks(checkpoint, pairs, tracks, allow_select)
    feature_config = checkpoint.feature_recipe()
    fps = float(feature_config.fps)
    columns = list(feature_config.columns)
    normaliser = checkpoint.build_normaliser()
    rows = {t: r.sort_values("frame") for t, r in pairs[pairs["track"].isin([*tracks, *train_tracks])].groupby("track")}
    norm = {t: normaliser.transform(r[columns].to_numpy(np.float64)) for t, r in rows.items()}
    true = {t: r[list(ANGLE_COLUMNS)].to_numpy(np.float64) for t, r in rows.items()}
    music_beats = {t: beat_frames(rows[t]["beat"]) for t in tracks}
    eased_into = {t: beats_to_ease(rows[t]["onset"].to_numpy(), music_beats[t], feature_config, config.beat_easing,
                                   config.ease_weak_beats) for t in tracks}
    genre_of = {t: r["genre"].iloc[0] if isinstance(r["genre"].iloc[0], str) else None for t, r in rows.items()}
    methods, modes = trajectories(checkpoint, norm, true, eased_into, tracks, train_tracks, fps, config,
                                  robot_config, progress)
    genres = sorted({genre_of[t] for t in tracks} - {None})
    wrists = (robot_config.wrist_2, robot_config.wrist_3)
    result: dict[str, Any] = {
        "version": RESULT_VERSION, "variant": checkpoint.variant, "step": checkpoint.step, "fps": fps,
        "config": dataclasses.asdict(config), "generation": modes[0], "train_tracks": train_tracks,
        "select_tracks": list(checkpoint.select_tracks), "selection": checkpoint.selection,
        "scored": "select" if selected else "test",
        "tracks": [{"track": t, "genre": genre_of[t], "frames": len(true[t])} for t in tracks],
        "methods": {},
    }
    with Ur3(robot_config) as robot:
        bar = tqdm(total=len(methods) * len(tracks), desc="scoring", unit="track", disable=not progress, leave=False)
        for method, paths in methods.items():
            angles = {t: np.asarray(q, np.float64) for t, q in zip(tracks, paths)}
            per_track = {}
            for t in tracks:
                per_track[t] = score_track(angles[t], true[t], music_beats[t], fps, config, robot)
                bar.update()
            result["methods"][method] = {
                "per_track": per_track,
                "all": summarise(per_track, angles, true, tracks, fps, config, wrists),
                "genres": {g: summarise(per_track, angles, true, [t for t in tracks if genre_of[t] == g],
                                        fps, config, wrists) for g in genres},
            }
        bar.close()
    table = pd.concat([rows[t][["track", "frame", "t"]] for t in tracks], ignore_index=True)
    table[list(ANGLE_COLUMNS)] = np.concatenate(methods["model"]).astype(np.float32)
    return result, table


def evaluate_files(model_path: str | Path, pairs_path: str | Path, tracks: list[str] | None = None,
                   folds_path: str | Path | None = None, fold: int | None = None,
                   config: EvalConfig = EvalConfig(), robot_config=None, out: str | Path | None = None,
                   angles_out: str | Path | None = None, progress: bool = True,
                   allow_select: bool = False) -> dict[str, Any]:
    """`evaluate` on files: the tracks given, a fold's test tracks (the checkpoint's training and
    selection tracks must be the fold's), or else every pairs track the checkpoint neither trained
    nor was selected on. Writes the result JSON and the generated angles (angles schema) atomically
    when paths are given."""
    check_outputs({"the checkpoint": model_path, "the pairs table": pairs_path, "the folds file": folds_path},
                  {"the result": out, "the angles table": angles_out})
    checkpoint = load_checkpoint(model_path)
    pairs = read_table(pairs_path, "pairs")
    fold_name = None
    if fold is not None:
        if folds_path is None:
            raise ValueError("evaluate: a fold index needs the folds file")
        sets = fold_sets(folds_path, fold)
        fold_name = sets["name"]
        for name, mine in (("train", checkpoint.train_tracks), ("select", checkpoint.select_tracks)):
            if sorted(sets[name]) != sorted(mine):
                raise ValueError(f"{model_path}: its {name} tracks are not those of fold {fold_name} of {folds_path} "
                                 f"(was it trained on this fold, with these folds?)")
        tracks = tracks or sets["test"]
    if not tracks:
        tracks = sorted(set(pairs["track"]) - set(checkpoint.train_tracks) - set(checkpoint.select_tracks))
    result, table = evaluate(checkpoint, pairs, tracks, config, robot_config, progress, allow_select)
    result.update(checkpoint=str(model_path), fold=fold_name, fold_index=fold)
    if out is not None:
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(_json_ready(result), indent=1) + "\n")
    if angles_out is not None:
        write_table(table, angles_out, "angles")
    return result


def _json_ready(value: Any) -> Any:
    """NaN as null (JSON has no NaN); numpy scalars as Python numbers."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of the summary metrics over all tracks, one row per method."""
    header = f"{'method':<18}" + "".join(f"{m:>18}" for m in SUMMARY_METRICS)
    lines = [header, "-" * len(header)]
    for method, scores in result["methods"].items():
        cells = (scores["all"][m] for m in SUMMARY_METRICS)
        lines.append(f"{method:<18}" + "".join(f"{'n/a' if v is None or not np.isfinite(v) else f'{v:.4g}':>18}"
                                              for v in cells))
    return "\n".join(lines)
