"""The data stages at AIST++'s size: features of 60 pieces of music and retargeting of 1 400 dances,
at a quarter, a half and the whole, with their time and peak memory.

AIST++ has 60 pieces of music (10 genres x 6) and 1 408 motion sequences, about 5 h at 60 fps. This
builds a set of that size with the embedded generator (`mdlt.data.synthetic.generate`: 60 pieces of
45-75 s, two dances each) and copies of its dances under other dancers' names, each a 12.8-s stretch
(AIST++'s mean length), listed in the split lists as AIST++ lists its sequences. Then it runs what the
`features` and `retarget` stages run, each as a process of its own (`mdlt features --raw`, `mdlt
retarget --raw --dancers-out`: every sequence, the selected one of each piece and all the others), on
the first quarter, half and all of the pieces with their dances. Memory is the resident set of the
process and its workers together, sampled every 0.1 s.

Targets (issue 49): features <= 10 min for the 60 pieces, retarget <= 5 min for the 1 400 sequences,
peak memory <= 4 GB, and a cost that grows linearly: the time per piece (per sequence) at each size
over that of the whole, which is 1 for a linear cost.

    .venv/bin/python bench/scale.py [--out data/bench/scale] [--fractions 0.25 0.5 1]
"""

from __future__ import annotations

import argparse
import pickle
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil

from mdlt.data.aistpp import GENRES, SPLIT_FILES
from mdlt.data.synthetic import SynthConfig, generate

SEQUENCES = 1400  # AIST++: 1 408
CLIP_FRAMES = 768  # 12.8 s at 60 fps, AIST++'s mean sequence length


def split_lists(root: Path) -> tuple[list[str], list[str]]:
    """The sequences of `root`'s split lists and their music ids, sorted."""
    splits = root / "annotations" / "splits"
    sequences = sorted({n for f in SPLIT_FILES if (splits / f).is_file() for n in (splits / f).read_text().split()})
    return sequences, sorted({name.split("_")[4] for name in sequences})


def build(root: Path) -> Path:
    """The AIST++-sized set in `root` (kept between runs: built once)."""
    if (root / "annotations" / "splits" / "crossmodal_train.txt").is_file() and (root / "BENCH").is_file():
        return root
    generate(root, SynthConfig(seed=0, genres=GENRES, pieces=6, seconds=(45.0, 75.0)))
    listed, music = split_lists(root)
    extra, names = SEQUENCES - len(listed), []
    rng = np.random.default_rng(0)
    for k in range(extra):
        music_id = music[k % len(music)]
        source = next(n for n in listed if n.split("_")[4] == music_id)
        motion = pickle.loads((root / "annotations" / "motions" / f"{source}.pkl").read_bytes())
        stamps = pickle.loads((root / "annotations" / "keypoints2d" / f"{source}.pkl").read_bytes())["timestamps"]
        n = len(motion["smpl_poses"])
        start = int(rng.integers(0, max(1, n - CLIP_FRAMES)))
        cut = slice(start, start + CLIP_FRAMES)
        dancer = 13 + k // len(music)
        name = f"g{music_id[1:3]}_sBM_cAll_d{dancer:02d}_{music_id}_ch{20 + k // len(music):02d}"
        clip = {**motion, "smpl_poses": motion["smpl_poses"][cut], "smpl_trans": motion["smpl_trans"][cut]}
        (root / "annotations" / "motions" / f"{name}.pkl").write_bytes(pickle.dumps(clip, protocol=4))
        (root / "annotations" / "keypoints2d" / f"{name}.pkl").write_bytes(
            pickle.dumps({"timestamps": stamps[cut] - stamps[cut][0]}, protocol=4)
        )
        names.append(name)
    with open(root / "annotations" / "splits" / "crossmodal_train.txt", "a") as f:
        f.write("".join(f"{name}\n" for name in names))
    (root / "BENCH").write_text("built by bench/scale.py\n")
    return root


def subset(root: Path, fraction: float, out: Path) -> tuple[Path, int, int]:
    """A raw folder of the first `fraction` of the pieces and all their dances (links to `root`'s files)."""
    listed, music = split_lists(root)
    kept = set(music[: max(1, round(fraction * len(music)))])
    sequences = [n for n in listed if n.split("_")[4] in kept]
    shutil.rmtree(out, ignore_errors=True)
    (out / "annotations" / "splits").mkdir(parents=True)
    for name in ("motions", "keypoints2d"):
        (out / "annotations" / name).symlink_to((root / "annotations" / name).resolve())
    (out / "audio").symlink_to((root / "audio").resolve())
    (out / "annotations" / "splits" / "crossmodal_train.txt").write_text("".join(f"{n}\n" for n in sequences))
    shutil.copy(root / "annotations" / "ignore_list.txt", out / "annotations" / "ignore_list.txt")
    return out, len(kept), len(sequences)


def run(command: list[str]) -> tuple[float, float]:
    """Seconds and peak resident memory (GB, the process and its children together) of `command`."""
    began = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    watched, peak = psutil.Process(process.pid), 0
    while process.poll() is None:
        try:
            tree = [watched, *watched.children(recursive=True)]
            peak = max(peak, sum(p.memory_info().rss for p in tree if p.is_running()))
        except psutil.Error:
            pass
        time.sleep(0.1)
    seconds = time.perf_counter() - began
    if process.returncode:
        raise SystemExit(f"{' '.join(command)} failed:\n{process.stderr.read()[-2000:]}")
    return seconds, peak / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("data/bench/scale"))
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    args = parser.parse_args()
    root = build(args.out / "full")
    mdlt = [sys.executable, "-m", "mdlt.cli"]
    rows = []
    for fraction in sorted(args.fractions):
        raw, pieces, sequences = subset(root, fraction, args.out / f"raw-{fraction:g}")
        tables = args.out / f"tables-{fraction:g}"
        tables.mkdir(parents=True, exist_ok=True)
        features = run([*mdlt, "features", "--raw", str(raw), "--out", str(tables / "features.parquet"), "--jobs", "0"])
        retarget = run(
            [
                *mdlt,
                "retarget",
                "--raw",
                str(raw),
                "--out",
                str(tables / "angles.parquet"),
                "--dancers-out",
                str(tables / "dancers.parquet"),
            ]
        )
        rows.append((fraction, pieces, sequences, features, retarget))
        print(
            f"{fraction:g}: {pieces} pieces, {sequences} sequences: features {features[0]:.0f} s "
            f"({features[1]:.2f} GB), retarget {retarget[0]:.0f} s ({retarget[1]:.2f} GB)",
            flush=True,
        )
    *_, (_, pieces, sequences, features, retarget) = rows
    print(f"\n{psutil.cpu_count()} cores; per piece and per sequence over the largest size's (1 = linear):")
    print(
        "| share | pieces | sequences | features s | per piece / whole's | GB "
        "| retarget s | per sequence / whole's | GB |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for fraction, p, s, (f_s, f_gb), (r_s, r_gb) in rows:
        print(
            f"| {fraction:g} | {p} | {s} | {f_s:.0f} | {f_s / p / (features[0] / pieces):.2f} | {f_gb:.2f} "
            f"| {r_s:.0f} | {r_s / s / (retarget[0] / sequences):.2f} | {r_gb:.2f} |"
        )
    met = features[0] <= 600 and retarget[0] <= 300 and max(max(r[3][1], r[4][1]) for r in rows) <= 4
    print(
        "targets (features <= 600 s, retarget <= 300 s, peak <= 4 GB at the largest size): "
        + ("met" if met else "NOT met")
    )


if __name__ == "__main__":
    main()
