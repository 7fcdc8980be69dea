"""DVC stage `retarget`: the right arm of every track's dance as UR3 joint angles, data/angles/<dataset>.parquet,
and of the music pieces' other dances, data/angles/<dataset>.dancers.parquet.

The arguments are those of `mdlt retarget --raw` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("retarget")
