"""The fold results aggregated (SPEC §6): a row per (fold, seed, track, method, layer) (`pieces_table`),
then per layer, method and metric the mean over pieces, the sample std across folds × seeds and a
bootstrap 95 % interval over pieces; the models' differences to the baselines with their intervals; the
paper's published numbers to set beside them."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mdlt.dance_range import KINDS
from mdlt.evaluate import LAYERS, RESULT_VERSION, TRACK_METRICS

VARIANTS = ("transformer", "mamba")
VARIANT_NAMES = {"transformer": "MDLT-T", "mamba": "MDLT-M"}
BASELINES = ("mean_pose", "random_dance", "nearest_neighbour", "second_dancer")  # what the models stand against
METHOD_NAMES = {
    **VARIANT_NAMES,
    "transformer_sliding": "MDLT-T (sliding)",
    "mean_pose": "mean pose",
    "random_dance": "random dance",
    "nearest_neighbour": "nearest neighbour (audio)",
    "second_dancer": "second dancer",
    "ground_truth": "ground truth",
}
METRIC_NAMES = {
    "aje": "AJE (rad)",
    "fid": "FID (rad²)",
    "fid_k": "FID_k",
    "div_k": "Div_k",
    "bas_music": "BAS (music)",
    "bas_motion": "BAS (motion)",
    "beat_lock": "beat lock",
    "range": "range",
    "over_velocity": "over vel. limit",
    "over_acceleration": "over acc. limit",
    "jerk": "jerk (rad/s³)",
    "tracking_rms": "tracking RMS (rad)",
}
# Which way is better: lower, higher, or nearer the ground truth's value.
DIRECTION = {"bas_music": "higher", "bas_motion": "higher", "beat_lock": "higher", "div_k": "truth", "range": "truth"}
HEADLINE = ("aje", "fid_k", "bas_music", "beat_lock")  # headline.json: these of the two models, in both layers
# The paper's published numbers (mean, std): Table 1 (AIST++; FID as published, in %) and Table 2
# (PhantomDance). Shown only when the data set is the paper's.
PAPER = {
    "aistpp": {
        "transformer": {
            "All genres": ((0.58, 0.10), (1.32, 0.64)),
            "BR": ((0.57, 0.13), (0.46, 0.25)),
            "HO": ((0.25, 0.03), (0.06, 0.04)),
            "JB": ((0.57, 0.16), (0.79, 0.75)),
            "JS": ((0.35, 0.13), (0.38, 0.36)),
            "KR": ((0.58, 0.27), (0.76, 0.59)),
            "LH": ((0.30, 0.04), (0.10, 0.05)),
            "LO": ((0.45, 0.18), (0.74, 0.92)),
            "MH": ((0.33, 0.10), (0.11, 0.06)),
            "PO": ((0.23, 0.06), (0.16, 0.11)),
            "WA": ((0.62, 0.28), (0.75, 0.96)),
        },
        "mamba": {
            "All genres": ((0.57, 0.06), (0.96, 0.31)),
            "BR": ((0.53, 0.04), (0.40, 0.18)),
            "HO": ((0.25, 0.04), (0.13, 0.08)),
            "JB": ((0.57, 0.15), (0.61, 0.50)),
            "JS": ((0.34, 0.08), (0.22, 0.19)),
            "KR": ((0.61, 0.19), (0.91, 1.05)),
            "LH": ((0.29, 0.05), (0.06, 0.01)),
            "LO": ((0.47, 0.14), (0.51, 0.65)),
            "MH": ((0.33, 0.05), (0.12, 0.05)),
            "PO": ((0.29, 0.10), (0.24, 0.25)),
            "WA": ((0.63, 0.25), (1.03, 1.68)),
        },
    },
    "phantomdance": {
        "transformer": {"All genres": ((0.87, 0.02), (0.39, 0.02))},
        "mamba": {"All genres": ((0.73, 0.01), (0.82, 0.01))},
    },
}


@dataclass(frozen=True)
class ReportConfig:
    """Report settings; defaults match params.yaml `report:`."""

    aje_bar: float = 0.20  # AJE a variant must beat the mean-pose baseline by (relative)
    bootstrap: int = 1000  # resamples of the pieces behind each 95 % interval
    bootstrap_seed: int = 0  # seeds them: the same results, the same intervals
    video_variant: str = "transformer"  # whose generated dance the video shows (first fold, first track)
    video_seconds: float = 10.0  # video length from the track's start (the whole track if shorter)
    video_fps: int = 30  # video frame rate (the dance is subsampled to it)

    def __post_init__(self) -> None:
        if self.video_variant not in VARIANTS:
            raise ValueError(f"report.video_variant must be one of {', '.join(VARIANTS)}, got {self.video_variant!r}")
        if self.video_seconds <= 0 or self.video_fps <= 0 or not 0 <= self.aje_bar < 1 or self.bootstrap < 100:
            raise ValueError(
                f"report: need video_seconds > 0, video_fps > 0, 0 <= aje_bar < 1 and bootstrap >= 100; got {self}"
            )


def run_name(variant: str, fold: int, seed: int) -> str:
    """A training run's name, as dvc.yaml's stages name their files: `<variant>-<fold>-s<seed>`."""
    return f"{variant}-{fold}-s{seed}"


def load_evaluations(
    evals_dir: str | Path, folds: list[int], seeds: list[int], variants: tuple[str, ...] = VARIANTS
) -> dict[str, list[dict]]:
    """The evaluate results `<run>.json` per variant, in fold then seed order; FileNotFoundError names
    a missing one (a partial report would look complete)."""
    evals_dir = Path(evals_dir)
    results: dict[str, list[dict]] = {}
    for variant in variants:
        results[variant] = []
        for fold, seed in itertools.product(folds, seeds):
            path = evals_dir / f"{run_name(variant, fold, seed)}.json"
            if not path.is_file():
                raise FileNotFoundError(
                    f"{path}: no evaluation of {variant} fold {fold} seed {seed} (run its evaluate stage)"
                )
            try:
                result = json.loads(path.read_text())
                rows = result["rows"]
            except (json.JSONDecodeError, KeyError, TypeError) as err:
                raise ValueError(f"{path}: not an evaluate result ({err})") from err
            if result.get("version") != RESULT_VERSION or not rows:
                raise ValueError(
                    f"{path}: an evaluate result of version {result.get('version')} with {len(rows)} "
                    f"rows, expected version {RESULT_VERSION} (re-run its evaluate stage)"
                )
            if result.get("variant") != variant or result.get("seed", seed) != seed:
                raise ValueError(
                    f"{path}: holds a {result.get('variant')} evaluation of seed {result.get('seed')}, "
                    f"expected {variant} seed {seed}"
                )
            results[variant].append(result)
    return results


def load_dance_ranges(
    folder: str | Path, folds: list[int], seeds: list[int], variants: tuple[str, ...] = VARIANTS
) -> dict[str, list[dict]]:
    """The dance_range results `<run>.json` per variant, in fold then seed order; FileNotFoundError
    names a missing one."""
    results: dict[str, list[dict]] = {}
    for variant in variants:
        results[variant] = []
        for fold, seed in itertools.product(folds, seeds):
            path = Path(folder) / f"{run_name(variant, fold, seed)}.json"
            if not path.is_file():
                raise FileNotFoundError(
                    f"{path}: no dance range of {variant} fold {fold} seed {seed} (run its dance_range stage)"
                )
            try:
                result = json.loads(path.read_text())
                rows = [(r["music"], r["kind"], list(r["range"]), list(r["swing"])) for r in result["rows"]]
            except (json.JSONDecodeError, KeyError, TypeError) as err:
                raise ValueError(f"{path}: not a dance_range result ({err})") from err
            if result.get("variant") != variant or not rows:
                raise ValueError(
                    f"{path}: expected the {variant} figures, got {result.get('variant')} with {len(rows)} rows"
                )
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


def load_paper_selection(
    models_dir: str | Path, folds: list[int], seeds: list[int], variants: tuple[str, ...] = VARIANTS
) -> dict[str, list]:
    """Per variant, the paper's selection figure of each run (`<run>/summary.json`: the lowest test
    AJE over training, the model's own output); None for a run without one."""
    figures: dict[str, list] = {}
    for variant in variants:
        figures[variant] = []
        for fold, seed in itertools.product(folds, seeds):
            path = Path(models_dir) / run_name(variant, fold, seed) / "summary.json"
            try:
                figures[variant].append(json.loads(path.read_text()).get("paper_aje"))
            except (OSError, json.JSONDecodeError, AttributeError):
                figures[variant].append(None)
    return figures


def pieces_table(results: dict[str, list[dict]]) -> pd.DataFrame:
    """A row per (fold, seed, track, method, layer) with every metric: the models under their variant's
    name (MDLT-T's other modes as `transformer_<mode>`), the baselines once per fold (each variant's
    evaluation scores the same baselines on the same pieces: the first is kept)."""
    frames, seen = [], set()
    for variant, variant_results in results.items():
        for r in variant_results:
            frame = pd.DataFrame(r["rows"])
            model = frame["method"].str.startswith("model")
            frame.loc[model, "method"] = frame.loc[model, "method"].str.replace("model", variant, n=1)
            fold = r.get("fold_index", r.get("fold"))
            baseline = ~model & frame["method"].map(lambda m, fold=fold, seen=seen: (fold, m) in seen)
            seen |= {(fold, m) for m in frame.loc[~model, "method"]}
            frame = frame[~baseline].copy()
            frame.insert(0, "seed", int(r.get("seed") or 0))
            frame.insert(0, "fold", fold)
            frames.append(frame)
    table = pd.concat(frames, ignore_index=True)
    for metric in TRACK_METRICS:
        table[metric] = table[metric].astype(np.float64)  # JSON nulls (undefined) as NaN
    return table


def _per_piece(frame: pd.DataFrame, metric: str) -> pd.Series:
    """The metric per piece (fold, track), averaged over seeds; undefined pieces left out."""
    return frame.groupby(["fold", "track"])[metric].mean().dropna()


def _bootstrap(values: np.ndarray, config: ReportConfig) -> list[float] | None:
    """The 95 % percentile interval of the mean of `values` over `config.bootstrap` resamples (seeded)."""
    if len(values) < 2:
        return None
    rng = np.random.default_rng(config.bootstrap_seed)
    means = values[rng.integers(0, len(values), (config.bootstrap, len(values)))].mean(axis=1)
    return [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]


def method_stats(frame: pd.DataFrame, metric: str, config: ReportConfig) -> dict[str, Any]:
    """{mean, std, ci95, n} of one method's metric in one layer: the mean over pieces, the sample std of
    the per-(fold, seed) means (None for one), the bootstrap interval over pieces, the number of pieces."""
    pieces = _per_piece(frame, metric).to_numpy()
    if not len(pieces):
        return {"mean": None, "std": None, "ci95": None, "n": 0}
    runs = frame.groupby(["fold", "seed"])[metric].mean().dropna()
    return {
        "mean": float(pieces.mean()),
        "std": float(runs.std(ddof=1)) if len(runs) > 1 else None,
        "ci95": _bootstrap(pieces, config),
        "n": int(len(pieces)),
    }


def difference_stats(frame: pd.DataFrame, other: pd.DataFrame, metric: str, config: ReportConfig) -> dict[str, Any]:
    """The mean over pieces of (method − other) on `metric`, paired by piece, with its bootstrap interval
    and whether the interval excludes 0."""
    both = pd.concat([_per_piece(frame, metric), _per_piece(other, metric)], axis=1, join="inner").dropna()
    gaps = (both.iloc[:, 0] - both.iloc[:, 1]).to_numpy()
    if not len(gaps):
        return {"mean": None, "ci95": None, "n": 0, "significant": False}
    ci = _bootstrap(gaps, config)
    return {
        "mean": float(gaps.mean()),
        "ci95": ci,
        "n": int(len(gaps)),
        "significant": bool(ci is not None and (ci[0] > 0 or ci[1] < 0)),
    }


def aggregate(
    results: dict[str, list[dict]],
    config: ReportConfig = ReportConfig(),
    paper_selection: dict[str, list] | None = None,
) -> tuple[dict[str, Any], pd.DataFrame]:
    """metrics.json's contents and the pieces table (module docstring): `own` and `deployed`, each
    method's metrics; `differences` of each model to each baseline per layer; `genres` (own layer, the
    paper's table); each deployment step's share of changed frames per method; `floor_aje` (the second
    dancer's AJE / √2); the paper's selection figure; the AJE bar (own layer)."""
    table = pieces_table(results)
    methods = sorted(dict.fromkeys(table["method"]), key=lambda m: not m.startswith(tuple(results)))  # models first
    out: dict[str, Any] = {}
    for layer in LAYERS:
        rows = table[table["layer"] == layer]
        by_method = {m: rows[rows["method"] == m] for m in methods}
        out[layer] = {m: {k: method_stats(f, k, config) for k in TRACK_METRICS} for m, f in by_method.items()}
        out.setdefault("differences", {})[layer] = {
            v: {
                b: {k: difference_stats(by_method[v], by_method[b], k, config) for k in TRACK_METRICS}
                for b in BASELINES
                if b in by_method
            }
            for v in results
            if v in by_method
        }
    own = table[table["layer"] == "own"]
    out["genres"] = {
        v: {
            g: {k: method_stats(f, k, config) for k in ("aje", "fid")}
            for g, f in own[own["method"] == v].groupby("genre")
        }
        for v in results
    }
    out["changed"] = {}
    for variant, variant_results in results.items():
        for r in variant_results:
            for method, shares in r.get("changed", {}).items():
                name = method.replace("model", variant, 1) if method.startswith("model") else method
                out["changed"].setdefault(name, []).append(shares)
    out["changed"] = {
        m: {step: float(np.mean([s[step] for s in shares])) for step in shares[0]}
        for m, shares in out["changed"].items()
    }
    second = out["own"].get("second_dancer", {}).get("aje", {}).get("mean")
    out["floor_aje"] = None if second is None else second / math.sqrt(2)
    out["generation"] = {v: rs[0].get("generation") for v, rs in results.items()}
    out["deploy"] = next(iter(results.values()))[0].get("deploy", {})
    out["paper_selection"] = {v: _mean_std(f) for v, f in (paper_selection or {}).items()}
    out["seeds"] = sorted({int(s) for s in table["seed"]})
    out["aje_bar"] = {}
    for variant in results:
        aje = out["own"][variant]["aje"]["mean"]
        mean_pose, random = (out["own"][b]["aje"]["mean"] for b in ("mean_pose", "random_dance"))
        vs_mean = None if aje is None or not mean_pose else aje / mean_pose - 1
        vs_random = None if aje is None or not random else aje / random - 1
        out["aje_bar"][variant] = {
            "vs_mean_pose": vs_mean,
            "vs_random_dance": vs_random,
            "bar": -config.aje_bar,
            "met": bool(vs_mean is not None and vs_random is not None and vs_mean <= -config.aje_bar and vs_random < 0),
        }
    return out, table


def headline(metrics: dict[str, Any]) -> dict[str, Any]:
    """The few numbers `dvc exp show` shows (headline.json): HEADLINE of the two models in both layers,
    the AJE of the mean pose, the random dance and the second dancer (own layer), and floor_aje."""
    out: dict[str, Any] = {}
    for layer in LAYERS:
        out[layer] = {v: {k: metrics[layer][v][k]["mean"] for k in HEADLINE} for v in VARIANTS if v in metrics[layer]}
    out["own"].update(
        {
            b: {"aje": metrics["own"][b]["aje"]["mean"]}
            for b in ("mean_pose", "random_dance", "second_dancer")
            if b in metrics["own"]
        }
    )
    out["floor_aje"] = metrics.get("floor_aje")
    return out


def _mean_std(values: list[float | None]) -> dict[str, float | None]:
    """Mean and sample std (ddof 1) across folds of the defined values; std None for one fold."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return {"mean": None, "std": None, "n": 0}
    std = float(np.std(finite, ddof=1)) if len(finite) > 1 else None
    return {"mean": float(np.mean(finite)), "std": std, "n": len(finite)}
