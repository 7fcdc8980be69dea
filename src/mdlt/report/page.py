"""The report page as a list of blocks (headings, paragraphs, tables, images, a video), rendered to
Markdown and to self-contained HTML, so that the two never disagree."""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

from mdlt.evaluate import SUMMARY_METRICS
from mdlt.report.aggregate import DIRECTION, METHOD_NAMES, METRIC_NAMES, PAPER, VARIANT_NAMES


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


def to_markdown(blocks: list[tuple]) -> str:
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


def to_html(blocks: list[tuple], title: str) -> str:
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
        of = {name: (metrics.get(name) or {}).get(v)
              for name in ("dynamics_fraction", "smoothing_s", "widening_floor", "beat_easing")}
        kept = [f"within {100 * of['dynamics_fraction']:g} % of the arm's limits"] if of["dynamics_fraction"] else []
        # What each inference setting adds after generation, in order; a row "not X" lacks one, "unsmoothed" all.
        after = {"smoothed": f"smoothed σ {of['smoothing_s']:g} s" if of["smoothing_s"] else "",
                 "widened": f"widened to {of['widening_floor']:g} of the training dances' spread" if of["widening_floor"] else "",
                 "eased": f"eased into the beats ({of['beat_easing']:g})" if of["beat_easing"] else ""}
        setting = [*([metrics["generation"][v]] if v == "transformer" else []), *kept, *filter(None, after.values())]
        sources.append((VARIANT_NAMES[v] + (f" ({', '.join(setting)})" if setting else ""), metrics[v]))
        for key in (k for k in metrics if k.startswith(v + "_")):
            other = key.removeprefix(v + "_")
            lacks = {"unsmoothed": set(after), "not_widened": {"widened"}, "not_eased": {"eased"}}.get(other, set())
            named = other.replace("_", " ")
            if other == "unsmoothed":  # "unsmoothed, not widened and not eased"
                parts = ["unsmoothed", *(f"not {name}" for name in ("widened", "eased") if after[name])]
                named = " and ".join([", ".join(parts[:-1]), parts[-1]]) if len(parts) > 1 else parts[0]
            setting = [named, *kept, *(label for name, label in after.items() if label and name not in lacks)]
            sources.append((f"{VARIANT_NAMES[v]} ({', '.join(setting)}, same checkpoints)", metrics[key]))
    sources += [(METHOD_NAMES[b], m) for b, m in metrics["baselines"].items()]
    sources.append((METHOD_NAMES["ground_truth"] + " (reference)", metrics["ground_truth"]))
    return header, [[name, *(_pm(m["all"][k]) for k in SUMMARY_METRICS)] for name, m in sources]


def _standing(metrics: dict[str, Any], variants: list[str]) -> tuple[tuple, list[str]]:
    """The table of each variant against the best baseline per metric, and the plain sentences."""
    header = ["metric", "better is"]
    for v in variants:
        header += [VARIANT_NAMES[v], "best baseline", f"{VARIANT_NAMES[v]} vs it"]
    rows, sentences = [], []
    baselines = list(metrics["baselines"])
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
        wins = [METRIC_NAMES[m] for m, s in standings.items() if len(s["beats"]) == len(baselines)]
        losses = [f"{METRIC_NAMES[m]} to {', '.join(METHOD_NAMES[b] for b in baselines if b not in s['beats'])}"
                  for m, s in standings.items() if len(s["beats"]) < len(baselines)]
        sentences.append(f"**{VARIANT_NAMES[v]}** beats all {len(baselines)} baselines on: {', '.join(wins) or 'no metric'}.")
        sentences.append(f"**{VARIANT_NAMES[v]}** does not beat every baseline on: {'; '.join(losses) or 'none'}.")
    return (header, rows), sentences


def _introduction(dataset, protocol, folds, first, fold_results) -> list[tuple]:
    """What the data set is, how the folds were chosen and scored, and each fold's pieces."""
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
    return blocks


def _results(metrics, variants, dataset) -> list[tuple]:
    """The AJE bar, the paper's table, every metric and method, the standing against the baselines."""
    blocks: list[tuple] = []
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
    floor = max((metrics.get("widening_floor") or {}).values(), default=0.0)
    if floor:
        blocks.append(("p", f"The generated dances' slow moves, the arm's centre from section to section, are widened "
                            f"after generation until the arm spreads over {floor:g} of the training dances' range "
                            "(`evaluate.widening`): a model trained to the mean of the dances the music allows moves "
                            "less than any of them. It scales the models' own moves, not their timing or direction; "
                            "their own amplitude is the \"not widened\" row."))
    blocks.append(("h", 2, "Where the models stand against the baselines"))
    table, sentences = _standing(metrics, variants)
    blocks.append(("table", *table))
    blocks.append(("ul", sentences))
    blocks.append(("p", "The still mean pose scores 0 on the feasibility metrics (it never moves), so it is the "
                        "best baseline there by construction; compare those with the ground truth's row, the "
                        "dance the robot is meant to perform."))
    return blocks


def _shares(values: list[float]) -> str:
    return " · ".join(f"{100 * v:.0f}" for v in values) + " %"


def _dance_range(ranges: dict[str, list[dict[str, Any]]], variants: list[str], image: str | None) -> list[tuple]:
    """How far the arm moves on music the embedded generator did not make, and the filter's share
    (`image`: the plot's link, relative to the page)."""
    blocks: list[tuple] = [("h", 2, "Music the embedded generator did not make")]
    if not ranges:
        return [*blocks, ("p", "Not measured: the report was made without the dance_range results (`--dance-range`).")]
    blocks.append(("p", "Each fold's checkpoint dances, as `mdlt dance` does (params.yaml `dance`, the safety filter "
                        "included), to five clips synthesised unlike the training generator's music "
                        "(`src/mdlt/data/other_music.py`: a pop song with a formant \"vocal\", an electronic track "
                        "that speeds up, a plucked waltz without drums that swells, a noisy, clipped phone mix, a "
                        "verse and chorus). Range: each joint's standard deviation (q1 pan, q2 lift, q3 elbow, q4 "
                        "wrist) as a share of the training dances'; beat-scale swing: the same after a centred "
                        "moving mean is taken off (the motion on the scale of beats). Mean over folds; the first "
                        "rows, for comparison, are the test pieces' true dances and the model's test pieces (the "
                        "headline generations above, before the filter)."))
    header = ["variant", "music", "range (q1 · q2 · q3 · q4)", "beat-scale swing", "frames the filter changed",
              "largest change"]
    rows = []
    for v in variants:
        for row in ranges.get(v, []):
            filtered = "filter_share" in row
            rows.append([VARIANT_NAMES[v], row["music"], _shares(row["range"]), _shares(row["swing"]),
                         f"{100 * row['filter_share']:.1f} %" if filtered else "",
                         f"{row['filter_max_deg']:.1f}°" if filtered else ""])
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
        sentences.append(f"**{VARIANT_NAMES[v]}**: on the other music the shoulder joints (q1, q2) move over "
                         f"{min(shoulder):.0f}–{max(shoulder):.0f} % of the training dances' range (the test pieces' "
                         f"true dances: {100 * truth['range'][0]:.0f} % and {100 * truth['range'][1]:.0f} %); the "
                         f"filter changed at most {100 * max(r['filter_share_max'] for r in clips):.1f} % of a clip's "
                         f"frames in any fold, by at most {max(r['filter_max_deg'] for r in clips):.1f}°.")
    blocks.append(("ul", sentences))
    return blocks


def _media(track, config, folds, out_dir, angles_png, beats_png, curves_png, video, models_dir,
           easing: float) -> list[tuple]:
    """The learning curves, the angle and beat plots, the UR3 video."""
    def rel(path: Path) -> str:  # media links relative to the page, so the folder moves as a whole
        return Path(path).relative_to(out_dir).as_posix()

    blocks: list[tuple] = []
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
                        "the beat slows to a turn (a dot, a motion beat) at each grey line (a music beat)." +
                        (f" The generated dances are eased into the music's beats (strength {easing:g}, "
                         "`evaluate.beat_easing`): their slow points on the beats are put there after generation, "
                         "from the beats the features hold; the models' own timing is the \"not eased\" row of "
                         "the table above." if easing else "")))
    blocks.append(("img", rel(beats_png), f"arm speed against the music's beats, {track}"))
    blocks.append(("h", 2, "The UR3 dancing"))
    blocks.append(("p", f"Left: {VARIANT_NAMES[config.video_variant]}'s generated dance on {track} (fold {folds[0]}, "
                        f"held out, before the safety filter); right: the true dance. The first "
                        f"{config.video_seconds:g} s, rendered headless in MuJoCo with the music."))
    blocks.append(("video", rel(video), f"UR3 video ({rel(video)})"))
    return blocks


def _glossary(settings) -> list[tuple]:
    """What each metric and baseline is."""
    blocks: list[tuple] = []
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
        f"{settings.get('nn_window', 'n/a')} frames (same normaliser); where the models are eased into the beats, "
        "the same random dance eased the same way (what the easing brings without a model).",
    ]))
    return blocks


def report_blocks(metrics, variants, dataset, protocol, folds, first, track, config, out_dir, angles_png, beats_png,
                  curves_png, video, models_dir, fold_results, range_png=None) -> list[tuple]:
    """The whole page, in order."""
    return [*_introduction(dataset, protocol, folds, first, fold_results),
            *_results(metrics, variants, dataset),
            *_dance_range(metrics.get("dance_range") or {}, variants,
                          Path(range_png).relative_to(out_dir).as_posix() if range_png else None),
            *_media(track, config, folds, out_dir, angles_png, beats_png, curves_png, video, models_dir,
                    max((metrics.get("beat_easing") or {}).values(), default=0.0)),
            *_glossary(first.get("config", {}))]
