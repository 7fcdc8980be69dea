"""DVC stage `download`: bring the selected data set into data/raw/<dataset>/.

The arguments are those of `mdlt download` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("download")
