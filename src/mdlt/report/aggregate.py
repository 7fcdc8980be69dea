"""The fold results aggregated: mean ± sample std across folds per variant, baseline, metric and genre,
how each variant stands against the best baseline, and the paper's published numbers to set beside them."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mdlt.baselines import BASELINES
from mdlt.dance_range import KINDS
from mdlt.evaluate import SUMMARY_METRICS

VARIANTS = ("transformer", "mamba")
VARIANT_NAMES = {"transformer": "MDLT-T", "mamba": "MDLT-M"}
# The baselines a variant stands against: SPEC's three, and the random dance eased as the models are
# (where the evaluation eased them).
STANDING_BASELINES = (*BASELINES, "random_dance_eased")
METHOD_NAMES = {**VARIANT_NAMES, "mean_pose": "mean pose", "random_dance": "random dance",
                "random_dance_eased": "random dance, eased into the beats", "nearest_neighbour": "nearest neighbour (audio)",
                "ground_truth": "ground truth"}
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


def load_dance_ranges(folder: str | Path, folds: list[int], variants: tuple[str, ...] = VARIANTS) -> dict[str, list[dict]]:
    """The dance_range results `<variant>-<fold>.json` per variant, in fold order; FileNotFoundError
    names a missing one."""
    results: dict[str, list[dict]] = {}
    for variant in variants:
        results[variant] = []
        for fold in folds:
            path = Path(folder) / f"{variant}-{fold}.json"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: no dance range of {variant} fold {fold} (run its dance_range stage)")
            try:
                result = json.loads(path.read_text())
                rows = [(r["music"], r["kind"], list(r["range"]), list(r["swing"])) for r in result["rows"]]
            except (json.JSONDecodeError, KeyError, TypeError) as err:
                raise ValueError(f"{path}: not a dance_range result ({err})") from err
            if result.get("variant") != variant or not rows:
                raise ValueError(f"{path}: expected the {variant} figures, got {result.get('variant')} with {len(rows)} rows")
            results[variant].append(result)
    return results


def aggregate_dance_ranges(results: dict[str, list[dict]]) -> dict[str, list[dict[str, Any]]]:
    """Per variant, a row per clip of other music (its figures' mean over folds; the largest share and
    change of the filter in any fold) and one each for the test pieces and their true dances (the mean over a fold's
    pieces, then over folds)."""
    out: dict[str, list[dict[str, Any]]] = {}
    for variant, fold_results in results.items():
        groups: dict[tuple[str, str], dict[int, list[dict]]] = {}
        for f, result in enumerate(fold_results):
            for row in result["rows"]:
                key = (row["kind"], row["music"] if row["kind"] == "other music" else f"{row['kind']}s")
                groups.setdefault(key, {}).setdefault(f, []).append(row)
        rows = []
        for (kind, music), per_fold in sorted(groups.items(), key=lambda item: KINDS.index(item[0][0])):
            folds = list(per_fold.values())  # the sort is stable: the clips stay in their order
            row: dict[str, Any] = {"music": music, "kind": kind, "folds": len(folds)}
            for key in ("range", "swing"):
                row[key] = np.mean([np.mean([r[key] for r in f], axis=0) for f in folds], axis=0).tolist()
            if "filter_share" in folds[0][0]:
                row["filter_share"] = float(np.mean([np.mean([r["filter_share"] for r in f]) for f in folds]))
                row["filter_share_max"] = float(max(r["filter_share"] for f in folds for r in f))
                row["filter_max_deg"] = float(max(r["filter_max_deg"] for f in folds for r in f))
            rows.append(row)
        out[variant] = rows
    return out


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


def _per_variant(setting: Any, variant: str) -> Any:
    """A result's setting for its variant: one value, or a mapping by variant (`smoothing_s`)."""
    return setting[variant] if isinstance(setting, dict) else setting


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
    out["smoothing_s"] = {v: _per_variant(rs[0].get("config", {}).get("smoothing_s", 0.0), v)
                          for v, rs in results.items()}
    out["dynamics_fraction"] = {v: rs[0].get("config", {}).get("dynamics_fraction", 0.0) for v, rs in results.items()}
    out["beat_easing"] = {v: rs[0].get("config", {}).get("beat_easing", 0.0) for v, rs in results.items()}
    out["widening_floor"] = {v: (rs[0].get("config", {}).get("widening") or {}).get("floor", 0.0) for v, rs in results.items()}
    for v, rs in results.items():  # the same checkpoints generated another way (an inference setting)
        for method in sorted(m for m in rs[0]["methods"] if m.startswith("model_")):
            if all(method in r["methods"] for r in rs):
                out[f"{v}_{method.removeprefix('model_')}"] = _aggregate_method(rs, method)
    out["paper_selection"] = {v: _mean_std(f) for v, f in (paper_selection or {}).items()}
    out["baselines"] = {b: _aggregate_method(folds, b) for b in STANDING_BASELINES
                        if all(b in r["methods"] for r in folds)}
    out["ground_truth"] = _aggregate_method(folds, "ground_truth")
    truth = {m: out["ground_truth"]["all"][m]["mean"] for m in SUMMARY_METRICS}
    out["vs_best_baseline"], out["aje_bar"] = {}, {}
    for variant in results:
        stand = {}
        for metric in SUMMARY_METRICS:
            value = out[variant]["all"][metric]["mean"]
            scored = {b: m["all"][metric]["mean"] for b, m in out["baselines"].items()}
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
