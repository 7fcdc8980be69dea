"""The report (SPEC §6, the `report` stage): fold results aggregated, tables, plots and the robot video.

Writes into one folder:

    metrics.json  mean ± sample std across folds (on each fold's test pieces) per variant, baseline and
                  metric (all tracks and per genre), MDLT-T's other generation modes, the paper's
                  selection figure (lowest test AJE over training, optimistic, labelled), how each
                  variant stands against the best baseline, the AJE bar; `dvc metrics` reads it
    index.md      the report in Markdown; index.html the same page, self-contained but for its media
                  (relative links, no scripts or styles from the internet)
    media/        learning curves (from the dvclive files), predicted vs true angles, the UR3 video (MP4
                  with the music)

The page is built once as a list of blocks (headings, paragraphs, tables, images, a video) and
rendered to both formats, so the two never disagree.
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mdlt.config import read_section, section
from mdlt.data.schema import ANGLE_COLUMNS, read_table
from mdlt.evaluate import BASELINES, SUMMARY_METRICS, EvalConfig
from mdlt.fileio import atomic_path, check_output_folder
from mdlt.metrics import arm_speed, motion_beats
from mdlt.robot import RobotConfig
from mdlt.robot.video import write_video

VARIANTS = ("transformer", "mamba")
VARIANT_NAMES = {"transformer": "MDLT-T", "mamba": "MDLT-M"}
METHOD_NAMES = {**VARIANT_NAMES, "mean_pose": "mean pose", "random_dance": "random dance",
                "nearest_neighbour": "nearest neighbour (audio)", "ground_truth": "ground truth"}
METRIC_NAMES = {"aje": "AJE (rad)", "fid": "FID (rad²)", "fid_k": "FID_k", "div_k": "Div_k", "bas": "BAS",
                "over_velocity": "over vel. limit", "over_acceleration": "over acc. limit",
                "jerk": "jerk (rad/s³)", "tracking_rms": "tracking RMS (rad)"}
# Which way is better: lower, higher, or nearer the ground truth's value.
DIRECTION = {"bas": "higher", "div_k": "truth"}
# The paper's published numbers (mean, std): Table 1 (AIST++; FID as published, in %) and Table 2
# (PhantomDance). Shown only when the data set is the paper's.
PAPER = {
    "aistpp": {
        "transformer": {"All genres": ((0.58, 0.10), (1.32, 0.64)), "BR": ((0.57, 0.13), (0.46, 0.25)),
                        "HO": ((0.25, 0.03), (0.06, 0.04)), "JB": ((0.57, 0.16), (0.79, 0.75)),
                        "JS": ((0.35, 0.13), (0.38, 0.36)), "KR": ((0.58, 0.27), (0.76, 0.59)),
                        "LH": ((0.30, 0.04), (0.10, 0.05)), "LO": ((0.45, 0.18), (0.74, 0.92)),
                        "MH": ((0.33, 0.10), (0.11, 0.06)), "PO": ((0.23, 0.06), (0.16, 0.11)),
                        "WA": ((0.62, 0.28), (0.75, 0.96))},
        "mamba": {"All genres": ((0.57, 0.06), (0.96, 0.31)), "BR": ((0.53, 0.04), (0.40, 0.18)),
                  "HO": ((0.25, 0.04), (0.13, 0.08)), "JB": ((0.57, 0.15), (0.61, 0.50)),
                  "JS": ((0.34, 0.08), (0.22, 0.19)), "KR": ((0.61, 0.19), (0.91, 1.05)),
                  "LH": ((0.29, 0.05), (0.06, 0.01)), "LO": ((0.47, 0.14), (0.51, 0.65)),
                  "MH": ((0.33, 0.05), (0.12, 0.05)), "PO": ((0.29, 0.10), (0.24, 0.25)),
                  "WA": ((0.63, 0.25), (1.03, 1.68))},
    },
    "phantomdance": {"transformer": {"All genres": ((0.87, 0.02), (0.39, 0.02))},
                     "mamba": {"All genres": ((0.73, 0.01), (0.82, 0.01))}},
}


@dataclass(frozen=True)
class ReportConfig:
    """Report settings; defaults match params.yaml `report:`."""

    aje_bar: float = 0.20              # AJE a variant must beat the mean-pose baseline by (relative)
    video_variant: str = "transformer"  # whose generated dance the video shows (first fold, first track)
    video_seconds: float = 10.0        # video length from the track's start (the whole track if shorter)
    video_fps: int = 30                # video frame rate (the dance is subsampled to it)

    def __post_init__(self) -> None:
        if self.video_variant not in VARIANTS:
            raise ValueError(f"report.video_variant must be one of {', '.join(VARIANTS)}, got {self.video_variant!r}")
        if self.video_seconds <= 0 or self.video_fps <= 0 or not 0 <= self.aje_bar < 1:
            raise ValueError(f"report: need video_seconds > 0, video_fps > 0, 0 <= aje_bar < 1; got {self}")

    @classmethod
    def from_params(cls, section: dict[str, Any]) -> "ReportConfig":
        """From params.yaml `report:`; unknown keys and wrong types are errors."""
        return read_section(cls, section, "report")


# --- Aggregation ---------------------------------------------------------------------------------


def load_evaluations(evals_dir: str | Path, folds: list[int], variants: tuple[str, ...] = VARIANTS) -> dict[str, list[dict]]:
    """The evaluate results `<variant>-<fold>.json` per variant, in fold order; FileNotFoundError names
    a missing one (a partial report would look complete)."""
    evals_dir = Path(evals_dir)
    results: dict[str, list[dict]] = {}
    for variant in variants:
        results[variant] = []
        for fold in folds:
            path = evals_dir / f"{variant}-{fold}.json"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: no evaluation of {variant} fold {fold} (run its evaluate stage)")
            try:
                result = json.loads(path.read_text())
                result["methods"]["model"]["all"]
            except (json.JSONDecodeError, KeyError, TypeError) as err:
                raise ValueError(f"{path}: not an evaluate result ({err})") from err
            if result.get("variant") != variant:
                raise ValueError(f"{path}: holds a {result.get('variant')} evaluation, expected {variant}")
            results[variant].append(result)
    return results


def _mean_std(values: list[float | None]) -> dict[str, float | None]:
    """Mean and sample std (ddof 1) across folds of the defined values; std None for one fold (no
    spread can be measured), both None where no value is."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return {"mean": None, "std": None, "folds": 0}
    std = float(np.std(finite, ddof=1)) if len(finite) > 1 else None
    return {"mean": float(np.mean(finite)), "std": std, "folds": len(finite)}


def load_paper_selection(models_dir: str | Path, folds: list[int], variants: tuple[str, ...] = VARIANTS) -> dict[str, list]:
    """Per variant, the paper's selection figure of each fold (`<variant>-<fold>/summary.json`:
    the lowest test AJE over training); None for a run without one."""
    figures: dict[str, list] = {}
    for variant in variants:
        figures[variant] = []
        for fold in folds:
            path = Path(models_dir) / f"{variant}-{fold}" / "summary.json"
            try:
                figures[variant].append(json.loads(path.read_text()).get("paper_aje"))
            except (OSError, json.JSONDecodeError, AttributeError):
                figures[variant].append(None)
    return figures


def _aggregate_method(results: list[dict], method: str) -> dict[str, Any]:
    genres = sorted({g for r in results for g in r["methods"][method]["genres"]})
    return {
        "all": {m: _mean_std([r["methods"][method]["all"].get(m) for r in results]) for m in SUMMARY_METRICS},
        "genres": {g: {m: _mean_std([r["methods"][method]["genres"].get(g, {}).get(m) for r in results])
                       for m in SUMMARY_METRICS} for g in genres},
    }


def _better(metric: str, value: float, other: float, truth: float | None) -> bool:
    """Whether `value` is better than `other` on `metric`."""
    direction = DIRECTION.get(metric, "lower")
    if direction == "higher":
        return value > other
    if direction == "truth":
        return abs(value - truth) < abs(other - truth)
    return value < other


def _relative(metric: str, value: float, reference: float, truth: float | None) -> float | None:
    """How much better `value` is than `reference`, as a fraction of it (positive: better); None if
    the reference is 0 (no scale)."""
    direction = DIRECTION.get(metric, "lower")
    if direction == "truth":
        value, reference = abs(value - truth), abs(reference - truth)
    if reference == 0:
        return None
    gain = (value - reference) / abs(reference)
    return gain if direction == "higher" else -gain


def aggregate(results: dict[str, list[dict]], config: ReportConfig = ReportConfig(),
              paper_selection: dict[str, list] | None = None) -> dict[str, Any]:
    """The metrics file: per variant, baseline and ground truth mean ± std across folds (all tracks and
    per genre), MDLT-T's other generation modes (`<variant>_<mode>`), the paper's selection figure,
    each variant against the best baseline per metric, and the AJE bar."""
    by_fold: dict[str, dict] = {}  # baselines are the same for both variants: score each fold once
    for variant_results in results.values():
        for r in variant_results:
            by_fold.setdefault(str(r.get("fold")), r)
    folds = list(by_fold.values())
    out: dict[str, Any] = {v: _aggregate_method(rs, "model") for v, rs in results.items()}
    out["generation"] = {v: rs[0].get("generation") for v, rs in results.items()}
    out["smoothing_s"] = {v: rs[0].get("config", {}).get("smoothing_s", 0.0) for v, rs in results.items()}
    for v, rs in results.items():  # the same checkpoints generated another way (an inference setting)
        for method in sorted(m for m in rs[0]["methods"] if m.startswith("model_")):
            if all(method in r["methods"] for r in rs):
                out[f"{v}_{method.removeprefix('model_')}"] = _aggregate_method(rs, method)
    out["paper_selection"] = {v: _mean_std(f) for v, f in (paper_selection or {}).items()}
    out["baselines"] = {b: _aggregate_method(folds, b) for b in BASELINES}
    out["ground_truth"] = _aggregate_method(folds, "ground_truth")
    truth = {m: out["ground_truth"]["all"][m]["mean"] for m in SUMMARY_METRICS}
    out["vs_best_baseline"], out["aje_bar"] = {}, {}
    for variant in results:
        stand = {}
        for metric in SUMMARY_METRICS:
            value = out[variant]["all"][metric]["mean"]
            scored = {b: out["baselines"][b]["all"][metric]["mean"] for b in BASELINES}
            scored = {b: v for b, v in scored.items() if v is not None}
            if value is None or not scored or (DIRECTION.get(metric) == "truth" and truth[metric] is None):
                continue
            best = next(iter(scored))
            for b in scored:
                if _better(metric, scored[b], scored[best], truth[metric]):
                    best = b
            stand[metric] = {"baseline": best, "baseline_value": scored[best], "value": value,
                             "better": _better(metric, value, scored[best], truth[metric]),
                             "relative": _relative(metric, value, scored[best], truth[metric]),
                             "beats": [b for b in scored if _better(metric, value, scored[b], truth[metric])]}
        out["vs_best_baseline"][variant] = stand
        aje = out[variant]["all"]["aje"]["mean"]
        mean_pose = out["baselines"]["mean_pose"]["all"]["aje"]["mean"]
        random = out["baselines"]["random_dance"]["all"]["aje"]["mean"]
        vs_mean = None if aje is None or not mean_pose else aje / mean_pose - 1
        vs_random = None if aje is None or not random else aje / random - 1
        out["aje_bar"][variant] = {
            "vs_mean_pose": vs_mean, "vs_random_dance": vs_random, "bar": -config.aje_bar,
            "met": bool(vs_mean is not None and vs_random is not None and vs_mean <= -config.aje_bar and vs_random < 0),
        }
    return out


# --- The page as blocks, rendered to Markdown and HTML ---------------------------------------------


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    if value != 0 and (abs(value) >= 1e4 or abs(value) < 10 ** -digits):
        return f"{value:.{digits - 1}e}"
    return f"{value:.{digits}g}" if abs(value) >= 10 ** digits else f"{value:.{digits}f}"


def _pm(stats: dict[str, Any] | None) -> str:
    if not stats or stats.get("mean") is None:
        return "n/a"
    return f"{_fmt(stats['mean'])} ± {_fmt(stats['std'])}"  # std n/a for a single fold


def _percent(fraction: float | None) -> str:
    return "n/a" if fraction is None else f"{100 * fraction:+.0f} %".replace("-", "−")


def _to_markdown(blocks: list[tuple]) -> str:
    lines: list[str] = []
    for kind, *body in blocks:
        if kind == "h":
            lines += ["#" * body[0] + " " + body[1], ""]
        elif kind == "p":
            lines += [body[0], ""]
        elif kind == "ul":
            lines += [f"* {item}" for item in body[0]] + [""]
        elif kind == "table":
            header, rows = body
            lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            lines += ["| " + " | ".join(row) + " |" for row in rows] + [""]
        elif kind == "img":
            lines += [f"![{body[1]}]({body[0]})", ""]
        elif kind == "video":
            lines += [f"[{body[1]}]({body[0]})", ""]
    return "\n".join(lines)


def _inline_html(text: str) -> str:
    """Escaped text with Markdown's **bold** and `code` turned into tags."""
    import re

    text = html.escape(text)
    text = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", text)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", text)


def _to_html(blocks: list[tuple], title: str) -> str:
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             f"<title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;max-width:70em;margin:2em auto;padding:0 1em}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.25em .6em;"
             "text-align:right}td:first-child,th:first-child{text-align:left}img,video{max-width:100%}</style>",
             "</head>", "<body>"]
    for kind, *body in blocks:
        if kind == "h":
            parts.append(f"<h{body[0]}>{_inline_html(body[1])}</h{body[0]}>")
        elif kind == "p":
            parts.append(f"<p>{_inline_html(body[0])}</p>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{_inline_html(i)}</li>" for i in body[0]) + "</ul>")
        elif kind == "table":
            header, rows = body
            parts.append("<table><thead><tr>" + "".join(f"<th>{_inline_html(h)}</th>" for h in header)
                         + "</tr></thead><tbody>")
            parts += ["<tr>" + "".join(f"<td>{_inline_html(c)}</td>" for c in row) + "</tr>" for row in rows]
            parts.append("</tbody></table>")
        elif kind == "img":
            parts.append(f'<p><img src="{html.escape(body[0])}" alt="{html.escape(body[1])}"></p>')
        elif kind == "video":
            parts.append(f'<p><video controls src="{html.escape(body[0])}">{html.escape(body[1])}</video></p>')
    parts += ["</body>", "</html>", ""]
    return "\n".join(parts)


def summary_text(metrics: dict[str, Any], out_dir: str | Path) -> str:
    """What the stage and `mdlt report` print: the AJE bar per variant and where the report went."""
    bars = [line.replace("**", "") for line in bar_lines(metrics)]
    return "\n".join([*bars, f"wrote {out_dir}/index.html, index.md, metrics.json"])


def bar_lines(metrics: dict[str, Any]) -> list[str]:
    """One line per variant: its AJE against the mean-pose and random-dance baselines, and the bar."""
    lines = []
    for v, bar in metrics["aje_bar"].items():
        lines.append(f"**{VARIANT_NAMES[v]}**: AJE vs mean pose: {_percent(bar['vs_mean_pose'])} "
                     f"(bar: {_percent(bar['bar'])}); AJE vs random dance: {_percent(bar['vs_random_dance'])} "
                     f"(bar: below 0 %) — {'**met**' if bar['met'] else '**NOT met**'}")
    return lines


def _main_table(metrics: dict[str, Any], variants: list[str], dataset: str) -> tuple[list[str], list[list[str]]]:
    """The paper's table layout: rows "All genres" and each genre (PhantomDance: one row), AJE and FID
    per variant, and the paper's numbers beside ours where the data set is the paper's."""
    paper = PAPER.get(dataset)
    header = ["genre"]
    for v in variants:
        header += [f"{VARIANT_NAMES[v]} AJE (rad)", f"{VARIANT_NAMES[v]} FID (rad²)"]
        if metrics.get("paper_selection", {}).get(v):
            header.append(f"{VARIANT_NAMES[v]} AJE, paper's selection (optimistic)")
        if paper:
            header += [f"{VARIANT_NAMES[v]} paper AJE", f"{VARIANT_NAMES[v]} paper FID (%)"]
    genres = [] if dataset == "phantomdance" else sorted({g for v in variants for g in metrics[v]["genres"]})
    rows = []
    for row in ["All genres", *genres]:
        label = "PhantomDance" if dataset == "phantomdance" else (row if row == "All genres" else f"m{row}")
        cells = [label]
        for v in variants:
            scores = metrics[v]["all"] if row == "All genres" else metrics[v]["genres"][row]
            cells += [_pm(scores["aje"]), _pm(scores["fid"])]
            if metrics.get("paper_selection", {}).get(v):
                cells.append(_pm(metrics["paper_selection"][v]) if row == "All genres" else "—")
            if paper:
                published = paper[v].get(row)
                cells += [f"{a[0]:.2f} ± {a[1]:.2f}" for a in published] if published else ["—", "—"]
        rows.append(cells)
    return header, rows


def _methods_table(metrics: dict[str, Any], variants: list[str]) -> tuple[list[str], list[list[str]]]:
    header = ["method", *(METRIC_NAMES[m] for m in SUMMARY_METRICS)]
    sources = []
    for v in variants:
        smoothing = (metrics.get("smoothing_s") or {}).get(v)
        setting = [metrics["generation"][v]] if v == "transformer" else []
        if smoothing:
            setting.append(f"smoothed σ {smoothing:g} s")
        sources.append((VARIANT_NAMES[v] + (f" ({', '.join(setting)})" if setting else ""), metrics[v]))
        for key in (k for k in metrics if k.startswith(v + "_")):
            setting = key.removeprefix(v + "_")
            if smoothing and setting != "unsmoothed":
                setting += f", smoothed σ {smoothing:g} s"
            sources.append((f"{VARIANT_NAMES[v]} ({setting}, same checkpoints)", metrics[key]))
    sources += [(METHOD_NAMES[b], metrics["baselines"][b]) for b in BASELINES]
    sources.append((METHOD_NAMES["ground_truth"] + " (reference)", metrics["ground_truth"]))
    return header, [[name, *(_pm(m["all"][k]) for k in SUMMARY_METRICS)] for name, m in sources]


def _standing(metrics: dict[str, Any], variants: list[str]) -> tuple[tuple, list[str]]:
    """The table of each variant against the best baseline per metric, and the plain sentences."""
    header = ["metric", "better is"]
    for v in variants:
        header += [VARIANT_NAMES[v], "best baseline", f"{VARIANT_NAMES[v]} vs it"]
    rows, sentences = [], []
    for metric in SUMMARY_METRICS:
        direction = {"lower": "lower", "higher": "higher", "truth": "nearer ground truth"}[DIRECTION.get(metric, "lower")]
        row = [METRIC_NAMES[metric], direction]
        for v in variants:
            stand = metrics["vs_best_baseline"][v].get(metric)
            if stand is None:
                row += ["n/a"] * 3
                continue
            verdict = "better" if stand["better"] else "**worse**"
            if stand["relative"] is None:
                verdict += " (the baseline is 0)"
            elif abs(stand["relative"]) >= 1:  # a factor reads better than thousands of per cent
                factor = 1 + stand["relative"] if DIRECTION.get(metric) == "higher" else 1 - stand["relative"]
                verdict += f": {_fmt(factor)}× the baseline" + (" (gap to ground truth)" if DIRECTION.get(metric) == "truth" else "")
            elif stand["value"] != stand["baseline_value"]:
                verdict += f" by {100 * abs(stand['relative']):.0f} %"
            row += [_fmt(stand["value"]), f"{METHOD_NAMES[stand['baseline']]}: {_fmt(stand['baseline_value'])}", verdict]
        rows.append(row)
    for v in variants:
        standings = metrics["vs_best_baseline"][v]
        wins = [METRIC_NAMES[m] for m, s in standings.items() if len(s["beats"]) == len(BASELINES)]
        losses = [f"{METRIC_NAMES[m]} to {', '.join(METHOD_NAMES[b] for b in BASELINES if b not in s['beats'])}"
                  for m, s in standings.items() if len(s["beats"]) < len(BASELINES)]
        sentences.append(f"**{VARIANT_NAMES[v]}** beats all three baselines on: {', '.join(wins) or 'no metric'}.")
        sentences.append(f"**{VARIANT_NAMES[v]}** does not beat every baseline on: {'; '.join(losses) or 'none'}.")
    return (header, rows), sentences


# --- Figures and video ----------------------------------------------------------------------------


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
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(out)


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
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return Path(out)


def find_audio(audio_dir: str | Path, track: str) -> Path:
    """The music file of a track (`<track>.wav`, or another extension librosa reads)."""
    audio_dir = Path(audio_dir)
    for ext in (".wav", ".flac", ".ogg", ".mp3"):
        if (audio_dir / f"{track}{ext}").is_file():
            return audio_dir / f"{track}{ext}"
    raise FileNotFoundError(f"{audio_dir}: no music file for track {track} ({track}.wav or similar)")


def plot_beats(true: np.ndarray, predicted: dict[str, np.ndarray], music_beats: np.ndarray, fps: float,
               track: str, seconds: float, sigma: float, out: str | Path) -> Path:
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
        window = q[start:start + n]
        speed = arm_speed(window, sigma) * fps                                # rad/s
        t = (start + np.arange(len(speed)) + 1) / fps
        line, = ax.plot(t, speed, lw=1.6 if name == "true" else 1.1, color="black" if name == "true" else None,
                        label=name, zorder=3 if name == "true" else 2)
        beats = motion_beats(window, sigma) - 1
        ax.plot(t[beats], speed[beats], "o", ms=3.5, color=line.get_color(), zorder=4)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean joint speed (rad/s)")
    ax.set_title(f"{track}: the arm's speed against the music's beats (grey lines); dots: motion beats")
    ax.legend(fontsize=8, ncol=len(predicted) + 1)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return Path(out)


# --- The whole report -----------------------------------------------------------------------------


def _read_angles(path: Path, track: str) -> np.ndarray:
    table = read_table(path, "angles")
    return table.loc[table["track"] == track].sort_values("frame")[list(ANGLE_COLUMNS)].to_numpy(np.float64)


def write_report(evals_dir: str | Path, models_dir: str | Path, pairs_path: str | Path, audio_dir: str | Path,
                 out_dir: str | Path, dataset: str, protocol: str, folds: list[int],
                 config: ReportConfig = ReportConfig(), robot_config=None, progress: bool = True) -> dict[str, Any]:
    """Aggregate the fold results and write metrics.json, index.md, index.html and media/ (see module)."""
    evals_dir, models_dir, out_dir = Path(evals_dir), Path(models_dir), Path(out_dir)
    check_output_folder(out_dir, "the report folder", {"the evaluations": evals_dir, "the models": models_dir,
                                                       "the pairs table": pairs_path, "the music": audio_dir})
    results = load_evaluations(evals_dir, folds)
    variants = list(results)
    metrics = aggregate(results, config, load_paper_selection(models_dir, folds, tuple(results)))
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
    predicted = {VARIANT_NAMES[v]: _read_angles(evals_dir / f"{v}-{folds[0]}.parquet", track)
                 for v in variants if track in {t["track"] for t in results[v][0]["tracks"]}}
    angles_png = plot_angles(true, predicted, fps, track, media / f"angles_{track}.png")
    music_beats = np.flatnonzero(pairs.loc[pairs["track"] == track].sort_values("frame")["beat"].to_numpy() > 0.5)
    beat_smoothing = float(first.get("config", {}).get("beat_smoothing", EvalConfig().beat_smoothing))
    beats_png = plot_beats(true, predicted, music_beats, fps, track, config.video_seconds, beat_smoothing,
                           media / f"beats_{track}.png")
    curves_png = plot_learning_curves(models_dir, media / "learning_curves.png")
    video = write_video([_read_angles(evals_dir / f"{config.video_variant}-{folds[0]}.parquet", track), true], fps,
                        find_audio(audio_dir, track), media / f"dance_{config.video_variant}_{track}.mp4",
                        config.video_fps, config.video_seconds, robot_config or RobotConfig(), progress=progress)

    blocks = _blocks(metrics, variants, dataset, protocol, folds, first, track, config, out_dir,
                     angles_png, beats_png, curves_png, video, models_dir, results[variants[0]])
    title = f"mdlt report: {dataset}"
    with atomic_path(out_dir / "metrics.json") as tmp:
        tmp.write_text(json.dumps(metrics, indent=1) + "\n")
    with atomic_path(out_dir / "index.md") as tmp:
        tmp.write_text(_to_markdown([("h", 1, title), *blocks]))
    with atomic_path(out_dir / "index.html") as tmp:
        tmp.write_text(_to_html([("h", 1, title), *blocks], title))
    return metrics


def _blocks(metrics, variants, dataset, protocol, folds, first, track, config, out_dir, angles_png, beats_png,
            curves_png, video, models_dir, fold_results) -> list[tuple]:
    def rel(path: Path) -> str:  # media links relative to the page, so the folder moves as a whole
        return Path(path).relative_to(out_dir).as_posix()

    blocks: list[tuple] = []
    if dataset == "synthetic":
        blocks.append(("p", "**The data set is synthetic** (SPEC §2.3): generated music and a generated dance "
                            "whose arm follows the beat and loudness by construction. These numbers show that the "
                            "pipeline learns a learnable mapping; they say nothing about human dance."))
    n_tracks = len(first["tracks"])
    settings = first.get("config", {})
    blocks.append(("p", f"Data set `{dataset}`, protocol `{protocol}`, {len(folds)} fold(s) (indices "
                        f"{', '.join(map(str, folds))}), {n_tracks} test track(s) in the first. Every figure is "
                        "the mean ± sample std across folds of the per-fold value (std n/a for one fold); a fold's "
                        "value is the mean over its test tracks (FID_k, Div_k: over their "
                        f"{_fmt(settings.get('clip_seconds'), 2)}-s clips). Each fold's best.pt was chosen on its "
                        "selection pieces, taken from the training side; the test pieces chose nothing and were "
                        "scored once. The column \"paper's selection\" is the paper's own rule, the lowest test "
                        "AJE over training: optimistic by construction, never the headline."))
    blocks.append(("ul", [f"fold {r.get('fold')}: selection {', '.join(r.get('select_tracks') or []) or 'none'} "
                          f"(best.pt: {r.get('selection', 'unknown')}); test {', '.join(t['track'] for t in r['tracks'])}"
                          for r in fold_results]))
    blocks.append(("h", 2, "The AJE bar"))
    blocks.append(("ul", bar_lines(metrics)))
    blocks.append(("h", 2, "Results in the paper's layout"))
    blocks.append(("table", *_main_table(metrics, variants, dataset)))
    if dataset in PAPER:
        blocks.append(("p", "The paper's columns are its published Table "
                            f"{'1' if dataset == 'aistpp' else '2'}; it reports FID in %, we report FID in rad² "
                            "(SPEC §6), so only the AJE columns compare directly. Its genre rows come from the "
                            "per-genre protocol, its All-genres row from the all-genres one."))
    else:
        blocks.append(("p", "The paper's published numbers are not shown: they are for AIST++ and PhantomDance, "
                            f"not for `{dataset}`."))
    blocks.append(("h", 2, "All metrics, models and baselines (all genres)"))
    blocks.append(("table", *_methods_table(metrics, variants)))
    blocks.append(("h", 2, "Where the models stand against the baselines"))
    table, sentences = _standing(metrics, variants)
    blocks.append(("table", *table))
    blocks.append(("ul", sentences))
    blocks.append(("p", "The still mean pose scores 0 on the feasibility metrics (it never moves), so it is the "
                        "best baseline there by construction; compare those with the ground truth's row, the "
                        "dance the robot is meant to perform."))
    blocks.append(("h", 2, "Learning curves"))
    blocks.append(("p", "`select/*`: the selection pieces, which choose best.pt; `test/aje`: the test pieces, "
                        "logged for the paper's selection figure only."))
    if curves_png is not None:
        blocks.append(("img", rel(curves_png), "learning curves from dvclive"))
    else:
        blocks.append(("p", f"No dvclive files were found under `{models_dir}` (`*/live/plots/metrics/`)."))
    blocks.append(("h", 2, f"Predicted vs true angles: {track}"))
    blocks.append(("img", rel(angles_png), f"predicted vs true joint angles of {track}"))
    blocks.append(("h", 2, f"On the beat? {track}"))
    blocks.append(("p", "The arm's mean joint speed, smoothed as the beat alignment score smooths it: a dance on "
                        "the beat slows to a turn (a dot, a motion beat) at each grey line (a music beat)."))
    blocks.append(("img", rel(beats_png), f"arm speed against the music's beats, {track}"))
    blocks.append(("h", 2, "The UR3 dancing"))
    blocks.append(("p", f"Left: {VARIANT_NAMES[config.video_variant]}'s generated dance on {track} (fold {folds[0]}, "
                        f"held out, before the safety filter); right: the true dance. The first "
                        f"{config.video_seconds:g} s, rendered headless in MuJoCo with the music."))
    blocks.append(("video", rel(video), f"UR3 video ({rel(video)})"))
    blocks.append(("h", 2, "Metrics"))
    blocks.append(("ul", [
        "AJE: RMS over frames and joints of the wrapped angle difference, radians (the paper's).",
        "FID: Fréchet distance of Gaussians fitted to a piece's generated and true 4-d pose frames, rad², "
        "averaged over pieces (the paper's).",
        "FID_k, Div_k: Fréchet distance and mean pairwise distance of clip-level kinetic features (per joint "
        "mean squared angular velocity and acceleration, mean end-effector speed from UR3 kinematics), "
        "z-scored by the true clips.",
        "BAS: for each music beat, exp(−d²/18) with d the frames to the nearest motion beat (minimum of the "
        "smoothed angular speed), averaged.",
        "Feasibility: share of frames over the UR3 velocity and acceleration limits, mean absolute jerk, and "
        "the RMS tracking error of the simulated UR3's position actuators playing the trajectory.",
        "Baselines: the training mean pose (circular mean per joint); a random training dance (seeded); "
        f"nearest-neighbour retrieval of training poses by the audio of each window of "
        f"{settings.get('nn_window', 'n/a')} frames (same normaliser).",
    ]))
    return blocks


def report_from_params(params: dict[str, Any], evals_dir: str | Path, models_dir: str | Path, pairs_path: str | Path,
                       audio_dir: str | Path, out_dir: str | Path) -> dict[str, Any]:
    """`write_report` with the data set, protocol, folds and settings of `params` (the stage and `mdlt report`)."""
    return write_report(evals_dir, models_dir, pairs_path, audio_dir, out_dir, params["dataset"], params["protocol"],
                        list(section(params, "train")["folds"]), ReportConfig.from_params(params.get("report") or {}),
                        RobotConfig.from_params(params))
