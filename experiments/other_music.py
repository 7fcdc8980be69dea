"""How the trained models dance to music the embedded generator did not make (issue: motion that dances).

Synthesises five 22-s clips by means unlike `mdlt.data.synthetic` (its own drums, instruments and
form): a pop song with a formant-synthesised "vocal", a four-on-the-floor electronic track that
speeds up half way, a plucked 3/4 waltz without drums that swells, a noisy, clipped mix as from a
phone, and a pop song in sections (a quiet verse without drums, a loud chorus, the verse again).
Then, as `mdlt dance` does (offline, within the arm's limits, smoothed, widened, eased,
safety-filtered), each checkpoint dances to each clip, and the script reports the motion's range
(each joint's standard deviation as a share of the training dances'), its beat-scale swing (the
same after a 2-s moving mean is taken off: the motion on the scale of beats, without the moves from
section to section) and the share of frames the UR3 safety filter changed, with the same figures on
the fold's own test pieces (music of the training generator) and for those pieces' true dances, for
comparison.

The pipeline's `other_music` and `dance_range` stages now measure this (`mdlt.dance_range`) and the
report shows it. This script is that measurement with an inference setting changed
(`--widening-floor`, `--widening-max-gain`) and with each test piece's music danced by `mdlt dance` too
(rows named by the track), besides the `evaluate` stage's angles of it.

The five clips are scored by the report, so nothing may be chosen on them. `--selection` dances the
selection songs instead (`write_other_music(..., selection=True)`: other songs of the same five kinds,
at other tempos and keys) and leaves the test pieces out: settings are chosen on those.

    python experiments/other_music.py [--models data/models] [--out data/experiments/other_music] [--selection]
        [--widening-floor 0] [--widening-max-gain 8]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from mdlt.checkpoint import load_checkpoint
from mdlt.dance_range import dance_range
from mdlt.data.dataset import list_tracks
from mdlt.data.other_music import write_other_music
from mdlt.data.schema import read_table
from mdlt.fileio import check_output_folder, check_outputs
from mdlt.project import ProjectConfig
from mdlt.report.aggregate import aggregate_dance_ranges
from mdlt.report.markup import to_markdown
from mdlt.report.page import _dance_range


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", type=Path, default=Path("data/models"))
    parser.add_argument("--evals", type=Path, default=Path("data/eval"), help="the evaluate stage's angles tables")
    parser.add_argument("--pairs", type=Path, default=Path("data/pairs/synthetic.parquet"))
    parser.add_argument("--raw", type=Path, default=Path("data/raw/synthetic"))
    parser.add_argument("--out", type=Path, default=Path("data/experiments/other_music"))
    parser.add_argument("--selection", action="store_true", help="the selection songs, without the test pieces")
    parser.add_argument("--widening-floor", type=float, help="deploy.widening.floor instead of params.yaml's (0: off)")
    parser.add_argument("--widening-max-gain", type=float, help="deploy.widening.max_gain instead of params.yaml's")
    args = parser.parse_args()
    project = ProjectConfig.load()
    widening = {
        k: v for k, v in (("floor", args.widening_floor), ("max_gain", args.widening_max_gain)) if v is not None
    }
    chain = dataclasses.replace(project.deploy, widening=dataclasses.replace(project.deploy.widening, **widening))
    inputs = {"--models": args.models, "--evals": args.evals, "--pairs": args.pairs, "--raw": args.raw}
    songs_dir = args.out / ("selection" if args.selection else "clips")
    check_output_folder(songs_dir, "--out's songs folder", inputs)  # rewritten whole
    check_outputs(inputs, {"--out's results.json": args.out / "results.json"})
    clips = write_other_music(songs_dir, project.other_music, args.selection)
    pairs = read_table(args.pairs, "pairs")
    music = {t.track: t.audio_path for t in list_tracks("synthetic", args.raw)}
    results: dict[str, list[dict]] = {}
    for run in sorted(p for p in args.models.iterdir() if (p / "best.pt").is_file()):
        variant = load_checkpoint(run / "best.pt").variant
        generated = read_table(args.evals / f"{run.name}.deployed.parquet", "angles")  # as the stage
        if args.selection:
            generated = generated.iloc[:0]  # no test piece
        songs = {**{t: music[t] for t in sorted(set(generated["track"]))}, **clips}
        results.setdefault(variant, []).append(
            dance_range(
                run / "best.pt", songs, pairs, generated, project.dance, project.robot, project.other_music, chain=chain
            )
        )
    (args.out / "results.json").write_text(json.dumps(results, indent=1) + "\n")  # per fold, for a closer look
    print(to_markdown(_dance_range(aggregate_dance_ranges(results), list(results), None)))


if __name__ == "__main__":
    main()
