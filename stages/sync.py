"""DVC stage `sync`: pair audio feature frames with retargeted poses into data/pairs/<dataset>.parquet,
and with the other dances' poses into data/pairs/<dataset>.dancers.parquet.

The arguments are those of `mdlt sync` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("sync")
