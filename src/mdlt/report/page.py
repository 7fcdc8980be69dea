"""The report page as a list of blocks (headings, paragraphs, tables, images, a video), which
`mdlt.report.markup` renders to Markdown and to HTML."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from mdlt.report.aggregate import METHOD_NAMES, METRIC_NAMES, PAPER, VARIANT_NAMES

SHOWN = ("aje", "fid_k", "div_k", "bas_music", "bas_motion", "beat_lock", "range", "jerk", "over_acceleration")


def _fmt(value: float | None, digits: int = 3) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    if value != 0 and (abs(value) >= 1e4 or abs(value) < 10**-digits):
        return f"{value:.{digits - 1}e}"
    return f"{value:.{digits}g}" if abs(value) >= 10**digits else f"{value:.{digits}f}"


def _pm(stats: dict[str, Any] | None) -> str:
    if not stats or stats.get("mean") is None:
        return "n/a"
    return f"{_fmt(stats['mean'])} ± {_fmt(stats['std'])}"  # std n/a for a single fold


def _ci(stats: dict[str, Any] | None) -> str:
    """A mean with its 95 % interval: `0.21 [0.19, 0.23]`."""
    if not stats or stats.get("mean") is None:
        return "n/a"
    ci = stats.get("ci95")
    return _fmt(stats["mean"]) + (f" [{_fmt(ci[0])}, {_fmt(ci[1])}]" if ci else "")


def _percent(fraction: float | None) -> str:
    return "n/a" if fraction is None else f"{100 * fraction:+.0f} %".replace("-", "−")


def summary_text(metrics: dict[str, Any], out_dir: str | Path) -> str:
    """What the stage and `mdlt report` print: the AJE bar per variant and where the report went."""
    bars = [line.replace("**", "") for line in bar_lines(metrics)]
    return "\n".join([*bars, f"wrote {out_dir}/index.html, index.md, metrics.json"])


def bar_lines(metrics: dict[str, Any]) -> list[str]:
    """One line per variant: its own AJE against the mean-pose and random-dance baselines, and the bar."""
    lines = []
    for v, bar in metrics["aje_bar"].items():
        lines.append(
            f"**{VARIANT_NAMES[v]}** (own output): AJE vs mean pose: {_percent(bar['vs_mean_pose'])} "
            f"(bar: {_percent(bar['bar'])}); AJE vs random dance: {_percent(bar['vs_random_dance'])} "
            f"(bar: below 0 %) — {'**met**' if bar['met'] else '**NOT met**'}"
        )
    return lines


def _main_table(metrics: dict[str, Any], variants: list[str], dataset: str) -> tuple[list[str], list[list[str]]]:
    """The paper's table layout (own layer): rows "All genres" and each genre (PhantomDance: one row), AJE
    and FID per variant, and the paper's numbers beside ours where the data set is the paper's."""
    paper = PAPER.get(dataset)
    header = ["genre"]
    for v in variants:
        header += [f"{VARIANT_NAMES[v]} AJE (rad)", f"{VARIANT_NAMES[v]} FID (rad²)"]
        if metrics.get("paper_selection", {}).get(v, {}).get("mean") is not None:
            header.append(f"{VARIANT_NAMES[v]} AJE, paper's selection (optimistic)")
        if paper:
            header += [f"{VARIANT_NAMES[v]} paper AJE", f"{VARIANT_NAMES[v]} paper FID (%)"]
    genres = [] if dataset == "phantomdance" else sorted({g for v in variants for g in metrics["genres"][v]})
    rows = []
    for row in ["All genres", *genres]:
        label = "PhantomDance" if dataset == "phantomdance" else (row if row == "All genres" else f"m{row}")
        cells = [label]
        for v in variants:
            scores = metrics["own"][v] if row == "All genres" else metrics["genres"][v][row]
            cells += [_pm(scores["aje"]), _pm(scores["fid"])]
            if metrics.get("paper_selection", {}).get(v, {}).get("mean") is not None:
                cells.append(_pm(metrics["paper_selection"][v]) if row == "All genres" else "—")
            if paper:
                published = paper[v].get(row)
                cells += [f"{a[0]:.2f} ± {a[1]:.2f}" for a in published] if published else ["—", "—"]
        rows.append(cells)
    return header, rows


def _methods_table(metrics: dict[str, Any], layer: str) -> tuple[list[str], list[list[str]]]:
    """Every method's SHOWN metrics in `layer`: mean over pieces [95 % interval]."""
    header = ["method", *(METRIC_NAMES[m] for m in SHOWN)]
    rows = [[METHOD_NAMES.get(m, m), *(_ci(scores[k]) for k in SHOWN)] for m, scores in metrics[layer].items()]
    return header, rows


def _differences(metrics: dict[str, Any], variants: list[str], layer: str) -> tuple[list[str], list[list[str]]]:
    """Each model minus each baseline in `layer`, per metric: the mean difference [95 % interval], "n.s."
    where the interval holds 0."""
    header = ["model − baseline", *(METRIC_NAMES[m] for m in SHOWN)]
    rows = []
    for v in variants:
        for b, gaps in metrics["differences"][layer].get(v, {}).items():
            cells = []
            for k in SHOWN:
                gap = gaps[k]
                text = _ci(gap)
                cells.append(text if gap.get("significant") or gap.get("mean") is None else f"{text} n.s.")
            rows.append([f"{VARIANT_NAMES[v]} − {METHOD_NAMES[b]}", *cells])
    return header, rows


def _changed_table(metrics: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Each deployment step's share of changed frames, per method."""
    steps = list(next(iter(metrics["changed"].values()), {}))
    header = ["method", *(f"{step} (frames changed)" for step in steps)]
    return header, [
        [METHOD_NAMES.get(m, m), *(f"{100 * shares[s]:.1f} %" for s in steps)]
        for m, shares in metrics["changed"].items()
    ]


def _introduction(dataset, protocol, folds, first, fold_results) -> list[tuple]:
    """What the data set is, how the folds were chosen and scored, and each fold's pieces."""
    blocks: list[tuple] = []
    if dataset == "synthetic":
        blocks.append(
            (
                "p",
                "**The data set is synthetic** (SPEC §2.3): generated music and a generated dance "
                "whose arm follows the beat and loudness by construction. These numbers show that the "
                "pipeline learns a learnable mapping; they say nothing about human dance.",
            )
        )
    n_tracks = len(first["tracks"])
    settings = first.get("config", {})
    blocks.append(
        (
            "p",
            f"Data set `{dataset}`, protocol `{protocol}`, {len(folds)} fold(s) (indices "
            f"{', '.join(map(str, folds))}) × {len({r.get('seed', 0) for r in fold_results})} seed(s), "
            f"{n_tracks} test track(s) in the first. A metric is computed "
            f"per test piece (FID_k, Div_k over its {_fmt(settings.get('clip_seconds'), 2)}-s clips), "
            "then averaged over pieces, with a bootstrap 95 % interval over pieces; the paper's layout "
            "shows the mean ± sample std across folds. Each fold's best.pt was chosen on the selection "
            "pieces, held aside from every fold's tests; the test pieces chose nothing and were scored "
            "once. Every table: reports/pieces.parquet, a row per fold, seed, piece, method and layer.",
        )
    )
    lines = dict.fromkeys(  # a line per fold, however many seeds and variants ran on it
        f"fold {r.get('fold')}: selection {', '.join(r.get('select_tracks') or []) or 'none'} "
        f"(best.pt: {r.get('selection', 'unknown')}); test {', '.join(t['track'] for t in r['tracks'])}"
        for r in fold_results
    )
    blocks.append(("ul", list(lines)))
    return blocks


def _results(metrics, variants, dataset) -> list[tuple]:
    """The headline (own layer), the differences, the paper's table, then the deployed layer."""
    floor = metrics.get("floor_aje")
    blocks: list[tuple] = [("h", 2, "The models' own dance (headline)")]
    blocks.append(
        (
            "p",
            "Each method's trajectory as it is: for the models, the free-running output of "
            "`mdlt.generate.generate`, nothing after it. Mean over the test pieces of all folds [bootstrap "
            "95 % interval over pieces]. FID_k and Div_k compare each piece's clips with the clips of the "
            "fold's training dances; range is the output's spread over the true dance's (1 = as wide); "
            "beat lock is BAS less its mean with the music's beats shifted by ¼, ½ and ¾ of a beat (0: "
            "no lock to where this music's beats are). The second dancer is another dancer's dance of "
            "the same music, a human reference"
            + (
                f"; `floor_aje` = its AJE / √2 = {_fmt(floor)} rad, the AJE of the best possible "
                "predictor when the dancers' personal parts are independent."
                if floor is not None
                else "."
            ),
        )
    )
    blocks.append(("table", *_methods_table(metrics, "own")))
    blocks.append(("ul", bar_lines(metrics)))
    blocks.append(("h", 3, "The models against the baselines (own layer)"))
    blocks.append(("table", *_differences(metrics, variants, "own")))
    blocks.append(("h", 2, "Results in the paper's layout (own layer)"))
    blocks.append(("table", *_main_table(metrics, variants, dataset)))
    if dataset in PAPER:
        blocks.append(
            (
                "p",
                "The paper's columns are its published Table "
                f"{'1' if dataset == 'aistpp' else '2'}; it reports FID in %, we report FID in rad² "
                "(SPEC §6), so only the AJE columns compare directly.",
            )
        )
    else:
        blocks.append(
            (
                "p",
                "The paper's published numbers are not shown: they are for AIST++ and PhantomDance, "
                f"not for `{dataset}`. The paper's selection (lowest test AJE over training, on the "
                "model's own output like the headline) is optimistic by construction.",
            )
        )
    chain = metrics.get("deploy", {})
    blocks.append(("h", 2, "Deployed: what the deployment chain adds"))
    blocks.append(
        (
            "p",
            "The same trajectories, every method's alike, through the one deployment chain `mdlt dance` "
            "runs (`deploy:`: projection into "
            f"{_fmt(chain.get('dynamics_fraction'), 2)} of the UR3's "
            f"velocity and acceleration limits, smoothing σ {_fmt(chain.get('smoothing_s'), 2)} s, widening "
            "of slow moves, easing into the beats, the safety filter). What improves here for every "
            "method is the chain's, not a model's.",
        )
    )
    blocks.append(("table", *_methods_table(metrics, "deployed")))
    blocks.append(("table", *_differences(metrics, variants, "deployed")))
    blocks.append(("table", *_changed_table(metrics)))
    return blocks


def _shares(values: list[float]) -> str:
    return " · ".join(f"{100 * v:.0f}" for v in values) + " %"


def _dance_range(ranges: dict[str, list[dict[str, Any]]], variants: list[str], image: str | None) -> list[tuple]:
    """How far the arm moves on music the embedded generator did not make, and the filter's share
    (`image`: the plot's link, relative to the page)."""
    blocks: list[tuple] = [("h", 2, "Music the embedded generator did not make")]
    if not ranges:
        return [*blocks, ("p", "Not measured: the report was made without the dance_range results (`--dance-range`).")]
    blocks.append(
        (
            "p",
            "Each fold's checkpoint dances, as `mdlt dance` does (params.yaml `dance`, the safety filter "
            "included), to five clips synthesised unlike the training generator's music "
            '(`src/mdlt/data/other_music.py`: a pop song with a formant "vocal", an electronic track '
            "that speeds up, a plucked waltz without drums that swells, a noisy, clipped phone mix, a "
            "verse and chorus). Range: each joint's standard deviation (q1 pan, q2 lift, q3 elbow, q4 "
            "wrist) as a share of the training dances'; beat-scale swing: the same after a centred "
            "moving mean is taken off (the motion on the scale of beats). Mean over folds; the first "
            "rows, for comparison, are the test pieces' true dances and the model's test pieces (the "
            "deployed layer above).",
        )
    )
    header = [
        "variant",
        "music",
        "range (q1 · q2 · q3 · q4)",
        "beat-scale swing",
        "frames the filter changed",
        "largest change",
    ]
    rows = []
    for v in variants:
        for row in ranges.get(v, []):
            filtered = "filter_share" in row
            rows.append(
                [
                    VARIANT_NAMES[v],
                    row["music"],
                    _shares(row["range"]),
                    _shares(row["swing"]),
                    f"{100 * row['filter_share']:.1f} %" if filtered else "",
                    f"{row['filter_max_deg']:.1f}°" if filtered else "",
                ]
            )
    blocks.append(("table", header, rows))
    if image:
        blocks.append(("img", image, "each joint's range per piece of music, % of the training dances'"))
    sentences = []
    for v in variants:
        clips = [r for r in ranges.get(v, []) if r["kind"] == "other music"]
        truth = next((r for r in ranges.get(v, []) if r["kind"] == "true dance"), None)
        if not clips or truth is None:
            continue
        shoulder = [100 * x for r in clips for x in r["range"][:2]]
        sentences.append(
            f"**{VARIANT_NAMES[v]}**: on the other music the shoulder joints (q1, q2) move over "
            f"{min(shoulder):.0f}–{max(shoulder):.0f} % of the training dances' range (the test pieces' "
            f"true dances: {100 * truth['range'][0]:.0f} % and {100 * truth['range'][1]:.0f} %); the "
            f"filter changed at most {100 * max(r['filter_share_max'] for r in clips):.1f} % of a clip's "
            f"frames in any fold, by at most {max(r['filter_max_deg'] for r in clips):.1f}°."
        )
    blocks.append(("ul", sentences))
    return blocks


def _media(track, config, folds, out_dir, angles_png, beats_png, curves_png, video, models_dir) -> list[tuple]:
    """The learning curves, the angle and beat plots, the UR3 video."""

    def rel(path: Path) -> str:  # media links relative to the page, so the folder moves as a whole
        return Path(path).relative_to(out_dir).as_posix()

    blocks: list[tuple] = []
    blocks.append(("h", 2, "Learning curves"))
    blocks.append(
        (
            "p",
            "`select/*`: the selection pieces, which choose best.pt; `test/aje`: the test pieces, "
            "logged for the paper's selection figure only.",
        )
    )
    if curves_png is not None:
        blocks.append(("img", rel(curves_png), "learning curves from dvclive"))
    else:
        blocks.append(("p", f"No dvclive files were found under `{models_dir}` (`*/live/plots/metrics/`)."))
    blocks.append(("h", 2, f"Predicted vs true angles: {track}"))
    blocks.append(("img", rel(angles_png), f"predicted vs true joint angles of {track}"))
    blocks.append(("h", 2, f"On the beat? {track}"))
    blocks.append(
        (
            "p",
            "The arm's mean joint speed, smoothed as the beat alignment score smooths it: a dance on "
            "the beat slows to a turn (a dot, a motion beat) at each grey line (a music beat). The "
            "models' own output (the headline layer).",
        )
    )
    blocks.append(("img", rel(beats_png), f"arm speed against the music's beats, {track}"))
    blocks.append(("h", 2, "The UR3 dancing"))
    blocks.append(
        (
            "p",
            f"Left: {VARIANT_NAMES[config.video_variant]}'s generated dance on {track} (fold {folds[0]}, "
            f"held out, deployed: through the deployment chain, as the robot would dance it); right: the true "
            f"dance. The first "
            f"{config.video_seconds:g} s, rendered headless in MuJoCo with the music.",
        )
    )
    blocks.append(("video", rel(video), f"UR3 video ({rel(video)})"))
    return blocks


def _glossary(settings) -> list[tuple]:
    """What each metric and baseline is."""
    blocks: list[tuple] = []
    blocks.append(("h", 2, "Metrics"))
    blocks.append(
        (
            "ul",
            [
                "AJE: RMS over frames and joints of the wrapped angle difference, radians (the paper's).",
                "FID: Fréchet distance of Gaussians fitted to a piece's generated and true 4-d pose frames, rad², "
                "averaged over pieces (the paper's).",
                "FID_k, Div_k: Fréchet distance and mean pairwise distance of a piece's clip-level kinetic features "
                "(per joint mean squared angular velocity and acceleration, mean end-effector speed from UR3 "
                "kinematics), z-scored by, and compared with, the clips of the fold's training dances "
                "(Bailando, FACT).",
                "BAS (music): for each music beat, exp(−d²/18) with d the frames to the nearest motion beat "
                "(minimum of the Gaussian-smoothed angular speed, σ 5), averaged over music beats (Bailando's "
                "code). BAS (motion): for each motion beat (minimum of the velocity envelope over ±10 frames, "
                "argrelextrema), the same to the nearest music beat, averaged over motion beats (the AIST++/FACT "
                "code).",
                "Beat lock: BAS (music) less its mean with the music beats shifted by ¼, ½ and ¾ of the median beat "
                "interval: about 0 for motion that ignores where this music's beats are. Range: per joint, the "
                "output's spread over the true dance's, averaged.",
                "Feasibility: share of frames over the UR3 velocity and acceleration limits, mean absolute jerk, and "
                "the RMS tracking error of the simulated UR3's position actuators playing the trajectory.",
                "Baselines: the training mean pose (circular mean per joint); a random training dance (seeded); "
                f"nearest-neighbour retrieval of training poses by the audio of each window of "
                f"{settings.get('nn_window', 'n/a')} frames (same normaliser); the second dancer (another "
                "dancer's dance of the same music, where the data set has one).",
            ],
        )
    )
    return blocks


def report_blocks(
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
    fold_results,
    range_png=None,
) -> list[tuple]:
    """The whole page, in order."""
    return [
        *_introduction(dataset, protocol, folds, first, fold_results),
        *_results(metrics, variants, dataset),
        *_dance_range(
            metrics.get("dance_range") or {},
            variants,
            Path(range_png).relative_to(out_dir).as_posix() if range_png else None,
        ),
        *_media(track, config, folds, out_dir, angles_png, beats_png, curves_png, video, models_dir),
        *_glossary(first.get("config", {})),
    ]
