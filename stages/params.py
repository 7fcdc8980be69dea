"""DVC stage `params`: check every section of params.yaml (unknown keys, wrong types) before any work.

The arguments are those of `mdlt check-params` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("params")
