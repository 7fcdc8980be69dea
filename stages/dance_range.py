"""DVC stage `dance_range@<variant>-<fold>`: how far a fold's best checkpoint dances on other music (mdlt.dance_range).

The arguments are those of `mdlt dance-range` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("dance_range")
