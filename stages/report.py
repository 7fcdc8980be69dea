"""DVC stage `report`: aggregate every fold's evaluation into reports/ (SPEC §6).

The arguments are those of `mdlt report` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("report")
