"""Bench: peak memory of `mdlt features` on a long song, and chunked against whole-piece features.

Makes a song of --minutes (44.1 kHz stereo WAV, from bench/dance.py's generator), runs
`mdlt features SONG --jobs 1` in a child process and prints its wall time and peak resident set size
(its VmHWM). Then, on the song's first --compare-minutes, compares the features computed
in chunks of `features.chunk_seconds` (60 s) with the recipe on the whole piece at once (one chunk, as
pieces up to twice chunk_seconds are computed): the largest difference per feature block, relative to
the block's range, and whether the beat frames are the same.

    .venv/bin/python bench/features_memory.py [--minutes 60] [--compare-minutes 10]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dance import FEATURE_GROUPS, make_song  # noqa: E402

from mdlt.audio import CHUNK_SECONDS, FeatureConfig, features_from_signal, load_audio  # noqa: E402

# `mdlt features ARGS`, then the process's own peak resident set (VmHWM, kB). Not the child's ru_maxrss:
# Linux counts in it the parent's memory at the fork, and the parent holds the song.
MEASURED = """import sys
from mdlt.cli import main
main(["features", *sys.argv[1:]])
print([line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM")][0])
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--compare-minutes", type=float, default=10.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        song = make_song(Path(tmp) / "song.wav", args.minutes)
        start = time.perf_counter()
        child = subprocess.run(
            [
                sys.executable,
                "-c",
                MEASURED,
                str(song),
                "--out",
                f"{tmp}/f.parquet",
                "--jobs",
                "1",
                "--params",
                f"{tmp}/none.yaml",
            ],
            check=True,
            stderr=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            text=True,
        )
        wall = time.perf_counter() - start
        peak_gb = int(child.stdout.split()[-1]) * 1024 / 1e9
        print(
            f"mdlt features, {args.minutes:g} min of 44.1 kHz stereo, one process: {wall:.0f} s, "
            f"peak resident {peak_gb:.2f} GB"
        )

        config = FeatureConfig()
        y = load_audio(song, config)[: int(args.compare_minutes * 60 * config.sample_rate)]
    chunked = features_from_signal(y, config, CHUNK_SECONDS)
    whole = features_from_signal(y, config, chunk_seconds=len(y) / config.sample_rate)
    print(
        f"first {args.compare_minutes:g} min in chunks of {CHUNK_SECONDS:g} s against the whole piece at once "
        f"(largest difference / the block's range):"
    )
    for name, (a, b) in FEATURE_GROUPS.items():
        if name == "beat":
            print(
                f"  beat      : same frames: {np.array_equal(chunked[:, a], whole[:, a])} "
                f"({int(whole[:, a].sum())} beats)"
            )
            continue
        error = np.abs(chunked[:, a:b] - whole[:, a:b]).max() / np.ptp(whole[:, a:b])
        print(f"  {name:10s}: {error:.1e}")


if __name__ == "__main__":
    main()
