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
from mdlt.evaluate import TRACK_METRICS
from mdlt.report import ReportConfig, aggregate, write_report
from mdlt.report.aggregate import VARIANTS
from mdlt.robot import RenderConfig, RobotConfig

FPS = 60
TRACK_FRAMES = {"mBR1": 150, "mHO1": 120}
# AJE per (method, fold), the same on both pieces; every other metric is AJE × its index + 1 (so they differ);
# the deployed layer adds 0.01 to every value.
AJE = {
    "model": {"transformer": (0.2, 0.4), "mamba": (0.3, 0.3)},
    "mean_pose": (0.5, 0.5),
    "random_dance": (0.6, 0.4),
    "nearest_neighbour": (0.45, 0.55),
    "second_dancer": (0.1, 0.1),
    "ground_truth": (0.0, 0.0),
}
METHODS = ("model", "mean_pose", "random_dance", "nearest_neighbour", "second_dancer", "ground_truth")


def _row(track: str, method: str, layer: str, aje: float) -> dict:
    values = {m: aje * (i + 1) + 0.01 * (layer == "deployed") for i, m in enumerate(TRACK_METRICS)}
    return {"track": track, "genre": track[1:3], "method": method, "layer": layer, **values}


def _result(variant: str, fold: int) -> dict:
    rows = []
    for layer in ("own", "deployed"):
        for method in (*METHODS, *(["model_sliding"] if variant == "transformer" else [])):
            aje = (
                AJE["model"][variant][fold] + 0.1 * (method == "model_sliding")
                if method.startswith("model")
                else AJE[method][fold]
            )
            rows += [
                _row(t, method, layer, aje - 0.1 * (t == "mBR1" and method != "ground_truth")) for t in TRACK_FRAMES
            ]
    methods = sorted({r["method"] for r in rows})
    return {
        "version": 2,
        "variant": variant,
        "seed": 0,
        "step": 100,
        "fps": FPS,
        "fold": f"all-{fold}",
        "fold_index": fold,
        "config": {"clip_seconds": 2.0, "nn_window": 60},
        "deploy": {"dynamics_fraction": 0.8, "smoothing_s": 0.1},
        "generation": "crossfade" if variant == "transformer" else None,
        "select_tracks": ["mBR5", "mHO5"],
        "selection": "select",
        "tracks": [{"track": t, "genre": t[1:3], "frames": n} for t, n in TRACK_FRAMES.items()],
        "methods": methods,
        "changed": {m: {"project": 0.1, "smooth": 0.5, "filter": 0.0} for m in methods},
        "rows": rows,
    }


def _angles(n: int, scale: float) -> np.ndarray:
    t = np.arange(n) / FPS
    return scale * np.stack(
        [np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), 0.5 * np.sin(4 * np.pi * t), np.zeros(n)], axis=1
    )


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
            (evals / f"{variant}-{fold}-s0.json").write_text(json.dumps(_result(variant, fold)))
            generated = pairs[["track", "frame", "t"]].copy()
            generated[list(ANGLE_COLUMNS)] = np.concatenate([_angles(n, 0.8) for n in TRACK_FRAMES.values()]).astype(
                np.float32
            )
            write_table(generated, evals / f"{variant}-{fold}-s0.parquet", "angles")
            write_table(generated, evals / f"{variant}-{fold}-s0.deployed.parquet", "angles")
            live = models / f"{variant}-{fold}-s0" / "live" / "plots" / "metrics"
            (live / "select").mkdir(parents=True)
            (live / "select" / "aje.tsv").write_text("step\taje\n0\t0.9\n100\t0.5\n")  # dvclive 3 layout
            # the paper's selection figure of the run (lowest test AJE over training): 0.05 below the result
            (live.parents[2] / "summary.json").write_text(json.dumps({"paper_aje": AJE["model"][variant][fold] - 0.05}))
    (evals / "mamba-7-s0.json").write_text("{}")  # a stale result of a fold not configured: ignored
    ranges = root / "dance_range"
    ranges.mkdir()
    for variant, scale in (("transformer", 0.2), ("mamba", 0.4)):
        for fold in (0, 1):
            rows = [
                {
                    "music": clip,
                    "kind": "other music",
                    "range": [scale + 0.1 * fold + k / 10] * 4,
                    "swing": [0.5] * 4,
                    "filter_share": 0.01 * (fold + k),
                    "filter_max_deg": 1.0 + fold + k,
                }
                for k, clip in enumerate(("waltz", "pop"))
            ]
            for k, track in enumerate(TRACK_FRAMES):  # two test pieces per fold
                rows.append({"music": track, "kind": "test piece", "range": [0.6 + 0.2 * k] * 4, "swing": [0.4] * 4})
                rows.append({"music": track, "kind": "true dance", "range": [1.0 + fold] * 4, "swing": [1.0] * 4})
            (ranges / f"{variant}-{fold}-s0.json").write_text(json.dumps({"variant": variant, "rows": rows}))
    robot = RobotConfig(render=RenderConfig(width=64, height=64))
    config = ReportConfig(video_seconds=1.5, video_fps=12)
    out = root / "reports"
    metrics = write_report(
        evals,
        models,
        root / "pairs.parquet",
        audio,
        out,
        "synthetic",
        "aistpp-all",
        [0, 1],
        [0],
        config,
        robot,
        progress=False,
        dance_range_dir=ranges,
    )
    return {"metrics": metrics, "out": out, "evals": evals, "ranges": ranges}


def test_metrics_json_holds_both_layers_with_intervals(report: dict) -> None:
    metrics = json.loads((report["out"] / "metrics.json").read_text())
    assert metrics == json.loads(json.dumps(report["metrics"]))
    t_aje = metrics["own"]["transformer"]["aje"]
    # pieces: fold 0 (0.1, 0.2), fold 1 (0.3, 0.4): mean 0.25, std of the fold means (0.15, 0.35), 4 pieces
    assert (t_aje["mean"], t_aje["std"], t_aje["n"]) == pytest.approx((0.25, 0.2 / 2**0.5, 4))
    lo, hi = t_aje["ci95"]
    assert 0.1 <= lo < 0.25 < hi <= 0.4  # a bootstrap interval inside the pieces' range
    assert metrics["deployed"]["transformer"]["aje"]["mean"] == pytest.approx(0.26)
    assert metrics["own"]["random_dance"]["fid"]["mean"] == pytest.approx(2 * 0.45)  # (AJE 0.45) × 2
    assert metrics["own"]["transformer_sliding"]["aje"]["mean"] == pytest.approx(0.35)
    assert set(metrics["own"]) == {
        "transformer",
        "transformer_sliding",
        "mamba",
        "mean_pose",
        "random_dance",
        "nearest_neighbour",
        "second_dancer",
        "ground_truth",
    }
    assert metrics["floor_aje"] == pytest.approx(0.05 / 2**0.5)  # the second dancer's AJE (0, 0.1 per piece)
    gap = metrics["differences"]["own"]["transformer"]["mean_pose"]["aje"]
    assert gap["mean"] == pytest.approx(-0.2) and gap["significant"] and gap["ci95"][1] < 0
    assert metrics["genres"]["transformer"]["BR"]["aje"]["mean"] == pytest.approx(0.2)
    assert metrics["paper_selection"]["transformer"]["mean"] == pytest.approx(0.25)
    assert metrics["seeds"] == [0] and metrics["changed"]["transformer"]["smooth"] == 0.5
    bar = metrics["aje_bar"]["transformer"]  # 0.25 / 0.45 − 1 against the mean pose (0.4, 0.5 per piece)
    assert bar["vs_mean_pose"] == pytest.approx(0.25 / 0.45 - 1) and bar["met"]
    pieces = pd.read_parquet(report["out"] / "pieces.parquet")
    assert len(pieces) == 2 * 2 * 2 * 8  # folds × pieces × layers × methods (baselines once per fold)
    assert {"fold", "seed", "track", "method", "layer", *TRACK_METRICS} <= set(pieces.columns)


def test_headline_json_is_small_enough_for_dvc_exp_show(report: dict) -> None:
    headline = json.loads((report["out"] / "headline.json").read_text())

    def leaves(node) -> int:
        return sum(leaves(v) for v in node.values()) if isinstance(node, dict) else 1

    assert 15 <= leaves(headline) <= 25
    assert headline["own"]["transformer"]["aje"] == pytest.approx(0.25)
    assert headline["deployed"]["mamba"]["fid_k"] == pytest.approx(0.3 * 3 + 0.01 - 0.1 * 3 / 2 + 0.0, abs=1)


def test_markdown_leads_with_the_own_layer(report: dict) -> None:
    text = (report["out"] / "index.md").read_text()
    assert "**The data set is synthetic**" in text
    assert text.index("The models' own dance (headline)") < text.index("Deployed: what the deployment chain adds")
    assert "| MDLT-T | 0.250 [" in text and "| second dancer | 0.050 [" in text
    assert "| MDLT-T − mean pose | −0.200 [" in text or "| MDLT-T − mean pose | -0.200 [" in text
    assert "AJE, paper's selection (optimistic)" in text and "paper AJE" not in text
    assert "fold all-0: selection mBR5, mHO5 (best.pt: select); test mBR1, mHO1" in text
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
    assert {p.name for p in (report["out"] / "media").glob("*.png")} == {
        "angles_mBR1.png",
        "beats_mBR1.png",
        "learning_curves.png",
        "dance_range.png",
    }


def test_paper_numbers_appear_only_for_the_papers_data_set(report: dict) -> None:
    from mdlt.report import load_evaluations
    from mdlt.report.page import _main_table

    metrics, _ = aggregate(load_evaluations(report["evals"], [0, 1], [0]))
    header, rows = _main_table(metrics, ["transformer", "mamba"], "aistpp")
    assert "MDLT-T paper AJE" in header
    assert rows[0][3:5] == ["0.58 ± 0.10", "1.32 ± 0.64"] and rows[1][0] == "mBR"
    header, rows = _main_table(metrics, ["transformer", "mamba"], "phantomdance")
    assert [r[0] for r in rows] == ["PhantomDance"] and rows[0][3] == "0.87 ± 0.02"


def test_missing_fold_results_are_an_error(report: dict, tmp_path: Path) -> None:
    from mdlt.report import load_evaluations

    with pytest.raises(FileNotFoundError, match="transformer-2-s0.json"):
        load_evaluations(report["evals"], [0, 2], [0])
    with pytest.raises(FileNotFoundError, match="transformer-0-s1.json: no evaluation of transformer fold 0 seed 1"):
        load_evaluations(report["evals"], [0], [0, 1])
    with pytest.raises(ValueError, match="not an evaluate result"):
        load_evaluations(report["evals"], [7], [0], variants=("mamba",))
    # A result of another seed under this run's name is refused, not averaged in as this seed's.
    (tmp_path / "mamba-0-s1.json").write_text((report["evals"] / "mamba-0-s0.json").read_text())
    with pytest.raises(ValueError, match="mamba-0-s1.json: holds a mamba evaluation of seed 0, expected mamba seed 1"):
        load_evaluations(tmp_path, [0], [1], variants=("mamba",))


def test_seeds_are_runs_of_their_own_and_pieces_average_over_them(report: dict) -> None:
    """Two seeds: each (fold, seed) of a model a row set of pieces.parquet and a run of the std (the
    baselines do not depend on the seed: once per fold); a piece's mean over seeds enters the interval,
    so n stays the number of pieces."""
    one = {v: [json.loads((report["evals"] / f"{v}-{f}-s0.json").read_text()) for f in (0, 1)] for v in VARIANTS}
    two = {v: [dict(r, seed=s) for r in rs for s in (0, 1)] for v, rs in one.items()}
    metrics, pieces = aggregate(two)
    base, _ = aggregate(one)
    assert metrics["seeds"] == [0, 1] and base["seeds"] == [0]
    single_pieces = aggregate(one)[1]

    def models(table):  # the models' rows, sliding mode included
        return table["method"].str.startswith(VARIANTS)

    assert set(pieces.loc[models(pieces), "seed"]) == {0, 1}
    assert models(pieces).sum() == 2 * models(single_pieces).sum()
    assert (~models(pieces)).sum() == (~models(single_pieces)).sum()  # baselines: once per fold
    stats, single = metrics["own"]["transformer"]["aje"], base["own"]["transformer"]["aje"]
    assert stats["n"] == single["n"] and stats["mean"] == pytest.approx(single["mean"])


def test_one_fold_reports_no_spread(report: dict, tmp_path: Path) -> None:
    """A single fold has no measurable spread: its std is None in metrics.json and n/a on the page."""
    results = {v: [json.loads((report["evals"] / f"{v}-0-s0.json").read_text())] for v in ("transformer", "mamba")}
    metrics, _ = aggregate(results, ReportConfig(), {"transformer": [0.15], "mamba": [None]})
    assert metrics["own"]["transformer"]["aje"]["std"] is None and metrics["own"]["transformer"]["aje"]["n"] == 2
    assert metrics["paper_selection"]["mamba"] == {"mean": None, "std": None, "n": 0}
    from mdlt.report.page import _pm

    assert _pm(metrics["own"]["transformer"]["aje"]) == "0.150 ± n/a"


def test_mdlt_report_writes_what_the_stage_writes(report: dict, tmp_path: Path) -> None:
    from mdlt.cli import main

    root = report["out"].parent
    params = tmp_path / "params.yaml"
    params.write_text(
        "dataset: synthetic\nprotocol: aistpp-all\ntrain:\n  folds: [0, 1]\n  seeds: [0]\n"
        "report:\n  video_seconds: 1.5\n  video_fps: 12\n"
        "robot:\n  render:\n    width: 64\n    height: 64\n"
    )
    out = tmp_path / "reports"
    assert (
        main(
            [
                "report",
                "--evals",
                str(report["evals"]),
                "--models",
                str(root / "models"),
                "--pairs",
                str(root / "pairs.parquet"),
                "--audio",
                str(root / "audio"),
                "--dance-range",
                str(report["ranges"]),
                "--out",
                str(out),
                "--params",
                str(params),
            ]
        )
        == 0
    )
    assert json.loads((out / "metrics.json").read_text()) == json.loads((report["out"] / "metrics.json").read_text())
    assert (out / "index.md").read_text() == (report["out"] / "index.md").read_text()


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
    assert (
        "**MDLT-M**: on the other music the shoulder joints (q1, q2) move over 45–55 % of the training "
        "dances' range (the test pieces' true dances: 150 % and 150 %)"
    ) in text
    assert "at most 2.0 % of a clip's frames in any fold, by at most 3.0°" in text
    assert "](media/dance_range.png)" in text and (report["out"] / "media" / "dance_range.png").stat().st_size > 10_000
    (tmp_path / "transformer-0-s0.json").write_text(json.dumps({"variant": "mamba", "rows": []}))
    with pytest.raises(ValueError, match="transformer-0-s0.json: expected the transformer figures"):
        load_dance_ranges(tmp_path, [0], [0], ("transformer",))
    with pytest.raises(FileNotFoundError, match="transformer-2-s0.json: no dance range"):
        load_dance_ranges(report["ranges"], [0, 2], [0])
