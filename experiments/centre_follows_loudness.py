"""Does the arm's centre follow the music's loudness on unlike music, as the training dances' does?

The widening (`deploy.widening`) scales a dance's slow moves up to the training dances' spread, by at
most `max_gain`. Where a model hardly moves that gain is large, so what it scales had better be a
move the music asks for. In the embedded set the arm rises as the music grows (docs/synthetic.md).
This check dances the selection songs that change in loudness (`write_other_music(..., selection=True)`:
the waltz swells, the verse and chorus has a loud chorus, the electronic track a riser) as `mdlt dance`
does, and prints, per joint, the correlation of the arm's centre (the angles after a Gaussian of σ
`--seconds`) with the song's loudness (RMS in dB, smoothed alike), beside the same correlation in each
fold's training dances (mean over their pieces). A correlation does not change with the gain, so the
check holds for any cap.

    python experiments/centre_follows_loudness.py [--models data/models] [--songs data/experiments/other_sel/selection]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import librosa
import numpy as np
from scipy.ndimage import gaussian_filter1d

from mdlt.checkpoint import load_checkpoint
from mdlt.dance import dance
from mdlt.data.dataset import list_tracks
from mdlt.data.other_music import write_other_music
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.fileio import check_output_folder
from mdlt.project import ProjectConfig

KINDS = ("waltz-swelling", "verse-and-chorus", "electronic-speeding-up")  # the songs whose loudness changes


def loudness(path: Path, frames: int, fps: float, sigma: float) -> np.ndarray:
    """The song's RMS level in dB at `fps`, `frames` long, smoothed by a Gaussian of `sigma` frames."""
    y, sr = librosa.load(path, sr=22050)
    level = librosa.amplitude_to_db(librosa.feature.rms(y=y, hop_length=int(sr / fps))[0] + 1e-6)
    return gaussian_filter1d(np.interp(np.arange(frames), np.arange(len(level)), level), sigma)


def centre_correlations(angles: np.ndarray, level: np.ndarray, sigma: float) -> np.ndarray:
    """Per joint, the correlation of the angles (T, J) after a Gaussian of `sigma` frames with `level` (T,)."""
    centre = gaussian_filter1d(angles, sigma, axis=0)
    centre, level = centre - centre.mean(axis=0), level - level.mean()
    return (centre * level[:, None]).sum(axis=0) / np.sqrt((centre**2).sum(axis=0) * (level**2).sum() + 1e-12)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", type=Path, default=Path("data/models"))
    parser.add_argument("--pairs", type=Path, default=Path("data/pairs/synthetic.parquet"))
    parser.add_argument("--raw", type=Path, default=Path("data/raw/synthetic"))
    parser.add_argument("--out", type=Path, default=Path("data/experiments/centre_follows_loudness"))
    parser.add_argument("--seconds", type=float, default=1.0, help="σ of the Gaussian that takes the centre")
    args = parser.parse_args()
    # write_other_music rewrites --out whole: it must not hold an input
    check_output_folder(args.out, "--out", {"--models": args.models, "--pairs": args.pairs, "--raw": args.raw})
    project = ProjectConfig.load()
    songs = {
        name: path
        for name, path in write_other_music(args.out, project.other_music, selection=True).items()
        if name.startswith(KINDS)
    }
    pairs = read_table(args.pairs, "pairs")
    music = {t.track: t.audio_path for t in list_tracks("synthetic", args.raw)}
    for run in sorted(p for p in args.models.iterdir() if (p / "best.pt").is_file()):
        checkpoint = load_checkpoint(run / "best.pt")
        fps = checkpoint.feature_recipe(run / "best.pt").fps
        sigma = args.seconds * fps
        training = []
        for track in checkpoint.train_tracks:
            truth = pairs[pairs["track"] == track].sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy(np.float64)
            training.append(centre_correlations(truth, loudness(music[track], len(truth), fps, sigma), sigma))
        cells = [f"training dances {' '.join(f'{c:+.2f}' for c in np.mean(training, axis=0))}"]
        for name, path in songs.items():
            angles = dance(path, run / "best.pt", project.dance, project.robot, progress=False).joints[:, :4]
            correlations = centre_correlations(angles, loudness(path, len(angles), fps, sigma), sigma)
            cells.append(f"{name} {' '.join(f'{c:+.2f}' for c in correlations)}")
        print(f"{run.name} (q1..q4): " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
