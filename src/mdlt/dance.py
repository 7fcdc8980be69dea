"""`mdlt dance`: a song and a trained checkpoint in, a safe UR3 trajectory out (SPEC §7).

song → features with exactly the checkpoint's recipe (`Checkpoint.features`; any file librosa/soundfile
reads, any rate or channel count, resampled by `mdlt.audio.load_audio`) → the checkpoint's normaliser
→ `mdlt.generate.generate` (or, with `stream`, `mdlt.stream.stream_dance`; both in `generate_poses`)
→ the deployment chain (`mdlt.deploy`, params.yaml `deploy:`; its safety filter always on) → a table at
the model's fps:

    t                  seconds, frame i at i / fps
    q1..q4             the safe arm angles (rad) that drive the first four joints
    shoulder_pan .. wrist_3   the six UR3 joint values (rad): q1..q4, then wrist_2/wrist_3 held at
                              params.yaml robot.wrist_2 / robot.wrist_3

written as CSV or parquet, and optionally a video of the simulated UR3 with the music and a URScript
program (`mdlt.robot.urscript`).
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from mdlt.audio import CHUNK_SECONDS, FeatureConfig, check_finite, features_from_signal, load_audio
from mdlt.checkpoint import Checkpoint, load_checkpoint
from mdlt.data.schema import ANGLE_COLUMNS
from mdlt.deploy import DeployConfig, LiveChain, deploy_piece
from mdlt.fileio import atomic_path, check_outputs, check_suffix
from mdlt.generate import generate, generation_mode, torch_threads
from mdlt.models.transformer import check_generation
from mdlt.robot import JOINT_NAMES, RobotConfig
from mdlt.robot.safety import SafetyReport
from mdlt.robot.urscript import URScriptConfig, write_urscript
from mdlt.robot.video import write_video
from mdlt.stream import StreamConfig, stream_dance

TRAJECTORY_SUFFIXES = (".csv", ".parquet")


@dataclass(frozen=True)
class VideoConfig:
    """The rendered dance; defaults match params.yaml `dance.video`."""

    fps: float = 30.0  # video frame rate: the trajectory is sampled at the nearest frame (renders are slow)
    quality: int = 7  # imageio-ffmpeg quality 1-10 (10 = best, largest)
    audio_rate: int = 48000  # Hz of the AAC music track

    def __post_init__(self) -> None:
        if not 0 < self.fps <= 240:
            raise ValueError(f"params.yaml: dance.video.fps must be in (0, 240], got {self.fps}")
        if not 1 <= self.quality <= 10:
            raise ValueError(f"params.yaml: dance.video.quality must be 1 to 10, got {self.quality}")
        if not 8000 <= self.audio_rate <= 192_000:
            raise ValueError(f"params.yaml: dance.video.audio_rate must be 8000 to 192000 Hz, got {self.audio_rate}")


@dataclass(frozen=True)
class DanceConfig:
    """`params.yaml: dance`; defaults match it. What runs after the model is `deploy:` (`mdlt.deploy`)."""

    device: str = "auto"  # where the model runs: auto (cuda if available), cpu, cuda
    generation: str = "crossfade"  # MDLT-T: crossfade or sliding (the paper's); an inference setting
    threads: int = 1  # torch CPU threads while generating (frame-by-frame steps are small); 0 = torch's default
    urscript: URScriptConfig = field(default_factory=URScriptConfig)
    video: VideoConfig = field(default_factory=VideoConfig)
    stream: StreamConfig = field(default_factory=StreamConfig)

    def __post_init__(self) -> None:
        if self.threads < 0:
            raise ValueError(f"params.yaml: dance.threads must be >= 0, got {self.threads}")
        check_generation(self.generation, 2, "params.yaml: dance.generation")


@dataclass
class Dance:
    """A generated, filtered dance and what it took."""

    table: pd.DataFrame  # t, q1..q4, the six joints
    fps: float
    duration_s: float  # of the audio
    safety: SafetyReport
    changed: dict[str, float]  # each deployment step's share of changed frames (`mdlt.deploy`)
    features_s: float  # wall time of the feature extraction (offline) or of the whole stream
    generation_s: float  # wall time of generation (offline; 0 when streamed: it is inside features_s)
    latency_s: np.ndarray | None = None  # per frame, with stream
    range_share: np.ndarray | None = None  # each joint's std as a share of the training dances' spread (the
    # checkpoint's dance_spread; None without one)
    eased_beats: np.ndarray | None = None  # frames of the music's beats the dance was eased into (offline, with
    # deploy.beat_easing; None otherwise)

    @property
    def joints(self) -> np.ndarray:
        return self.table[list(JOINT_NAMES)].to_numpy()

    def summary(self) -> str:
        total = self.features_s + self.generation_s
        speed = f"= {self.duration_s / max(total, 1e-9):.1f}x real time"
        lines = [f"{self.duration_s:.1f} s of music -> {len(self.table)} frames at {self.fps:g} fps"]
        if self.latency_s is None:
            lines.append(
                f"features {self.features_s:.1f} s, generation {self.generation_s:.1f} s "
                f"({len(self.table) / max(self.generation_s, 1e-9):.0f} frames/s), total {total:.1f} s {speed}"
            )
        else:
            lines.append(
                f"streamed (features and generation) in {total:.1f} s {speed}; latency per frame: "
                f"median {1000 * np.median(self.latency_s):.0f} ms, worst {1000 * self.latency_s.max():.0f} ms"
            )
        if self.range_share is not None:
            lines.append(
                "the arm moves over "
                + " ".join(f"{100 * r:.0f} %" for r in self.range_share)
                + " of the training dances' range (q1..q4, std against std)"
            )
        if self.eased_beats is not None:  # without dance.ease_weak_beats, none of a quiet intro or ending
            beats = self.eased_beats / self.fps
            lines.append(
                f"eased into the music's {len(beats)} beats from {beats[0]:.1f} s to {beats[-1]:.1f} s"
                if len(beats)
                else "no beats found in the music: the dance is not eased"
            )
        lines.append(
            "deployment chain, share of frames changed: "
            + ", ".join(f"{step} {100 * share:.1f} %" for step, share in self.changed.items())
        )
        lines.append(self.safety.summary())
        return "\n".join(lines)


def load_dance_checkpoint(path: str | Path, variant: str | None = None) -> tuple[Checkpoint, FeatureConfig]:
    """The checkpoint and its feature recipe; ValueError names the file for a bad recipe."""
    checkpoint = load_checkpoint(path, variant)
    return checkpoint, checkpoint.feature_recipe(path)


def held_wrists(robot: RobotConfig) -> np.ndarray:
    """wrist_2, wrist_3 (rad) of params.yaml, checked against their position limits."""
    wrists = np.array([robot.wrist_2, robot.wrist_3], np.float64)
    if (np.abs(wrists) > robot.position_limits[4:]).any():
        raise ValueError(
            f"params.yaml: robot.wrist_2/wrist_3 = {wrists.tolist()} rad lie outside their position limits"
        )
    return wrists


def trajectory_table(arm: np.ndarray, fps: float, robot: RobotConfig) -> pd.DataFrame:
    """The output table of safe arm angles (N, 4): t, q1..q4, the six joint values."""
    wrists = held_wrists(robot)
    frame = np.arange(len(arm))
    table = pd.DataFrame({"t": frame / fps})
    for i, name in enumerate(ANGLE_COLUMNS):
        table[name] = arm[:, i]
    for i, name in enumerate(JOINT_NAMES):
        table[name] = arm[:, i] if i < 4 else wrists[i - 4]
    return table


@dataclass
class Generated:
    """The poses of one song before the deployment chain's offline steps (`generate_poses`)."""

    poses: np.ndarray  # (T, 4) offline: the model's own output; streamed: the live chain's final frames
    features: np.ndarray  # (T, F) the raw features they were generated from (live ones when streamed)
    duration_s: float  # of the audio
    features_s: float  # wall time of the feature extraction (offline) or of the whole stream
    generation_s: float  # wall time of generation (offline; 0 when streamed: it is inside features_s)
    latency_s: np.ndarray | None = None  # per frame, when streamed
    live: LiveChain | None = None  # the stream's chain, which `finish`es it


def song_features(song: Path, recipe: FeatureConfig, chunk_seconds: float, progress: bool) -> tuple[np.ndarray, float]:
    """The raw features (T, F) of a whole song with the checkpoint's recipe, and its duration (s)."""
    samples = load_audio(song, recipe)
    duration = len(samples) / recipe.sample_rate
    if progress:  # one library call, no bar: say what is taking the time
        print(f"features of {song.name} ({duration:.0f} s of audio) ...", file=sys.stderr, flush=True)
    return check_finite(features_from_signal(samples, recipe, chunk_seconds), str(song)), duration


def generate_poses(
    song: str | Path,
    model,
    normaliser,
    recipe: FeatureConfig,
    config: DanceConfig = DanceConfig(),
    stream: bool = False,
    progress: bool = True,
    chunk_seconds: float = CHUNK_SECONDS,
    robot: RobotConfig = RobotConfig(),
    chain: DeployConfig = DeployConfig(),
) -> Generated:
    """The poses `mdlt dance` generates for `song`, offline (the model's own output, `mdlt.generate.generate`
    on the song's normalised features) or live (`stream`: `mdlt.stream.stream_dance` with `config.stream`,
    the chain's causal steps run frame by frame). Either runs on `config.threads` torch threads on
    `config.device`, MDLT-T generating as `config.generation` (the model's own mode is put back after);
    both give 1 + samples // hop frames. Offline, a song longer than twice `chunk_seconds` has its
    features computed in chunks."""
    song = Path(song)
    with torch_threads(config.threads), generation_mode(model, config.generation):
        begin = time.perf_counter()
        if stream:
            live = LiveChain(recipe.fps, robot, chain, config.stream.smoothing)
            result = stream_dance(song, model, normaliser, recipe, config.stream, config.device, progress, live)
            return Generated(
                result.poses, result.features, result.audio_s, time.perf_counter() - begin, 0.0, result.latency_s, live
            )
        raw, duration = song_features(song, recipe, chunk_seconds, progress)
        features_s = time.perf_counter() - begin
        begin = time.perf_counter()
        poses = generate(model, [normaliser.transform(raw)], device=config.device, progress=progress)[0]
        return Generated(poses, raw, duration, features_s, time.perf_counter() - begin)


def dance(
    song: str | Path,
    checkpoint_path: str | Path,
    config: DanceConfig = DanceConfig(),
    robot: RobotConfig = RobotConfig(),
    variant: str | None = None,
    stream: bool = False,
    progress: bool = True,
    chunk_seconds: float = CHUNK_SECONDS,
    chain: DeployConfig = DeployConfig(),
) -> Dance:
    """Generate the safe dance of `song` with the checkpoint (see the module docstring)."""
    song = Path(song)
    if not song.is_file():
        raise FileNotFoundError(f"{song}: no such audio file")
    held_wrists(robot)
    checkpoint, recipe = load_dance_checkpoint(checkpoint_path, variant)
    model = checkpoint.build_model("cpu")
    made = generate_poses(
        song, model, checkpoint.build_normaliser(), recipe, config, stream, progress, chunk_seconds, robot, chain
    )
    if chain.widening.floor and not checkpoint.dance_spread and not stream:
        warnings.warn(
            f"{checkpoint_path}: the checkpoint predates deploy.widening (no dance_spread); the dance is "
            "not widened (retrain, or set deploy.widening.floor 0 to silence this)",
            stacklevel=2,
        )
    if made.live is not None:  # streamed: projected and smoothed live, widening and easing need the whole song
        deployed, eased = made.live.finish(made.poses), None
    else:
        deployed, eased = deploy_piece(made.poses, made.features, recipe, robot, chain, checkpoint.dance_spread)
    safe = deployed.poses
    spread = np.asarray(checkpoint.dance_spread, np.float64)
    share = safe.std(axis=0) / np.maximum(spread, 1e-12) if len(spread) else None
    return Dance(
        trajectory_table(safe, recipe.fps, robot),
        recipe.fps,
        made.duration_s,
        deployed.safety,
        deployed.changed,
        made.features_s,
        made.generation_s,
        made.latency_s,
        share,
        eased,
    )


def write_trajectory(table: pd.DataFrame, path: str | Path) -> Path:
    """The dance table as CSV (floats in full precision) or parquet, by suffix, atomically."""
    path = check_suffix(path, TRAJECTORY_SUFFIXES, "the trajectory file")
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".csv":
            table.to_csv(tmp, index=False, float_format="%.17g")
        else:
            table.to_parquet(tmp, index=False)
    return path


def run_dance(
    song: str | Path,
    checkpoint_path: str | Path,
    out: str | Path,
    config: DanceConfig = DanceConfig(),
    robot: RobotConfig = RobotConfig(),
    video: str | Path | None = None,
    urscript: str | Path | None = None,
    variant: str | None = None,
    stream: bool = False,
    progress: bool = True,
    chunk_seconds: float = CHUNK_SECONDS,
    chain: DeployConfig = DeployConfig(),
) -> Dance:
    """`mdlt dance`: generate, then write the trajectory and the optional video and URScript."""
    check_outputs(
        {"the song": song, "the checkpoint": checkpoint_path}, {"--out": out, "--video": video, "--urscript": urscript}
    )
    check_suffix(out, TRAJECTORY_SUFFIXES, "--out")
    if video is not None:
        check_suffix(video, (".mp4",), "--video")
    result = dance(song, checkpoint_path, config, robot, variant, stream, progress, chunk_seconds, chain)
    write_trajectory(result.table, out)
    if urscript is not None:
        write_urscript(result.joints, result.fps, urscript, config.urscript)
    if video is not None:
        write_video(
            [result.joints],
            result.fps,
            song,
            video,
            config.video.fps,
            robot=robot,
            quality=config.video.quality,
            audio_rate=config.video.audio_rate,
            progress=progress,
        )
    return result


__all__ = [
    "Dance",
    "DanceConfig",
    "Generated",
    "VideoConfig",
    "dance",
    "generate_poses",
    "load_dance_checkpoint",
    "run_dance",
    "trajectory_table",
    "write_trajectory",
]
