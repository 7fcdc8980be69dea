"""The robot's side of a dance: the one deployment chain (`chain`) and its steps (`steps`)."""

from mdlt.deploy.chain import STEPS, DeployConfig, Deployed, LiveChain, deploy, deploy_piece, music_beats
from mdlt.deploy.steps import WideningConfig, dance_spread

__all__ = [
    "STEPS",
    "DeployConfig",
    "Deployed",
    "LiveChain",
    "WideningConfig",
    "dance_spread",
    "deploy",
    "deploy_piece",
    "music_beats",
]
