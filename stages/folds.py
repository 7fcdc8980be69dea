"""DVC stage `folds`: the cross-validation folds of `protocol` over the paired tracks.

The arguments are those of `mdlt folds` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("folds")
