"""The report (SPEC §6, the `report` stage): fold results aggregated, tables, plots and the robot video.

Writes into one folder:

    metrics.json  `own.<method>.<metric>` and `deployed.<method>.<metric>`, each {mean, std, ci95, n}
                  (mean over test pieces, std across folds × seeds, bootstrap interval over pieces),
                  the models' differences to the baselines with intervals, the paper's layout per genre,
                  each deployment step's share of changed frames, floor_aje, seeds, the paper's
                  selection figure, the AJE bar, and (with `dance_range_dir`) how far each variant
                  moves the arm on music the generator did not make (`dance_range`)
    headline.json the few numbers `dvc exp show` and `dvc metrics diff` show (the DVC metrics file)
    pieces.parquet a row per (fold, seed, track, method, layer) with every metric
    index.md      the report in Markdown; index.html the same page, self-contained but for its media
                  (relative links, no scripts or styles from the internet)
    media/        learning curves (from the dvclive files), predicted vs true angles, the UR3 video (MP4
                  with the music)

The page is built once as a list of blocks (headings, paragraphs, tables, images, a video) and
rendered to both formats, so the two never disagree.

    aggregate.py  fold results → metrics.json's numbers (ReportConfig, the paper's figures)
    page.py       the page as blocks, to Markdown and HTML
    figures.py    learning curves, angles and beat plots
    (here)        `write_report`: everything into the report folder, the robot video included
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mdlt.data.schema import ANGLE_COLUMNS, beat_frames, read_table
from mdlt.evaluate import EvalConfig
from mdlt.fileio import atomic_path, check_output_folder
from mdlt.report.aggregate import (
    PAPER,
    VARIANT_NAMES,
    ReportConfig,
    aggregate,
    aggregate_dance_ranges,
    headline,
    load_dance_ranges,
    load_evaluations,
    load_paper_selection,
    run_name,
)
from mdlt.report.figures import find_audio, plot_angles, plot_beats, plot_dance_range, plot_learning_curves
from mdlt.report.markup import to_html, to_markdown
from mdlt.report.page import report_blocks, summary_text
from mdlt.robot import RobotConfig
from mdlt.robot.video import write_video

__all__ = ["PAPER", "ReportConfig", "aggregate", "load_evaluations", "summary_text", "write_report"]


def _read_angles(path: Path, track: str) -> np.ndarray:
    table = read_table(path, "angles")
    return table.loc[table["track"] == track].sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy(np.float64)


def write_report(
    evals_dir: str | Path,
    models_dir: str | Path,
    pairs_path: str | Path,
    audio_dir: str | Path,
    out_dir: str | Path,
    dataset: str,
    protocol: str,
    folds: list[int],
    seeds: list[int],
    config: ReportConfig = ReportConfig(),
    robot_config=None,
    progress: bool = True,
    dance_range_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Aggregate the fold results (and the dance_range results in `dance_range_dir`, if given) and
    write metrics.json, index.md, index.html and media/ (see module)."""
    evals_dir, models_dir, out_dir = Path(evals_dir), Path(models_dir), Path(out_dir)
    inputs = {
        "the evaluations": evals_dir,
        "the models": models_dir,
        "the pairs table": pairs_path,
        "the music": audio_dir,
        "the dance ranges": dance_range_dir,
    }
    check_output_folder(out_dir, "the report folder", {k: p for k, p in inputs.items() if p is not None})
    results = load_evaluations(evals_dir, folds, seeds)
    variants = list(results)
    metrics, pieces = aggregate(results, config, load_paper_selection(models_dir, folds, seeds, tuple(results)))
    if dance_range_dir is not None:
        ranges = load_dance_ranges(dance_range_dir, folds, seeds, tuple(results))
        metrics["dance_range"] = aggregate_dance_ranges(ranges)
    metrics["dataset"], metrics["protocol"], metrics["folds"] = dataset, protocol, len(folds)
    media = out_dir / "media"
    media.mkdir(parents=True, exist_ok=True)
    for stale in media.iterdir():  # the folder is one DVC output: only this run's files
        if stale.is_file():
            stale.unlink()

    first = results[config.video_variant][0]
    track = first["tracks"][0]["track"]
    fps = float(first["fps"])
    pairs = read_table(pairs_path, "pairs")
    true = pairs.loc[pairs["track"] == track].sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy(np.float64)
    predicted = {
        VARIANT_NAMES[v]: _read_angles(evals_dir / f"{run_name(v, folds[0], seeds[0])}.parquet", track)  # own layer
        for v in variants
        if track in {t["track"] for t in results[v][0]["tracks"]}
    }
    angles_png = plot_angles(true, predicted, fps, track, media / f"angles_{track}.png")
    music_beats = beat_frames(pairs.loc[pairs["track"] == track].sort_values("frame")["beat"])
    beat_smoothing = float(first.get("config", {}).get("beat_smoothing", EvalConfig().beat_smoothing))
    beats_png = plot_beats(
        true, predicted, music_beats, fps, track, config.video_seconds, beat_smoothing, media / f"beats_{track}.png"
    )
    curves_png = plot_learning_curves(models_dir, media / "learning_curves.png")
    range_png = (
        plot_dance_range(metrics["dance_range"], VARIANT_NAMES, media / "dance_range.png")
        if metrics.get("dance_range")
        else None
    )
    video = write_video(
        [
            _read_angles(evals_dir / f"{run_name(config.video_variant, folds[0], seeds[0])}.deployed.parquet", track),
            true,
        ],
        fps,
        find_audio(audio_dir, track),
        media / f"dance_{config.video_variant}_{track}.mp4",
        config.video_fps,
        config.video_seconds,
        robot_config or RobotConfig(),
        progress=progress,
    )

    blocks = report_blocks(
        metrics,
        variants,
        dataset,
        protocol,
        folds,
        first,
        track,
        config,
        out_dir,
        angles_png,
        beats_png,
        curves_png,
        video,
        models_dir,
        results[variants[0]],
        range_png,
    )
    title = f"mdlt report: {dataset}"
    with atomic_path(out_dir / "metrics.json") as tmp:
        tmp.write_text(json.dumps(metrics, indent=1) + "\n")
    with atomic_path(out_dir / "headline.json") as tmp:
        tmp.write_text(json.dumps(headline(metrics), indent=1) + "\n")
    with atomic_path(out_dir / "pieces.parquet") as tmp:
        pieces.to_parquet(tmp, index=False)
    with atomic_path(out_dir / "index.md") as tmp:
        tmp.write_text(to_markdown([("h", 1, title), *blocks]))
    with atomic_path(out_dir / "index.html") as tmp:
        tmp.write_text(to_html([("h", 1, title), *blocks], title))
    return metrics
