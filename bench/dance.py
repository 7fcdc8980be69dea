"""`mdlt dance` on an 11-minute song: frame count, timestamps, speed; and live (--stream) against offline.

    .venv/bin/python bench/dance.py [--model CKPT] [--minutes 11] [--stream-seconds 30]
    .venv/bin/python bench/dance.py --validation data/models/transformer-0 [--raw data/raw/synthetic]
        [--pairs data/pairs/synthetic.parquet] [--val-seconds S]

Without --model an untrained MDLT-M of the shipped size (params.yaml's `model.mamba`: d_model 128, 6
blocks; its normaliser fitted on the song) is made: the speed is that of the shipped model, 11 minutes
being 39 600 frames. The frame checks and the feature, safety and streaming code are the same either way;
the stream-vs-offline AJE only means something with a trained model. The song is made from the synthetic
data set's music generator (`mdlt.data.synthetic.render_music`), one piece of each of three genres,
repeated to the length.

Reports: features, generation and total time and × real time (offline), the baseline being real time
itself (the song's duration); and for the first --stream-seconds of the song, the live latency per
frame and the AJE between the live and the offline trajectory (`mdlt.metrics.aje`, rad), plus the
mean absolute difference of the live and offline features per feature group.

With --validation MODEL_DIR (a training run's folder: best.pt and run.json, whose `test_tracks` are the
fold's test tracks) it measures instead, on each test track (its music found by
`mdlt.data.dataset.list_tracks` in --raw; the whole track, or its first --val-seconds), the live and
the offline generation of `mdlt dance` (`mdlt.dance.generate_poses`, the same model and normaliser)
against the true poses of the pairs table: AJE(live, true), AJE(offline, true) and AJE(live, offline),
over the frames where the pairs table has a pose (the dance may end before the music), before and
after the safety filter, per track and on average. On whole tracks the offline figure is what the evaluate stage
scores (generation from the pairs table's features: the same recipe on the same audio).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import soundfile as sf
import torch

from mdlt.audio import FeatureConfig, Normaliser, extract_features, features_from_signal, load_audio
from mdlt.checkpoint import Checkpoint, save_checkpoint
from mdlt.dance import DanceConfig, generate_poses, load_dance_checkpoint, run_dance
from mdlt.data.dataset import list_tracks
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.data.synthetic_music import MusicPlan, genre_style, render_music
from mdlt.deploy import DeployConfig, WideningConfig, deploy
from mdlt.metrics import aje
from mdlt.models import build_model
from mdlt.project import ProjectConfig
from mdlt.robot import RobotConfig

RATE = 44100
FEATURE_GROUPS = {
    "mfcc": (0, 20),
    "dmfcc": (20, 40),
    "chroma": (40, 52),
    "onset": (52, 53),
    "beat": (53, 54),
    "tempogram": (54, 438),
}


def make_song(path: Path, minutes: float) -> Path:
    pieces = []
    for genre, bpm in (("HO", 115.0), ("BR", 100.0), ("JS", 90.0)):
        plan = MusicPlan(f"m{genre}1", bpm, 40.0, 0.1, 2, (0.4, 1.0, 0.7, 1.0, 0.55, 1.0, 0.7, 1.0))
        pieces.append(render_music(plan, genre_style(genre), RATE, np.random.default_rng(len(pieces))))
    n = int(minutes * 60 * RATE)
    song = np.resize(np.concatenate(pieces), n)
    sf.write(path, np.stack([song, 0.9 * song], axis=1), RATE)  # stereo, 44.1 kHz: resampled and mixed down
    return path


def make_checkpoint(path: Path, song: Path) -> Path:
    torch.manual_seed(0)
    config = ProjectConfig.load("params.yaml").models["mamba"]  # the shipped size
    recipe = FeatureConfig()
    normaliser = Normaliser.fit(features_from_signal(load_audio(song, recipe)[: 60 * recipe.sample_rate], recipe))
    save_checkpoint(
        Checkpoint(
            "mamba",
            dataclasses.asdict(config),
            build_model("mamba", config).state_dict(),
            normaliser.to_dict(),
            dataclasses.asdict(recipe),
        ),
        path,
    )
    return path


def first_seconds(song: Path, seconds: float | None, out: Path) -> Path:
    """`song` itself, or its first `seconds` written to `out` in the same format (samples unchanged)."""
    if seconds is None:
        return song
    info = sf.info(song)
    data, rate = sf.read(song, frames=int(round(seconds * info.samplerate)), always_2d=True)
    sf.write(out, data, rate, subtype=info.subtype)
    return out


def live_and_offline(
    song: Path, model, normaliser, recipe: FeatureConfig, config: DanceConfig, chain: DeployConfig = DeployConfig()
):
    """The poses of `song` before the safety filter, streamed live (projected and smoothed by the live chain)
    and generated offline (projected and smoothed by the same chain's steps), as `mdlt dance` makes them."""
    live = generate_poses(song, model, normaliser, recipe, config, stream=True, progress=False, chain=chain)
    offline = generate_poses(song, model, normaliser, recipe, config, stream=False, progress=False, chain=chain)
    causal = dataclasses.replace(chain, widening=WideningConfig(0.0), beat_easing=0.0, limit_fraction=1.0)
    offline.poses = deploy(offline.poses, recipe.fps, RobotConfig(), causal).poses  # the steps live runs too
    return live, offline


def filtered(q: np.ndarray, fps: float, limit_fraction: float) -> np.ndarray:
    """`q` through the deployment chain's safety filter alone."""
    alone = DeployConfig(
        dynamics_fraction=0.0,
        smoothing_s=0.0,
        widening=WideningConfig(0.0),
        beat_easing=0.0,
        limit_fraction=limit_fraction,
    )
    return deploy(q, fps, RobotConfig(), alone).poses


def validation(args: argparse.Namespace) -> int:
    """Live against offline against the true poses on the test tracks of a trained model's fold."""
    project = ProjectConfig.load("params.yaml")
    dataset = args.dataset or project.dataset
    raw, pairs_path = args.raw or Path(f"data/raw/{dataset}"), args.pairs or Path(f"data/pairs/{dataset}.parquet")
    run = json.loads((args.validation / "run.json").read_text())
    ckpt = args.validation / "best.pt"
    checkpoint, recipe = load_dance_checkpoint(ckpt)
    val = list(run["test_tracks"])
    leaked = sorted(set(val) & (set(checkpoint.train_tracks) | set(checkpoint.select_tracks)))
    if leaked:
        raise SystemExit(f"{ckpt}: trained or selected on the test tracks {leaked}")
    audio = {t.track: t.audio_path for t in list_tracks(dataset, raw)}
    pairs = read_table(pairs_path, "pairs")
    missing = sorted(set(val) - set(audio)) + sorted(set(val) - set(pairs["track"]))
    if missing:
        raise SystemExit(f"test tracks {missing} are not in {raw} and {pairs_path}")
    if not set(recipe.columns) <= set(pairs.columns):
        raise SystemExit(f"{pairs_path}: its feature columns are not those of the checkpoint's recipe")
    config = project.dance
    model, normaliser = checkpoint.build_model(), checkpoint.build_normaliser()
    print(
        f"model {ckpt} ({checkpoint.variant}, step {checkpoint.step}, fold {run.get('fold')}); "
        f"test tracks {', '.join(val)}; music {raw}, true poses {pairs_path}"
    )
    print(
        f"stream: chunk {config.stream.chunk_s} s, context {config.stream.context_s} s; "
        f"{'whole tracks' if args.val_seconds is None else f'first {args.val_seconds:g} s of each track'}"
    )
    print("AJE (rad) over the frames with a true pose; generated | after the safety filter")
    print(
        f"{'track':8} {'frames':>6}  {'live/true':>9} {'off/true':>9} {'live/off':>9} | "
        f"{'live/true':>9} {'off/true':>9} {'live/off':>9}  stream speed, latency median/worst"
    )
    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for track in val:
            true_rows = pairs[pairs["track"] == track].sort_values("frame")
            frames = true_rows["frame"].to_numpy()
            if not np.array_equal(frames, np.arange(len(frames))):
                raise SystemExit(f"{pairs_path}: the frames of {track} are not 0..{len(frames) - 1}")
            if not np.allclose(true_rows["t"].to_numpy(), frames / recipe.fps):
                raise SystemExit(f"{pairs_path}: {track} is not at the checkpoint's {recipe.fps} fps")
            song = first_seconds(audio[track], args.val_seconds, Path(tmp) / f"{track}{audio[track].suffix}")
            live, offline = live_and_offline(song, model, normaliser, recipe, config)
            # Does the pairs table come from this music? Its features are the same recipe on the whole
            # track (a clip's differ: the MFCC's dB reference is the clip's maximum, the beats are its own).
            whole = offline.features if args.val_seconds is None else extract_features(audio[track], recipe)
            m = min(len(whole), len(frames))
            table_features = true_rows[list(recipe.columns)].to_numpy()[:m]
            gap = np.abs(whole[:m] - table_features).mean() / np.abs(table_features).mean()
            if len(whole) < len(frames) or gap > 1e-4:
                notes.append(
                    f"{track}: the pairs table has {len(frames)} frames, its music {len(whole)}, and their "
                    f"features differ by {gap:.1%} (mean |difference| / mean |value|): the pairs table "
                    f"was made from other audio; scored on the overlap"
                )
            n = min(len(frames), len(offline.poses))
            true = true_rows[list(ANGLE_COLUMNS)].to_numpy(np.float64)[:n]
            safe = [filtered(q, recipe.fps, 1.0)[:n] for q in (live.poses, offline.poses)]
            row = [
                aje(live.poses[:n], true),
                aje(offline.poses[:n], true),
                aje(live.poses[:n], offline.poses[:n]),
                aje(safe[0], true),
                aje(safe[1], true),
                aje(safe[0], safe[1]),
            ]
            rows.append(row)
            print(
                f"{track:8} {n:6d}  {row[0]:9.4f} {row[1]:9.4f} {row[2]:9.4f} | {row[3]:9.4f} {row[4]:9.4f} "
                f"{row[5]:9.4f}  {live.duration_s / live.features_s:.2f}× real time, "
                f"{1000 * np.median(live.latency_s):.0f}/{1000 * live.latency_s.max():.0f} ms",
                flush=True,
            )
    mean = np.mean(rows, axis=0)
    print(
        f"{'mean':8} {'':6}  {mean[0]:9.4f} {mean[1]:9.4f} {mean[2]:9.4f} | {mean[3]:9.4f} {mean[4]:9.4f} "
        f"{mean[5]:9.4f}"
    )
    for note in notes:
        print("note: " + note)
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, help="a trained checkpoint (default: a small untrained MDLT-M)")
    parser.add_argument("--minutes", type=float, default=11.0)
    parser.add_argument("--stream-seconds", type=float, default=30.0)
    parser.add_argument(
        "--validation",
        type=Path,
        metavar="MODEL_DIR",
        help="a training run's folder (best.pt, run.json): live vs offline vs true poses on its "
        "test tracks, instead of the song",
    )
    parser.add_argument("--dataset", help="with --validation: the data set (default: params.yaml dataset)")
    parser.add_argument("--raw", type=Path, help="with --validation: its music (default data/raw/<dataset>)")
    parser.add_argument(
        "--pairs", type=Path, help="with --validation: the true poses (default data/pairs/<dataset>.parquet)"
    )
    parser.add_argument("--val-seconds", type=float, help="with --validation: only the first S s of each track")
    args = parser.parse_args()
    if args.validation is not None:
        return validation(args)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        song = make_song(tmp / "song.wav", args.minutes)
        ckpt = args.model or make_checkpoint(tmp / "model.pt", song)
        config = ProjectConfig.load("params.yaml").dance
        if config.threads > 0:  # as `mdlt dance` does (dance.threads): small per-frame steps
            torch.set_num_threads(config.threads)
        result = run_dance(
            song, ckpt, tmp / "dance.parquet", config, progress=False, chain=ProjectConfig.load("params.yaml").deploy
        )
        table, fps = result.table, result.fps
        seconds = args.minutes * 60
        print(f"song: {seconds:.0f} s ({args.minutes:g} min), 44.1 kHz stereo; model {ckpt}")
        print(
            f"frames: {len(table)}, expected duration × fps = {seconds * fps:.0f} (±1): "
            f"{'ok' if abs(len(table) - seconds * fps) <= 1 else 'WRONG'}"
        )
        steps = np.diff(table["t"].to_numpy())
        print(
            f"timestamps uniform: max |Δt − 1/fps| = {np.abs(steps - 1 / fps).max():.2e} s; "
            f"finite: {bool(np.isfinite(table.to_numpy()).all())}"
        )
        total = result.features_s + result.generation_s
        print(
            f"features {result.features_s:.1f} s ({seconds / result.features_s:.1f}× real time), "
            f"generation {result.generation_s:.1f} s ({seconds / result.generation_s:.1f}× real time, "
            f"{len(table) / result.generation_s:.0f} frames/s), total {total:.1f} s = {seconds / total:.1f}× real time"
        )
        print(result.safety.summary())

        # Live against offline on the song's first --stream-seconds (the same model and normaliser).
        clip = first_seconds(song, args.stream_seconds, tmp / "clip.wav")
        checkpoint, recipe = load_dance_checkpoint(ckpt)
        model, normaliser = checkpoint.build_model(), checkpoint.build_normaliser()
        live, offline = live_and_offline(
            clip, model, normaliser, recipe, config, ProjectConfig.load("params.yaml").deploy
        )
        offline_features = offline.features
        chain = ProjectConfig.load("params.yaml").deploy
        safe_live, safe_offline = (filtered(q, recipe.fps, chain.limit_fraction) for q in (live.poses, offline.poses))
        print(
            f"stream ({args.stream_seconds:g} s, chunk {config.stream.chunk_s} s, "
            f"context {config.stream.context_s} s): {live.features_s:.1f} s of compute = "
            f"{live.duration_s / live.features_s:.2f}× real time; latency per frame "
            f"median {1000 * np.median(live.latency_s):.0f} ms, worst {1000 * live.latency_s.max():.0f} ms"
        )
        print(
            f"AJE live vs offline: generated {aje(live.poses, offline.poses):.4f} rad, "
            f"after the safety filter {aje(safe_live, safe_offline):.4f} rad"
        )
        relative = {
            name: np.abs(live.features[:, a:b] - offline_features[:, a:b]).mean()
            / max(np.abs(offline_features[:, a:b]).mean(), 1e-9)
            for name, (a, b) in FEATURE_GROUPS.items()
        }
        print(
            "live − offline features, mean |difference| / mean |offline| per group: "
            + ", ".join(f"{name} {value:.3f}" for name, value in relative.items())
        )
        print(f"beats: live {live.features[:, 53].sum():.0f}, offline {offline_features[:, 53].sum():.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
