"""Evaluation of a trained model and the baselines on held-out tracks (SPEC §6, the `evaluate` stage).

The tracks scored are a fold's `test` pieces: never the checkpoint's training pieces, and never the
selection pieces its best.pt was chosen on (both refused). Scoring the selection pieces themselves is
allowed only when asked for (`allow_select`, `mdlt evaluate --select-pieces`): that is for tuning
decisions, and the result says so (`scored`).

Every method is scored the same way on the same tracks, with the checkpoint's own normaliser, in two
layers:

    own        the method's trajectory as it is: for the model, `mdlt.generate.generate`'s output with
               nothing after it
    deployed   the same trajectory through the one deployment chain (`mdlt.deploy.deploy_piece`, what
               `mdlt dance` runs: projection, smoothing, widening, easing, safety filter)

    model              the checkpoint generating from the music; MDLT-T with each mode of `generation`
                       from the same checkpoint: the first is `model`, the others `model_<mode>`
    mean_pose, random_dance, nearest_neighbour   the baselines (`mdlt.baselines`), from the
                       checkpoint's training pieces
    second_dancer      another dancer's dance of the same music (the dancers table), where there is one
    ground_truth       the true dance, as a reference

A row per (track, method, layer) holds every metric of `TRACK_METRICS` (`mdlt.metrics`); FID_k and Div_k
are those of the piece's clips against the clips of the fold's training dances.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from mdlt import metrics
from mdlt.baselines import BASELINES, mean_pose, nearest_neighbour, random_dance
from mdlt.checkpoint import Checkpoint, load_checkpoint
from mdlt.data.schema import ANGLE_COLUMNS, beat_frames, read_table, write_table
from mdlt.deploy import DeployConfig, dance_spread, deploy_piece
from mdlt.fileio import atomic_path, check_outputs
from mdlt.folds import fold_sets
from mdlt.generate import generate, torch_threads
from mdlt.models.transformer import check_generation
from mdlt.robot import RobotConfig, Ur3
from mdlt.sync import second_dancer

RESULT_VERSION = 2
LAYERS = ("own", "deployed")
METHODS = ("model", *BASELINES, "second_dancer", "ground_truth")
TRACK_METRICS = (
    "aje",
    "fid",
    "fid_k",
    "div_k",
    "bas_music",
    "bas_motion",
    "beat_lock",
    "range",
    "over_velocity",
    "over_acceleration",
    "jerk",
    "tracking_rms",
)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation settings; defaults match params.yaml `evaluate:`. What runs after the model is `deploy:`."""

    generation: tuple[str, ...] = ("crossfade", "sliding")  # MDLT-T's modes, each scored; the first is `model`
    seed: int = 0  # draws of the random-dance baseline
    nn_window: int = 60  # frames per retrieval window of the nearest-neighbour baseline
    clip_seconds: float = 2.0  # clip length for the kinetic features of FID_k and Div_k
    bas_sigma: float = 3.0  # frames; the tolerance of the beat alignment scores
    beat_smoothing: float = 5.0  # frames; Gaussian σ on the angular speed before bas_music's motion beats (Bailando)
    beat_order: int = 10  # frames either side a motion beat of bas_motion is the minimum of (AIST++, 60 fps)
    device: str = "auto"  # generation device: auto (cuda if available), cpu or cuda
    threads: int = 1  # torch CPU threads while generating (small steps: more are slower); 0 = default

    def __post_init__(self) -> None:
        generation = (self.generation,) if isinstance(self.generation, str) else tuple(self.generation)
        object.__setattr__(self, "generation", generation)
        if not generation or len(set(generation)) < len(generation):
            raise ValueError(f"params.yaml: evaluate.generation must list distinct modes, got {list(generation)}")
        for mode in generation:
            check_generation(mode, 2, "params.yaml: evaluate.generation")
        if (
            self.nn_window < 1
            or self.clip_seconds <= 0
            or self.bas_sigma <= 0
            or self.beat_smoothing < 0
            or self.beat_order < 1
            or self.threads < 0
        ):
            raise ValueError(
                "evaluate: need nn_window >= 1, clip_seconds > 0, bas_sigma > 0, beat_smoothing >= 0, "
                f"beat_order >= 1 and threads >= 0; got {self}"
            )

    def clip_frames(self, fps: float) -> int:
        """Frames per kinetic-feature clip at `fps` (at least 3: an acceleration needs them)."""
        return max(3, int(round(self.clip_seconds * fps)))


# --- Scoring -------------------------------------------------------------------------------------


def score_track(
    q: np.ndarray,
    true: np.ndarray,
    music_beats: np.ndarray,
    reference: np.ndarray,
    fps: float,
    config: EvalConfig,
    robot,
) -> dict[str, float]:
    """Every metric of generated angles `q` (T, 4) against the true ones; `reference` holds the kinetic
    clip features of the fold's training dances (FID_k, Div_k)."""
    limits = robot.config
    clips = metrics.clip_features([q], fps, config.clip_frames(fps), (limits.wrist_2, limits.wrist_3))
    enough = len(clips) >= 2
    bailando_beats = metrics.motion_beats(q, config.beat_smoothing)
    return {
        "aje": metrics.aje(q, true),
        "fid": metrics.fid_paper(q, true),
        "fid_k": metrics.fid_k(clips, reference) if enough else float("nan"),
        "div_k": metrics.div_k(clips, reference) if enough else float("nan"),
        "bas_music": metrics.beat_alignment(music_beats, bailando_beats, config.bas_sigma),
        "bas_motion": metrics.bas_motion(
            music_beats, metrics.motion_beats_aistpp(q, config.beat_order), config.bas_sigma
        ),
        "beat_lock": metrics.beat_lock(music_beats, bailando_beats, len(q), config.bas_sigma),
        "range": metrics.motion_range(q, true),
        **metrics.feasibility(q, fps, limits.velocity_limits, limits.acceleration_limits),
        "tracking_rms": metrics.tracking_error(q, fps, robot),
    }


def check_tracks(
    checkpoint: Checkpoint, pairs: pd.DataFrame, tracks: list[str], allow_select: bool = False
) -> tuple[list[str], list[str], list[str]]:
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
        raise ValueError(
            f"evaluate: tracks {selected} are the selection tracks the checkpoint was chosen on; "
            "a result needs other tracks (--select-pieces scores them for tuning only)"
        )
    return tracks, train_tracks, selected


def trajectories(
    checkpoint: Checkpoint,
    norm: dict[str, np.ndarray],
    true: dict[str, np.ndarray],
    tracks: list[str],
    train_tracks: list[str],
    config: EvalConfig,
    progress: bool,
    dancers: pd.DataFrame | None = None,
) -> tuple[dict[str, list[np.ndarray]], tuple]:
    """Every method's own angles of `tracks` (module docstring) and MDLT-T's modes, the headline first."""
    model = checkpoint.build_model("cpu")
    modes = config.generation if checkpoint.variant == "transformer" else (None,)  # MDLT-M has one mode
    with torch_threads(config.threads):
        runs = {
            mode: generate(model, [norm[t] for t in tracks], device=config.device, progress=progress, generation=mode)
            for mode in modes
        }
    train_angles = [true[t] for t in train_tracks]
    lengths = [len(true[t]) for t in tracks]
    others = [None if dancers is None else second_dancer(dancers, t, len(true[t])) for t in tracks]
    methods = {
        "model": runs[modes[0]],
        **{f"model_{mode}": runs[mode] for mode in modes[1:]},
        "mean_pose": [np.tile(mean_pose(train_angles), (n, 1)) for n in lengths],
        "random_dance": random_dance(train_angles, lengths, np.random.default_rng(config.seed)),
        "nearest_neighbour": nearest_neighbour(
            [norm[t] for t in train_tracks], train_angles, [norm[t] for t in tracks], config.nn_window
        ),
        **({"second_dancer": others} if any(o is not None for o in others) else {}),  # None: no other dancer
        "ground_truth": [true[t] for t in tracks],
    }
    return methods, modes


def evaluate(
    checkpoint: Checkpoint,
    pairs: pd.DataFrame,
    tracks: list[str],
    config: EvalConfig = EvalConfig(),
    robot_config: RobotConfig | None = None,
    progress: bool = True,
    allow_select: bool = False,
    chain: DeployConfig = DeployConfig(),
    dancers: pd.DataFrame | None = None,
) -> tuple[dict[str, Any], dict[str, pd.DataFrame]]:
    """Generate `tracks` with the checkpoint's model, score it and the baselines on them in both layers.

    Returns the result (JSON-ready: a row of metrics per track, method and layer, and each deployment
    step's share of changed frames per method) and the model's angles per layer as angles tables. The
    checkpoint's normaliser is applied to every method's audio; its training tracks (which must be in
    `pairs` and disjoint from `tracks`) feed the baselines and the FID_k reference. `dancers` (the
    dancers table) gives the second dancer. `tracks` must not hold the checkpoint's selection tracks
    either, unless `allow_select` (tuning only).
    """
    robot_config = robot_config or RobotConfig()
    tracks, train_tracks, selected = check_tracks(checkpoint, pairs, tracks, allow_select)
    recipe = checkpoint.feature_recipe()
    fps = float(recipe.fps)
    columns = list(recipe.columns)
    normaliser = checkpoint.build_normaliser()
    rows = {t: r.sort_values("frame") for t, r in pairs[pairs["track"].isin([*tracks, *train_tracks])].groupby("track")}
    raw = {t: rows[t][columns].to_numpy(np.float64) for t in tracks}
    norm = {t: normaliser.transform(r[columns].to_numpy(np.float64)) for t, r in rows.items()}
    true = {t: r[list(ANGLE_COLUMNS)].to_numpy(np.float64) for t, r in rows.items()}
    music_beats = {t: beat_frames(rows[t]["beat"]) for t in tracks}
    genre_of = {t: r["genre"].iloc[0] if isinstance(r["genre"].iloc[0], str) else None for t, r in rows.items()}
    own, modes = trajectories(checkpoint, norm, true, tracks, train_tracks, config, progress, dancers)
    train_angles = [true[t] for t in train_tracks]
    spread = np.asarray(checkpoint.dance_spread) if checkpoint.dance_spread else dance_spread(train_angles)
    deployed, changed = {}, {}
    for method, paths in own.items():
        done = [
            None if q is None else deploy_piece(q, raw[t], recipe, robot_config, chain, spread)[0]
            for t, q in zip(tracks, paths)
        ]
        deployed[method] = [None if d is None else d.poses for d in done]
        done = [d for d in done if d is not None]
        changed[method] = {step: float(np.mean([d.changed[step] for d in done])) for step in done[0].changed}
    wrists = (robot_config.wrist_2, robot_config.wrist_3)
    reference = metrics.clip_features(train_angles, fps, config.clip_frames(fps), wrists)
    result: dict[str, Any] = {
        "version": RESULT_VERSION,
        "variant": checkpoint.variant,
        "seed": checkpoint.seed,
        "step": checkpoint.step,
        "fps": fps,
        "config": dataclasses.asdict(config),
        "deploy": dataclasses.asdict(chain),
        "generation": modes[0],
        "train_tracks": train_tracks,
        "select_tracks": list(checkpoint.select_tracks),
        "selection": checkpoint.selection,
        "scored": "select" if selected else "test",
        "tracks": [{"track": t, "genre": genre_of[t], "frames": len(true[t])} for t in tracks],
        "methods": list(own),
        "changed": changed,
        "rows": [],
    }
    layers = {"own": own, "deployed": deployed}
    with Ur3(robot_config) as robot:
        bar = tqdm(
            total=len(own) * len(tracks) * len(LAYERS), desc="scoring", unit="track", disable=not progress, leave=False
        )
        for layer, methods in layers.items():
            for method, paths in methods.items():
                for t, q in zip(tracks, paths):
                    if q is None:  # the second dancer of a piece only one dancer danced
                        bar.update()
                        continue
                    scores = score_track(
                        np.asarray(q, np.float64), true[t], music_beats[t], reference, fps, config, robot
                    )
                    result["rows"].append(
                        {"track": t, "genre": genre_of[t], "method": method, "layer": layer, **scores}
                    )
                    bar.update()
        bar.close()
    tables = {}
    for layer, methods in layers.items():
        table = pd.concat([rows[t][["track", "frame", "t"]] for t in tracks], ignore_index=True)
        table[list(ANGLE_COLUMNS)] = np.concatenate(methods["model"]).astype(np.float32)
        tables[layer] = table
    return result, tables


def summary(result: dict[str, Any], layer: str = "own") -> dict[str, dict[str, float]]:
    """Per method, the mean over the result's tracks of each metric in `layer` (NaN where none is defined)."""
    frame = pd.DataFrame(result["rows"])
    frame = frame[frame["layer"] == layer]
    means = frame.groupby("method", sort=False)[list(TRACK_METRICS)].mean()
    return {m: {k: float(v) for k, v in means.loc[m].items()} for m in means.index}


def evaluate_files(
    model_path: str | Path,
    pairs_path: str | Path,
    tracks: list[str] | None = None,
    folds_path: str | Path | None = None,
    fold: int | None = None,
    config: EvalConfig = EvalConfig(),
    robot_config=None,
    out: str | Path | None = None,
    angles_out: str | Path | None = None,
    progress: bool = True,
    allow_select: bool = False,
    chain: DeployConfig = DeployConfig(),
    dancers_path: str | Path | None = None,
    deployed_out: str | Path | None = None,
) -> dict[str, Any]:
    """`evaluate` on files: the tracks given, a fold's test tracks (the checkpoint's training and
    selection tracks must be the fold's), or else every pairs track the checkpoint neither trained
    nor was selected on. Writes the result JSON and the model's angles (angles schema) of the own
    (`angles_out`) and the deployed layer (`deployed_out`) atomically when paths are given."""
    check_outputs(
        {
            "the checkpoint": model_path,
            "the pairs table": pairs_path,
            "the folds file": folds_path,
            "the dancers table": dancers_path,
        },
        {"the result": out, "the angles table": angles_out, "the deployed angles table": deployed_out},
    )
    checkpoint = load_checkpoint(model_path)
    pairs = read_table(pairs_path, "pairs")
    dancers = read_table(dancers_path, "dancers") if dancers_path is not None else None
    fold_name = None
    if fold is not None:
        if folds_path is None:
            raise ValueError("evaluate: a fold index needs the folds file")
        sets = fold_sets(folds_path, fold)
        fold_name = sets["name"]
        for name, mine in (("train", checkpoint.train_tracks), ("select", checkpoint.select_tracks)):
            if sorted(sets[name]) != sorted(mine):
                raise ValueError(
                    f"{model_path}: its {name} tracks are not those of fold {fold_name} of {folds_path} "
                    f"(was it trained on this fold, with these folds?)"
                )
        tracks = tracks or sets["test"]
    if not tracks:
        tracks = sorted(set(pairs["track"]) - set(checkpoint.train_tracks) - set(checkpoint.select_tracks))
    result, tables = evaluate(checkpoint, pairs, tracks, config, robot_config, progress, allow_select, chain, dancers)
    result.update(checkpoint=str(model_path), fold=fold_name, fold_index=fold)
    if out is not None:
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(_json_ready(result), indent=1) + "\n")
    for layer, path in (("own", angles_out), ("deployed", deployed_out)):
        if path is not None:
            write_table(tables[layer], path, "angles")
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
    """A plain-text table of the mean metrics over the result's tracks: a row per method and layer."""
    shown = ("aje", "fid_k", "div_k", "bas_music", "bas_motion", "beat_lock", "range", "jerk", "over_acceleration")
    header = f"{'method':<20}{'layer':<10}" + "".join(f"{m:>18}" for m in shown)
    lines = [header, "-" * len(header)]
    for layer in LAYERS:
        for method, scores in summary(result, layer).items():
            lines.append(
                f"{method:<20}{layer:<10}"
                + "".join(
                    f"{'n/a' if v is None or not np.isfinite(v) else f'{v:.4g}':>18}"
                    for v in (scores[m] for m in shown)
                )
            )
    return "\n".join(lines)
