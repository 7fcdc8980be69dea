"""DVC stage `features`: the 438 raw audio features of every piece -> data/features/<dataset>.parquet.

The arguments are those of `mdlt features --raw` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("features")
