"""DVC stage `other_music`: synthesise the clips unlike the embedded generator's music (mdlt.data.other_music).

The arguments are those of `mdlt synth-other` (src/mdlt/cli/), which this runs.
"""

from mdlt.cli import stage

if __name__ == "__main__":
    stage("other_music")
