"""The report's figures: learning curves from the dvclive files, predicted against true angles, the
arm's speed against the music's beats, the arm's range on music the generator did not make."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mdlt.fileio import atomic_path
from mdlt.metrics import arm_speed, motion_beats


def _save(fig, out: str | Path, dpi: int) -> Path:
    """The figure as a PNG at `out`, written atomically, and closed."""
    import matplotlib.pyplot as plt

    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi)
    plt.close(fig)
    return Path(out)


def _dvclive_series(models_dir: Path) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """metric name → run name → (steps, values) from every `<run>/live/plots/metrics/**/*.tsv`."""
    import csv

    series: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for path in sorted(models_dir.glob("*/live/plots/metrics/**/*.tsv")):
        run = path.relative_to(models_dir).parts[0]
        metric = path.relative_to(models_dir / run / "live" / "plots" / "metrics").with_suffix("").as_posix()
        with path.open() as f:
            rows = list(csv.DictReader(f, delimiter="\t"))
        if not rows or "step" not in rows[0]:
            continue
        value_key = [k for k in rows[0] if k not in ("timestamp", "step")][-1]
        steps = np.array([float(r["step"]) for r in rows])
        values = np.array([float(r[value_key]) for r in rows])
        series.setdefault(metric, {})[run] = (steps, values)
    return series


def plot_learning_curves(models_dir: str | Path, out: str | Path) -> Path | None:
    """One panel per dvclive metric, a line per run; None if there are no dvclive files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = _dvclive_series(Path(models_dir))
    if not series:
        return None
    fig, axes = plt.subplots(1, len(series), figsize=(5 * len(series), 3.6), squeeze=False)
    for ax, (metric, runs) in zip(axes[0], sorted(series.items())):
        for run, (steps, values) in sorted(runs.items()):
            ax.plot(steps, values, label=run, lw=1.2)
        ax.set(title=metric, xlabel="step")
        if metric.endswith("loss"):
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, out, 110)


def plot_angles(true: np.ndarray, predicted: dict[str, np.ndarray], fps: float, track: str, out: str | Path) -> Path:
    """Predicted vs true q1..q4 over time for one track (a panel per joint)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(true)) / fps
    fig, axes = plt.subplots(4, 1, figsize=(11, 8), sharex=True)
    for j, ax in enumerate(axes):
        for name, q in predicted.items():
            ax.plot(t, q[:, j], lw=1.0, label=name, alpha=0.85)
        ax.plot(t, true[:, j], color="black", lw=1.4, label="true", zorder=3)
        ax.set_ylabel(f"q{j + 1} (rad)")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{track}: predicted vs true joint angles")
    axes[0].legend(fontsize=8, ncol=len(predicted) + 1)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    return _save(fig, out, 100)


def find_audio(audio_dir: str | Path, track: str) -> Path:
    """The music file of a track (`<track>.wav`, or another extension librosa reads)."""
    audio_dir = Path(audio_dir)
    for ext in (".wav", ".flac", ".ogg", ".mp3"):
        if (audio_dir / f"{track}{ext}").is_file():
            return audio_dir / f"{track}{ext}"
    raise FileNotFoundError(f"{audio_dir}: no music file for track {track} ({track}.wav or similar)")


def plot_beats(
    true: np.ndarray,
    predicted: dict[str, np.ndarray],
    music_beats: np.ndarray,
    fps: float,
    track: str,
    seconds: float,
    sigma: float,
    out: str | Path,
) -> Path:
    """The arm's mean angular speed (smoothed as BAS smooths it) of the true and generated dances over
    `seconds` from one second before the first music beat, with the music's beats as vertical lines and
    each motion beat as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(2, min(len(true), int(round(seconds * fps))))
    start = int(min(max(0, music_beats[0] - fps), len(true) - n)) if len(music_beats) else 0
    fig, ax = plt.subplots(figsize=(11, 3.6))
    for beat in music_beats[(music_beats >= start) & (music_beats < start + n)]:
        ax.axvline(beat / fps, color="0.6", lw=0.9)
    for name, q in {"true": true, **predicted}.items():
        window = q[start : start + n]
        speed = arm_speed(window, sigma) * fps  # rad/s
        t = (start + np.arange(len(speed)) + 1) / fps
        (line,) = ax.plot(
            t,
            speed,
            lw=1.6 if name == "true" else 1.1,
            color="black" if name == "true" else None,
            label=name,
            zorder=3 if name == "true" else 2,
        )
        beats = motion_beats(window, sigma) - 1
        ax.plot(t[beats], speed[beats], "o", ms=3.5, color=line.get_color(), zorder=4)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean joint speed (rad/s)")
    ax.set_title(f"{track}: the arm's speed against the music's beats (grey lines); dots: motion beats")
    ax.legend(fontsize=8, ncol=len(predicted) + 1)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return _save(fig, out, 100)


def plot_dance_range(ranges: dict[str, list[dict]], names: dict[str, str], out: str | Path) -> Path:
    """A panel per variant: each joint's range (std, % of the training dances') per piece of music,
    the true dances and the test pieces first (`aggregate_dance_ranges` rows), 100 % marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(ranges), figsize=(6.5 * len(ranges), 3.8), squeeze=False, sharey=True)
    for ax, (variant, rows) in zip(axes[0], ranges.items()):
        x = np.arange(len(rows))
        for j, joint in enumerate(("q1 pan", "q2 lift", "q3 elbow", "q4 wrist")):
            ax.bar(x + (j - 1.5) * 0.2, [100 * r["range"][j] for r in rows], 0.2, label=joint)
        ax.axhline(100, color="k", lw=0.8, ls="--")
        ax.set_xticks(x, [r["music"] for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set(title=f"{names[variant]}: how far the arm moves", ylabel="std, % of the training dances'")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, out, 110)
