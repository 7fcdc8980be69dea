"""The whole of params.yaml as one typed, frozen tree of the modules' config dataclasses.

Each module reads its own section (`config.read_section`); `ProjectConfig.from_params` reads them all
at once, so that a wrong key or value anywhere in the file is an error before any work, even in a
section no stage that is about to run reads. The `params` stage of dvc.yaml runs it on every change of
params.yaml: without it, a misspelt key in a cached stage's section would be silently ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mdlt.audio import CHUNK_SECONDS, FeatureConfig, check_chunk_seconds
from mdlt.config import DATASETS, section
from mdlt.dance import DanceConfig
from mdlt.data.download import AistppSource, PhantomDanceSource
from mdlt.data.synthetic import SynthConfig
from mdlt.evaluate import EvalConfig
from mdlt.folds import PROTOCOLS, FoldsConfig
from mdlt.models import VARIANTS, MambaConfig, TransformerConfig, config_from_params
from mdlt.report import ReportConfig
from mdlt.retarget import RetargetConfig
from mdlt.robot import RobotConfig
from mdlt.train import TrainConfig
from mdlt.workers import resolve_jobs

SECTIONS = ("dataset", "protocol", "data", "features", "retarget", "robot", "folds", "model", "train",
            "dance", "evaluate", "report")


@dataclass(frozen=True)
class ProjectConfig:
    """Every section of params.yaml, typed (defaults: the dataclasses', which match params.yaml)."""

    dataset: str                                  # the data set the pipeline runs on
    protocol: str                                 # the cross-validation protocol (folds.py)
    data: SynthConfig | AistppSource | PhantomDanceSource  # where `dataset` comes from
    features: FeatureConfig                       # the feature recipe at `dataset`'s fps
    feature_jobs: int                             # features.jobs: worker processes (0 = all cores)
    feature_chunk_seconds: float                  # features.chunk_seconds: longer pieces go in chunks
    retarget: RetargetConfig
    robot: RobotConfig
    folds: FoldsConfig
    models: dict[str, TransformerConfig | MambaConfig]  # by variant
    train: TrainConfig
    train_folds: tuple[int, ...]                  # train.folds: the folds the pipeline trains
    dance: DanceConfig
    evaluate: EvalConfig
    report: ReportConfig

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> "ProjectConfig":
        """Read and check all of `params` (load_params' dict); ValueError names the first bad key."""
        unknown = sorted(set(params) - set(SECTIONS), key=str)
        if unknown:
            raise ValueError(f"params.yaml: unknown top-level key(s) {', '.join(map(str, unknown))}; "
                             f"known: {', '.join(SECTIONS)}")
        if params.get("protocol") not in PROTOCOLS:
            raise ValueError(f"params.yaml: protocol must be one of {', '.join(PROTOCOLS)}, "
                             f"got {params.get('protocol')!r}")
        sources = {"synthetic": SynthConfig.from_params, "aistpp": AistppSource.from_params,
                   "phantomdance": PhantomDanceSource.from_params}
        data = section(params, "data")
        unknown = sorted(set(data) - set(DATASETS), key=str)
        if unknown:
            raise ValueError(f"params.yaml: data: unknown data set(s) {', '.join(map(str, unknown))}; "
                             f"known: {', '.join(DATASETS)}")
        read_sources = {name: sources[name](data.get(name) or {}) for name in DATASETS}  # all, for typos
        features = section(params, "features")
        if isinstance(features.get("fps"), dict):
            unknown = sorted(set(features["fps"]) - set(DATASETS), key=str)
            if unknown:
                raise ValueError(f"params.yaml: features.fps: unknown data set(s) {', '.join(map(str, unknown))}; "
                                 f"known: {', '.join(DATASETS)}")
            for name in features["fps"]:  # every data set's recipe, not only the chosen one's
                FeatureConfig.from_params(features, name)
        resolve_jobs(features.get("jobs"), "params.yaml: features.jobs")  # checks it
        chunk_seconds = check_chunk_seconds(features.get("chunk_seconds", CHUNK_SECONDS),
                                            "params.yaml: features.chunk_seconds")
        models = section(params, "model")
        unknown = sorted(set(models) - set(VARIANTS), key=str)
        if unknown:
            raise ValueError(f"params.yaml: model: unknown variant(s) {', '.join(map(str, unknown))}; "
                             f"known: {', '.join(VARIANTS)}")
        train = section(params, "train")
        train_folds = train.get("folds")
        if (not isinstance(train_folds, list) or not train_folds
                or not all(isinstance(f, int) and not isinstance(f, bool) and f >= 0 for f in train_folds)):
            raise ValueError(f"params.yaml: train.folds must be a non-empty list of fold numbers, got {train_folds!r}")
        return cls(
            dataset=params["dataset"], protocol=params["protocol"], data=read_sources[params["dataset"]],
            features=FeatureConfig.from_params(features, params["dataset"]),
            feature_jobs=features.get("jobs", 0), feature_chunk_seconds=chunk_seconds,
            retarget=RetargetConfig.from_params(params), robot=RobotConfig.from_params(params),
            folds=FoldsConfig.from_params(params.get("folds") or {}),
            models={variant: config_from_params(variant, models.get(variant) or {}) for variant in VARIANTS},
            train=TrainConfig.from_params(train), train_folds=tuple(train_folds),
            dance=DanceConfig.from_params(params), evaluate=EvalConfig.from_params(params.get("evaluate") or {}),
            report=ReportConfig.from_params(params.get("report") or {}),
        )
