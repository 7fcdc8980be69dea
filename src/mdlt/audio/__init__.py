"""Audio: files in, the 438 features per frame out, and the normaliser that scales them for the models.

files.py        reading audio (any format, rate, channels) checked, mono, resampled as it is read
recipe.py       `FeatureConfig` and the recipe of SPEC §3, in chunks of bounded memory
table.py        the features of many files in worker processes: the `features` table
normaliser.py   per-column min–max scaling, fitted on training pieces only
"""

from mdlt.audio.files import BadAudioError, check_finite, load_audio, read_blocks
from mdlt.audio.normaliser import Normaliser
from mdlt.audio.recipe import (
    CHUNK_SECONDS,
    FeatureConfig,
    check_chunk_seconds,
    features_from_signal,
    margin_frames,
    with_weak_edge_beats,
)
from mdlt.audio.table import SkippedAudioWarning, extract_features, features_table, write_features
from mdlt.data.schema import FEATURE_COLUMNS

__all__ = [
    "CHUNK_SECONDS",
    "FEATURE_COLUMNS",
    "BadAudioError",
    "FeatureConfig",
    "Normaliser",
    "SkippedAudioWarning",
    "check_chunk_seconds",
    "check_finite",
    "extract_features",
    "features_from_signal",
    "features_table",
    "load_audio",
    "margin_frames",
    "read_blocks",
    "with_weak_edge_beats",
    "write_features",
]
