"""The report stage (SPEC §6) on a small fixed set of fold results: tables, metrics.json, HTML, video."""

from __future__ import annotations

import json
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import soundfile as sf

from mdlt.data.schema import ANGLE_COLUMNS, FEATURE_COLUMNS, write_table
from mdlt.evaluate import METHODS, SUMMARY_METRICS
from mdlt.report import ReportConfig, aggregate, write_report
from mdlt.robot import RenderConfig, RobotConfig

FPS = 60
TRACK_FRAMES = {"mBR1": 150, "mHO1": 120}
# AJE per (method, fold); every other summary metric is AJE × its index + 1 (so the numbers differ).
AJE = {"model": {"transformer": (0.2, 0.4), "mamba": (0.3, 0.3)}, "mean_pose": (0.5, 0.5),
       "random_dance": (0.6, 0.4), "nearest_neighbour": (0.45, 0.55), "ground_truth": (0.0, 0.0)}
BAS = {"model": 0.5, "mean_pose": 0.0, "random_dance": 0.3, "nearest_neighbour": 0.6, "ground_truth": 0.9}


def _summary(aje: float, bas: float) -> dict:
    values = {m: aje * (i + 1) for i, m in enumerate(SUMMARY_METRICS)}
    values.update(bas=bas, clips=4)
    return values


def _result(variant: str, fold: int) -> dict:
    methods = {}
    if variant == "transformer":  # the same checkpoint generated the other way: AJE 0.1 higher
        methods["model_sliding"] = {"per_track": {}, "all": _summary(AJE["model"][variant][fold] + 0.1, 0.4),
                                    "genres": {}}
    for method in METHODS:
        aje = AJE[method][variant][fold] if method == "model" else AJE[method][fold]
        summary = _summary(aje, BAS[method])
        methods[method] = {"per_track": {}, "all": summary,
                           "genres": {"BR": _summary(aje - 0.1 * (method != "ground_truth"), BAS[method]),
                                      "HO": summary}}
    # the random dance eased as the models are: the same AJE + 0.05, a BAS above every other baseline's
    eased = _summary(AJE["random_dance"][fold] + 0.05, 0.7)
    methods["random_dance_eased"] = {"per_track": {}, "all": eased, "genres": {"BR": eased, "HO": eased}}
    return {"version": 1, "variant": variant, "step": 100, "fps": FPS, "fold": f"all-{fold}", "fold_index": fold,
            "config": {"clip_seconds": 2.0, "nn_window": 60}, "generation": "crossfade" if variant == "transformer" else None,
            "select_tracks": [f"mBR{fold + 2}", f"mHO{fold + 2}"], "selection": "select",
            "tracks": [{"track": t, "genre": t[1:3], "frames": n} for t, n in TRACK_FRAMES.items()],
            "methods": methods}


def _angles(n: int, scale: float) -> np.ndarray:
    t = np.arange(n) / FPS
    return scale * np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), 0.5 * np.sin(4 * np.pi * t),
                             np.zeros(n)], axis=1)


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("report")
    evals, models, audio = root / "eval", root / "models", root / "audio"
    evals.mkdir()
    audio.mkdir()
    rows = []
    for track, n in TRACK_FRAMES.items():
        table = pd.DataFrame(np.zeros((n, len(FEATURE_COLUMNS)), np.float32), columns=FEATURE_COLUMNS)
        table[list(ANGLE_COLUMNS)] = _angles(n, 1.0).astype(np.float32)
        table.insert(0, "t", np.arange(n) / FPS)
        table.insert(0, "frame", np.arange(n))
        table.insert(0, "genre", track[1:3])
        table.insert(0, "track", track)
        rows.append(table)
        sr = 8000
        sf.write(audio / f"{track}.wav", 0.3 * np.sin(2 * np.pi * 220 * np.arange(sr * n // FPS) / sr), sr)
    pairs = pd.concat(rows, ignore_index=True)
    write_table(pairs, root / "pairs.parquet", "pairs")
    for variant in ("transformer", "mamba"):
        for fold in (0, 1):
            (evals / f"{variant}-{fold}.json").write_text(json.dumps(_result(variant, fold)))
            generated = pairs[["track", "frame", "t"]].copy()
            generated[list(ANGLE_COLUMNS)] = np.concatenate([_angles(n, 0.8) for n in TRACK_FRAMES.values()]).astype(np.float32)
            write_table(generated, evals / f"{variant}-{fold}.parquet", "angles")
            live = models / f"{variant}-{fold}" / "live" / "plots" / "metrics"
            (live / "select").mkdir(parents=True)
            (live / "select" / "aje.tsv").write_text("step\taje\n0\t0.9\n100\t0.5\n")  # dvclive 3 layout
            # the paper's selection figure of the run (lowest test AJE over training): 0.05 below the result
            (live.parents[2] / "summary.json").write_text(json.dumps({"paper_aje": AJE["model"][variant][fold] - 0.05}))
    (evals / "mamba-7.json").write_text("{}")  # a stale result of a fold not configured: ignored
    ranges = root / "dance_range"
    ranges.mkdir()
    for variant, scale in (("transformer", 0.2), ("mamba", 0.4)):
        for fold in (0, 1):
            rows = [{"music": clip, "kind": "other music", "range": [scale + 0.1 * fold + k / 10] * 4,
                     "swing": [0.5] * 4, "filter_share": 0.01 * (fold + k), "filter_max_deg": 1.0 + fold + k}
                    for k, clip in enumerate(("waltz", "pop"))]
            for k, track in enumerate(TRACK_FRAMES):  # two test pieces per fold
                rows.append({"music": track, "kind": "test piece", "range": [0.6 + 0.2 * k] * 4, "swing": [0.4] * 4})
                rows.append({"music": track, "kind": "true dance", "range": [1.0 + fold] * 4, "swing": [1.0] * 4})
            (ranges / f"{variant}-{fold}.json").write_text(json.dumps({"variant": variant, "rows": rows}))
    robot = RobotConfig(render=RenderConfig(width=64, height=64))
    config = ReportConfig(video_seconds=1.5, video_fps=12)
    out = root / "reports"
    metrics = write_report(evals, models, root / "pairs.parquet", audio, out, "synthetic", "aistpp-all", [0, 1],
                           config, robot, progress=False, dance_range_dir=ranges)
    return {"metrics": metrics, "out": out, "evals": evals, "ranges": ranges}


def test_metrics_json_holds_mean_and_std_across_folds(report: dict) -> None:
    metrics = json.loads((report["out"] / "metrics.json").read_text())
    assert metrics == json.loads(json.dumps(report["metrics"]))
    t_aje = metrics["transformer"]["all"]["aje"]
    assert (t_aje["mean"], t_aje["std"], t_aje["folds"]) == pytest.approx((0.3, 0.1 * 2 ** 0.5, 2))  # sample std
    assert metrics["mamba"]["all"]["aje"]["std"] == pytest.approx(0.0)
    assert metrics["transformer"]["genres"]["BR"]["aje"]["mean"] == pytest.approx(0.2)
    assert metrics["baselines"]["random_dance"]["all"]["aje"]["mean"] == pytest.approx(0.5)
    assert metrics["baselines"]["random_dance"]["all"]["fid"]["mean"] == pytest.approx(1.0)  # 2 × AJE
    assert metrics["generation"]["transformer"] == "crossfade"
    assert metrics["transformer_sliding"]["all"]["aje"]["mean"] == pytest.approx(0.4)
    assert metrics["paper_selection"]["transformer"]["mean"] == pytest.approx(0.25)
    assert metrics["paper_selection"]["mamba"]["std"] == pytest.approx(0.0)
    # AJE bar: 0.3 / 0.5 - 1 = -40 % against the mean pose; 0.3 / 0.5 - 1 against the random dance
    bar = metrics["aje_bar"]["transformer"]
    assert (bar["vs_mean_pose"], bar["vs_random_dance"], bar["bar"], bar["met"]) == pytest.approx((-0.4, -0.4, -0.2, True))
    # best baseline on AJE: the nearest neighbour and the random dance tie at 0.5; on BAS it is the eased random
    # dance (0.7), above the nearest neighbour (0.6), which the model (0.5) does not beat either
    assert list(metrics["baselines"]) == ["mean_pose", "random_dance", "nearest_neighbour", "random_dance_eased"]
    assert metrics["baselines"]["random_dance_eased"]["all"]["aje"]["mean"] == pytest.approx(0.55)
    bas = metrics["vs_best_baseline"]["transformer"]["bas"]
    assert bas["baseline"] == "random_dance_eased" and not bas["better"]
    assert bas["relative"] == pytest.approx(0.5 / 0.7 - 1)
    assert sorted(bas["beats"]) == ["mean_pose", "random_dance"]
    assert metrics["vs_best_baseline"]["transformer"]["aje"]["baseline"] != "random_dance_eased"
    div = metrics["vs_best_baseline"]["transformer"]["div_k"]  # nearest the ground truth's 0
    assert div["baseline"] == "mean_pose" and div["better"]


def test_markdown_has_the_paper_layout_and_the_standing(report: dict) -> None:
    text = (report["out"] / "index.md").read_text()
    assert "**The data set is synthetic**" in text
    assert ("| All genres | 0.300 ± 0.141 | 0.600 ± 0.283 | 0.250 ± 0.141 | 0.300 ± 0.000 | 0.600 ± 0.000 "
            "| 0.250 ± 0.000 |") in text
    assert "| mBR | 0.200 ± 0.141 | 0.400 ± 0.283 | — |" in text
    assert "AJE, paper's selection (optimistic)" in text
    assert "| MDLT-T (sliding, same checkpoints) | 0.400 ± 0.141 |" in text
    assert "fold all-0: selection mBR2, mHO2 (best.pt: select); test mBR1, mHO1" in text
    assert "paper AJE" not in text  # the synthetic set is not the paper's
    assert "AJE vs mean pose: −40 % (bar: −20 %)" in text and "**met**" in text
    assert "| random dance | 0.500 ± 0.141 |" in text
    assert "| random dance, eased into the beats | 0.550 ± 0.141 |" in text
    assert "BAS to nearest neighbour (audio), random dance, eased into the beats" in text  # where a baseline wins
    assert "beats all 4 baselines on:" in text
    assert "![learning curves from dvclive](media/learning_curves.png)" in text


def test_html_is_valid_and_offline(report: dict) -> None:
    class Checker(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.stack: list[str] = []
            self.sources: list[str] = []
            self.cells: list[str] = []

        def handle_starttag(self, tag, attrs):
            if tag not in ("meta", "img", "br"):
                self.stack.append(tag)
            self.sources += [v for k, v in attrs if k in ("src", "href")]
            if tag == "script":
                raise AssertionError("the page must not run scripts")

        def handle_endtag(self, tag):
            assert self.stack and self.stack.pop() == tag, f"unbalanced </{tag}>"

        def handle_data(self, data):
            if self.stack and self.stack[-1] == "td":
                self.cells.append(data)

    checker = Checker()
    checker.feed((report["out"] / "index.html").read_text())
    checker.close()
    assert checker.stack == []
    assert "0.300 ± 0.141" in checker.cells
    assert checker.sources and all(not s.startswith(("http:", "https:", "//")) for s in checker.sources)
    for source in checker.sources:
        assert (report["out"] / source).is_file(), source


def test_video_has_the_expected_length_and_sound(report: dict) -> None:
    import imageio_ffmpeg

    (video,) = (report["out"] / "media").glob("*.mp4")
    assert video.name == "dance_transformer_mBR1.mp4"
    reader = imageio_ffmpeg.read_frames(str(video))
    meta = next(reader)
    frames = sum(1 for _ in reader)
    assert frames == 18  # 1.5 s at 12 fps
    assert meta["size"] == (128, 64) and meta["audio_codec"] == "aac"  # generated | true, 64 x 64 each
    assert meta["duration"] == pytest.approx(1.5, abs=0.1)
    reader = imageio_ffmpeg.read_frames(str(video))
    next(reader)
    images = [np.frombuffer(f, np.uint8).reshape(64, 128, 3).astype(int) for f in reader]
    assert max(np.abs(image[:, :64] - image[:, 64:]).mean() for image in images) > 1.0  # two different arms
    assert {p.name for p in (report["out"] / "media").glob("*.png")} == {"angles_mBR1.png", "beats_mBR1.png",
                                                                        "learning_curves.png", "dance_range.png"}


def test_paper_numbers_appear_only_for_the_papers_data_set(report: dict) -> None:
    from mdlt.report import load_evaluations
    from mdlt.report.page import _main_table

    metrics = aggregate(load_evaluations(report["evals"], [0, 1]))
    header, rows = _main_table(metrics, ["transformer", "mamba"], "aistpp")
    assert "MDLT-T paper AJE" in header
    assert rows[0][3:5] == ["0.58 ± 0.10", "1.32 ± 0.64"] and rows[1][0] == "mBR"
    header, rows = _main_table(metrics, ["transformer", "mamba"], "phantomdance")
    assert [r[0] for r in rows] == ["PhantomDance"] and rows[0][3] == "0.87 ± 0.02"


def test_an_evaluation_not_eased_stands_against_the_three_baselines(report: dict) -> None:
    """Without the beat easing (`evaluate.beat_easing` 0) no eased random dance is scored, and the
    models stand against SPEC's three baselines: on BAS the nearest neighbour is then the best."""
    from mdlt.report import load_evaluations
    from mdlt.report.page import _standing

    results = load_evaluations(report["evals"], [0, 1])
    for fold_results in results.values():
        for result in fold_results:
            del result["methods"]["random_dance_eased"]
    metrics = aggregate(results)
    assert list(metrics["baselines"]) == ["mean_pose", "random_dance", "nearest_neighbour"]
    bas = metrics["vs_best_baseline"]["transformer"]["bas"]
    assert bas["baseline"] == "nearest_neighbour" and bas["relative"] == pytest.approx(0.5 / 0.6 - 1)
    sentences = _standing(metrics, ["transformer", "mamba"])[1]
    assert any(s.startswith("**MDLT-T** beats all 3 baselines on:") for s in sentences)


def test_missing_fold_results_are_an_error(report: dict, tmp_path: Path) -> None:
    from mdlt.report import load_evaluations

    with pytest.raises(FileNotFoundError, match="transformer-2.json"):
        load_evaluations(report["evals"], [0, 2])
    with pytest.raises(ValueError, match="not an evaluate result"):
        load_evaluations(report["evals"], [7], variants=("mamba",))


def test_one_fold_reports_no_spread(report: dict, tmp_path: Path) -> None:
    """A single fold has no measurable spread: its std is None in metrics.json and n/a on the page."""
    results = {v: [json.loads((report["evals"] / f"{v}-0.json").read_text())] for v in ("transformer", "mamba")}
    metrics = aggregate(results, ReportConfig(), {"transformer": [0.15], "mamba": [None]})
    assert metrics["transformer"]["all"]["aje"] == {"mean": pytest.approx(0.2), "std": None, "folds": 1}
    assert metrics["paper_selection"]["mamba"] == {"mean": None, "std": None, "folds": 0}
    from mdlt.report.page import _pm
    assert _pm(metrics["transformer"]["all"]["aje"]) == "0.200 ± n/a"


def test_mdlt_report_writes_what_the_stage_writes(report: dict, tmp_path: Path) -> None:
    from mdlt.cli import main

    root = report["out"].parent
    params = tmp_path / "params.yaml"
    params.write_text("dataset: synthetic\nprotocol: aistpp-all\ntrain:\n  folds: [0, 1]\n"
                      "report:\n  video_seconds: 1.5\n  video_fps: 12\n"
                      "robot:\n  render:\n    width: 64\n    height: 64\n")
    out = tmp_path / "reports"
    assert main(["report", "--evals", str(report["evals"]), "--models", str(root / "models"), "--pairs",
                 str(root / "pairs.parquet"), "--audio", str(root / "audio"), "--dance-range", str(report["ranges"]),
                 "--out", str(out), "--params", str(params)]) == 0
    assert json.loads((out / "metrics.json").read_text()) == json.loads((report["out"] / "metrics.json").read_text())
    assert (out / "index.md").read_text() == (report["out"] / "index.md").read_text()


def test_the_methods_table_says_which_rows_are_eased_into_the_beats(report: dict) -> None:
    from mdlt.report.page import _methods_table

    metrics = json.loads((report["out"] / "metrics.json").read_text())
    metrics["beat_easing"] = {"transformer": 0.5, "mamba": 0.5}
    metrics["smoothing_s"] = {"transformer": 0.083, "mamba": 0.083}
    metrics["transformer_not_eased"] = metrics["transformer_unsmoothed"] = metrics["transformer_sliding"]
    names = [row[0] for row in _methods_table(metrics, ["transformer", "mamba"])[1]]
    assert "MDLT-T (crossfade, smoothed σ 0.083 s, eased into the beats (0.5))" in names
    assert "MDLT-T (sliding, smoothed σ 0.083 s, eased into the beats (0.5), same checkpoints)" in names
    assert "MDLT-T (not eased, smoothed σ 0.083 s, same checkpoints)" in names
    assert "MDLT-T (unsmoothed and not eased, same checkpoints)" in names
    # With the widening, each row says which of the three settings it lacks.
    metrics["widening_floor"] = {"transformer": 0.8, "mamba": 0.8}
    metrics["transformer_not_widened"] = metrics["transformer_sliding"]
    names = [row[0] for row in _methods_table(metrics, ["transformer", "mamba"])[1]]
    widened = "widened to 0.8 of the training dances' spread"
    assert f"MDLT-T (crossfade, smoothed σ 0.083 s, {widened}, eased into the beats (0.5))" in names
    assert "MDLT-T (not widened, smoothed σ 0.083 s, eased into the beats (0.5), same checkpoints)" in names
    assert f"MDLT-T (not eased, smoothed σ 0.083 s, {widened}, same checkpoints)" in names
    assert "MDLT-T (unsmoothed, not widened and not eased, same checkpoints)" in names


def test_the_report_shows_how_far_the_arm_moves_on_other_music(report: dict, tmp_path: Path) -> None:
    from mdlt.report import load_dance_ranges

    rows = {r["music"]: r for r in report["metrics"]["dance_range"]["transformer"]}
    assert list(rows) == ["true dances", "test pieces", "waltz", "pop"]  # the references first, the clips in order
    assert rows["waltz"]["range"] == pytest.approx([0.25] * 4)  # the mean over folds of 0.2 and 0.3
    assert rows["pop"]["filter_share"] == pytest.approx(0.015) and rows["pop"]["filter_max_deg"] == 3.0  # the worst
    assert rows["test pieces"]["range"] == pytest.approx([0.7] * 4)  # over a fold's pieces, then over folds
    assert rows["true dances"]["range"] == pytest.approx([1.5] * 4) and "filter_share" not in rows["true dances"]
    text = (report["out"] / "index.md").read_text()
    assert "## Music the embedded generator did not make" in text
    assert "| MDLT-T | waltz | 25 · 25 · 25 · 25 % | 50 · 50 · 50 · 50 % | 0.5 % | 2.0° |" in text
    assert "| MDLT-M | true dances | 150 · 150 · 150 · 150 % | 100 · 100 · 100 · 100 % |  |  |" in text
    assert ("**MDLT-M**: on the other music the shoulder joints (q1, q2) move over 45–55 % of the training "
            "dances' range (the test pieces' true dances: 150 % and 150 %)") in text
    assert "at most 2.0 % of a clip's frames in any fold, by at most 3.0°" in text
    assert "](media/dance_range.png)" in text and (report["out"] / "media" / "dance_range.png").stat().st_size > 10_000
    (tmp_path / "transformer-0.json").write_text(json.dumps({"variant": "mamba", "rows": []}))
    with pytest.raises(ValueError, match="transformer-0.json: expected the transformer figures"):
        load_dance_ranges(tmp_path, [0], ("transformer",))
    with pytest.raises(FileNotFoundError, match="transformer-2.json: no dance range"):
        load_dance_ranges(report["ranges"], [0, 2])
