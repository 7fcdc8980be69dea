"""DVC stage `evaluate@<variant>-<fold>`: score a fold's best checkpoint and the baselines (SPEC §6).

The arguments are those of `mdlt evaluate` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("evaluate")
