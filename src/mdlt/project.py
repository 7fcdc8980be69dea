"""params.yaml, the one source of configuration, read once into a typed, frozen tree.

This is the only module that reads params: `ProjectConfig.load` reads the file and checks every
section at once, so that a wrong key or value anywhere in it is an error before any work, even in a
section no stage that is about to run reads (the `params` stage of dvc.yaml runs it on every change of
params.yaml: without it, a misspelt key in a cached stage's section would be silently ignored). The
commands build the tree once and hand each library function its own section's dataclass; those
dataclasses hold the defaults, which match params.yaml (tests/test_bad_params.py checks both).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from mdlt.audio import CHUNK_SECONDS, FeatureConfig, check_chunk_seconds
from mdlt.config import DATASETS, read_section
from mdlt.dance import DanceConfig
from mdlt.data.download import AistppSource, DataSource, PhantomDanceSource
from mdlt.data.fetch import FetchConfig
from mdlt.data.other_music import OtherMusicConfig
from mdlt.data.synthetic import SynthConfig
from mdlt.deploy import DeployConfig
from mdlt.evaluate import EvalConfig
from mdlt.folds import PROTOCOLS, FoldsConfig
from mdlt.models import VARIANTS, MambaConfig, TransformerConfig, read_model_config
from mdlt.report import ReportConfig
from mdlt.retarget import RetargetConfig
from mdlt.robot import RobotConfig
from mdlt.train import TrainConfig
from mdlt.workers import resolve_jobs

SECTIONS = (
    "dataset",
    "protocol",
    "data",
    "features",
    "retarget",
    "robot",
    "folds",
    "model",
    "train",
    "deploy",
    "dance",
    "evaluate",
    "other_music",
    "report",
)
SOURCES: dict[str, type] = {"synthetic": SynthConfig, "aistpp": AistppSource, "phantomdance": PhantomDanceSource}
FEATURE_RUN_KEYS = ("jobs", "chunk_seconds")  # keys of `features:` that say how the recipe runs, not what it computes
DEFAULT_FPS = {"synthetic": 60.0, "aistpp": 60.0, "phantomdance": 30.0}  # features.fps (PhantomDance: the paper's)


def load_params(path: str | Path = "params.yaml") -> dict[str, Any]:
    """The parameters file as a dict; FileNotFoundError/ValueError name the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such parameters file")
    try:
        params = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML: {err}") from err
    if not isinstance(params, dict):
        raise ValueError(f"{path}: expected a mapping at the top level")
    dataset = params.get("dataset")
    if dataset not in DATASETS:
        raise ValueError(f"{path}: dataset must be one of {', '.join(DATASETS)}, got {dataset!r}")
    return params


@dataclass(frozen=True)
class ProjectConfig:
    """Every section of params.yaml, typed; the defaults are params.yaml's."""

    dataset: str = "synthetic"  # the data set the pipeline runs on
    protocol: str = "aistpp-all"  # the cross-validation protocol (folds.py)
    sources: dict[str, DataSource] = field(  # data.<dataset>: where each data set comes from
        default_factory=lambda: {name: source() for name, source in SOURCES.items()}
    )
    recipes: dict[str, FeatureConfig] = field(  # features: the recipe at each data set's fps
        default_factory=lambda: {name: FeatureConfig(fps=fps) for name, fps in DEFAULT_FPS.items()}
    )
    feature_jobs: int = 0  # features.jobs: worker processes (0 = all cores)
    feature_chunk_seconds: float = CHUNK_SECONDS  # features.chunk_seconds: longer pieces go in chunks
    retarget: RetargetConfig = RetargetConfig()
    robot: RobotConfig = RobotConfig()
    folds: FoldsConfig = FoldsConfig()
    models: dict[str, TransformerConfig | MambaConfig] = field(  # model.<variant>
        default_factory=lambda: {variant: config_cls() for variant, (config_cls, _) in VARIANTS.items()}
    )
    train: TrainConfig = TrainConfig()
    train_folds: tuple[int, ...] = (0, 1, 2)  # train.folds: the folds the pipeline trains
    train_seeds: tuple[int, ...] = (0, 1)  # train.seeds: a run per seed, per variant and fold
    deploy: DeployConfig = DeployConfig()
    dance: DanceConfig = DanceConfig()
    evaluate: EvalConfig = EvalConfig()
    other_music: OtherMusicConfig = OtherMusicConfig()
    report: ReportConfig = ReportConfig()

    @property
    def data(self) -> DataSource:
        """The chosen data set's source."""
        return self.sources[self.dataset]

    @property
    def features(self) -> FeatureConfig:
        """The feature recipe at the chosen data set's fps."""
        return self.recipes[self.dataset]

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> ProjectConfig:
        """Read and check all of `params` (load_params' dict; a missing section takes the defaults);
        ValueError names the first bad key."""
        _check_keys(params, SECTIONS, "unknown top-level key(s)")
        dataset, protocol = params.get("dataset", cls.dataset), params.get("protocol", cls.protocol)
        if dataset not in DATASETS:
            raise ValueError(f"params.yaml: dataset must be one of {', '.join(DATASETS)}, got {dataset!r}")
        if protocol not in PROTOCOLS:
            raise ValueError(f"params.yaml: protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
        data = _mapping(params, "data")
        _check_keys(data, DATASETS, "data: unknown data set(s)")
        features = _mapping(params, "features")
        models = _mapping(params, "model")
        _check_keys(models, VARIANTS, "model: unknown variant(s)")
        train = _mapping(params, "train")
        train_folds = _numbers(train, "folds", cls.train_folds, "fold numbers")
        train_seeds = _numbers(train, "seeds", cls.train_seeds, "seeds")
        if len(set(train_seeds)) < len(train_seeds):
            raise ValueError(f"params.yaml: train.seeds lists a seed twice: {train_seeds}")
        if "seed" in train:
            raise ValueError("params.yaml: train.seed: the seeds are train.seeds, a list (a run per seed)")
        feature_jobs = features.get("jobs", 0)
        resolve_jobs(feature_jobs, "params.yaml: features.jobs")  # checks it
        return cls(
            dataset=dataset,
            protocol=protocol,
            sources={name: _source(name, data.get(name)) for name in DATASETS},  # all of them, for typos
            recipes=_recipes(features, dataset),
            feature_jobs=feature_jobs,
            feature_chunk_seconds=check_chunk_seconds(
                features.get("chunk_seconds", CHUNK_SECONDS), "params.yaml: features.chunk_seconds"
            ),
            retarget=read_section(RetargetConfig, params.get("retarget"), "retarget"),
            robot=read_section(RobotConfig, params.get("robot"), "robot"),
            folds=read_section(FoldsConfig, params.get("folds"), "folds"),
            models={variant: read_model_config(variant, models.get(variant)) for variant in VARIANTS},
            train=read_section(TrainConfig, train, "train", ignore=("folds", "seeds")),
            train_folds=train_folds,
            train_seeds=train_seeds,
            deploy=read_section(DeployConfig, params.get("deploy"), "deploy"),
            dance=read_section(DanceConfig, params.get("dance"), "dance"),
            evaluate=read_section(EvalConfig, params.get("evaluate"), "evaluate"),
            other_music=read_section(OtherMusicConfig, params.get("other_music"), "other_music"),
            report=read_section(ReportConfig, params.get("report"), "report"),
        )

    @classmethod
    def load(cls, path: str | Path = "params.yaml", required: bool = True) -> ProjectConfig:
        """The tree of the parameters file at `path`; without the file, the defaults unless `required`.

        Relative paths in it (data sources, the SMPL folder) are relative to the file's folder, as they
        are for `dvc repro`, wherever the command runs.
        """
        path = Path(path)
        if not required and not path.is_file():
            return cls()
        config = cls.from_params(load_params(path))
        base = path.parent

        def rebased(value: Any) -> Any:
            return value if value is None or Path(value).is_absolute() else base / value

        sources = {
            name: dataclasses.replace(
                source,
                **{
                    f.name: rebased(getattr(source, f.name))
                    for f in dataclasses.fields(source)
                    if f.name in ("root", "archive", "download_dir", "manifest")
                },
            )
            for name, source in config.sources.items()
        }
        smpl = config.retarget.smpl_model_dir
        retarget = dataclasses.replace(config.retarget, smpl_model_dir=None if smpl is None else str(rebased(smpl)))
        return dataclasses.replace(config, sources=sources, retarget=retarget)


def _mapping(params: dict[str, Any], key: str) -> dict[str, Any]:
    """params[key] as a mapping ({} when absent)."""
    value = params.get(key)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValueError(f"params.yaml: {key} must be a mapping, got {value!r}")
    return value


def _numbers(section: dict[str, Any], key: str, default: tuple[int, ...], what: str) -> tuple[int, ...]:
    """train.<key>: a non-empty list of integers >= 0 (`default` when absent)."""
    values = section.get(key, list(default))
    if (
        not isinstance(values, list)
        or not values
        or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in values)
    ):
        raise ValueError(f"params.yaml: train.{key} must be a non-empty list of {what} (integers >= 0), got {values!r}")
    return tuple(values)


def _check_keys(values: dict[str, Any], known: Any, what: str) -> None:
    unknown = sorted(set(values) - set(known), key=str)
    if unknown:
        raise ValueError(f"params.yaml: {what} {', '.join(map(str, unknown))}; known: {', '.join(known)}")


def _source(dataset: str, values: Any) -> DataSource:
    """`data.<dataset>`: its dataclass, read with the section's own conventions."""
    where = f"data.{dataset}"
    if values is not None and not isinstance(values, dict):
        raise ValueError(f"params.yaml: {where} must be a mapping, got {values!r}")
    values = dict(values or {})
    if dataset == "synthetic":  # one number for `seconds` is the same minimum and maximum
        if isinstance(values.get("seconds"), (int, float)) and not isinstance(values["seconds"], bool):
            values["seconds"] = [values["seconds"]] * 2
    if dataset == "aistpp":  # the retry settings sit beside the rest; a remote gives `file`, `mirrors` or both
        if "fetch" in values:
            raise ValueError(
                "params.yaml: data.aistpp: unknown key(s) fetch; the retry settings (retries, "
                "backoff_s, timeout_s) sit in data.aistpp itself"
            )
        values["fetch"] = {f.name: values.pop(f.name) for f in dataclasses.fields(FetchConfig) if f.name in values}
        for name in ("annotations", "music"):
            given = values.get(name) or {}
            default = dataclasses.asdict(getattr(AistppSource, name))
            values[name] = {**default, **given} if isinstance(given, dict) else given
    return read_section(SOURCES[dataset], values, where)


def _recipes(features: dict[str, Any], dataset: str) -> dict[str, FeatureConfig]:
    """`features:` as the recipe of every data set: `fps` is one number or a mapping data set -> fps
    (where the mapping leaves a data set out, its default; the chosen one must be there)."""
    values = {key: value for key, value in features.items() if key not in FEATURE_RUN_KEYS}
    fps = values.pop("fps", None)
    if isinstance(fps, dict):
        _check_keys(fps, DATASETS, "features.fps: unknown data set(s)")
        if dataset not in fps:
            raise ValueError(f"params.yaml: features.fps has no entry for data set {dataset!r} (has {sorted(fps)})")
        by_dataset = {**DEFAULT_FPS, **fps}
    else:
        by_dataset = {name: default if fps is None else fps for name, default in DEFAULT_FPS.items()}
    return {
        name: read_section(FeatureConfig, {**values, "fps": by_dataset[name]}, "features", ignore=FEATURE_RUN_KEYS)
        for name in DATASETS
    }
