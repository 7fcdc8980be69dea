"""DVC stage `train@<variant>-<fold>`: train one variant on one fold into data/models/<variant>-<fold>/.

The arguments are those of `mdlt train` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("train")
