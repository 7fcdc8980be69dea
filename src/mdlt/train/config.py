"""`params.yaml: train` as a typed config, and which of its settings a resumed run may change."""

from __future__ import annotations

from dataclasses import dataclass, field

from mdlt.models.transformer import check_generation

# Settings that may change between a run and its continuation (they do not change what it learns).
RESUMABLE_CHANGES = ("steps", "eval_every", "device", "threads", "val_threads", "log_every", "loss_smoothing")


PRECISIONS = ("float32", "bfloat16")


@dataclass(frozen=True)
class VariantWeights:
    """A loss weight per model variant (`params.yaml: train.swing_weight`): each variant's training
    window differs (MDLT-T 20 frames, MDLT-M 120), and so does the size of a term measured over it.
    A variant left out of the mapping keeps its default (= params.yaml)."""

    transformer: float = 0.0  # MDLT-T (the paper: 0)
    mamba: float = 0.0  # MDLT-M (the paper: 0)

    def __post_init__(self) -> None:
        for variant in ("transformer", "mamba"):
            value = getattr(self, variant)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value:
                raise ValueError(f"params.yaml: train.swing_weight.{variant} must be >= 0, got {value!r}")

    def of(self, variant: str) -> float:
        """The weight for `variant` (transformer or mamba)."""
        return getattr(self, variant)


@dataclass(frozen=True)
class TrainConfig:
    """`params.yaml: train` (less `folds`, which the pipeline fans out over); defaults = params.yaml."""

    steps: int = 250  # optimisation steps (the paper: 250 000)
    eval_every: int = 125  # validate (generate the select and test tracks) every this many steps
    batch_size: int = 16  # windows per step (the paper: 16)
    lr: float = 1e-4  # Adam learning rate (the paper: 1e-4)
    seed: int = 0  # model initialisation, window draws and dropout
    device: str = "auto"  # auto (cuda if available), cpu, cuda or cuda:N
    threads: int = 1  # CPU threads for torch while training (`make repro`: one run per core); 0 = all
    val_threads: int = 1  # CPU threads while generating for validation: its steps are small, and
    # more threads slow them down (5-50x when the machine is shared)
    rollout_passes: int = 3  # 1 = teacher forcing (the paper); n > 1: the pose input is the model's own
    # poses after n - 1 parallel rollout passes (see module docstring)
    rollout_dropout: bool = False  # the rollout passes with dropout, as the step (slower); False: as generation
    precision: str = "float32"  # float32 (the paper), or bfloat16: the model's matrix products in bfloat16
    # (torch.autocast) while weights, optimiser and loss stay float32
    pose_offset: float = 0.7  # std (rad) of one random offset per window added to the pose INPUT (the
    # drift of a free run): the model learns to pull back to the music
    tempogram_dropout: float = 0.0  # share of training windows whose tempogram is replaced by a constant
    # (see module docstring; 0 = the paper)
    velocity_weight: float = 100.0  # weight of the loss on frame-to-frame changes (module docstring; 0 = the paper)
    swing_weight: VariantWeights = field(default_factory=VariantWeights)
    # per variant: weight of the loss on each window's per-joint spread
    # (module docstring; 0 = the paper)
    start_at_pose: bool = True  # a fresh model outputs the training mean pose (module docstring; False = the paper)
    val_generation: str = "crossfade"  # MDLT-T's generation in validation, which picks best.pt (the paper: sliding)
    log_every: int = 10  # steps between logged (smoothed) training losses
    loss_smoothing: float = 0.9  # exponential smoothing of the logged training loss

    def __post_init__(self) -> None:
        for key in ("steps", "eval_every", "batch_size", "log_every"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"params.yaml: train.{key} must be a positive integer, got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"params.yaml: train.seed must be an integer >= 0, got {self.seed!r}")
        if not isinstance(self.lr, (int, float)) or not self.lr > 0:
            raise ValueError(f"params.yaml: train.lr must be positive, got {self.lr!r}")
        if not isinstance(self.rollout_passes, int) or self.rollout_passes < 1:
            raise ValueError(
                f"params.yaml: train.rollout_passes must be a positive integer, got {self.rollout_passes!r}"
            )
        if not 0 <= self.pose_offset:
            raise ValueError(f"params.yaml: train.pose_offset must be >= 0, got {self.pose_offset!r}")
        if not isinstance(self.tempogram_dropout, (int, float)) or not 0 <= self.tempogram_dropout < 1:
            raise ValueError(f"params.yaml: train.tempogram_dropout must be in [0, 1), got {self.tempogram_dropout!r}")
        if not isinstance(self.velocity_weight, (int, float)) or not 0 <= self.velocity_weight:
            raise ValueError(f"params.yaml: train.velocity_weight must be >= 0, got {self.velocity_weight!r}")
        if not isinstance(self.swing_weight, VariantWeights):
            raise ValueError(
                f"params.yaml: train.swing_weight must map transformer and mamba to weights, got {self.swing_weight!r}"
            )
        if not 0 <= self.loss_smoothing < 1:
            raise ValueError(f"params.yaml: train.loss_smoothing must be in [0, 1), got {self.loss_smoothing!r}")
        for key in ("threads", "val_threads"):
            if not isinstance(getattr(self, key), int) or getattr(self, key) < 0:
                raise ValueError(f"params.yaml: train.{key} must be an integer >= 0, got {getattr(self, key)!r}")
        for key in ("start_at_pose", "rollout_dropout"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"params.yaml: train.{key} must be true or false, got {getattr(self, key)!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(
                f"params.yaml: train.precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}"
            )
        check_generation(self.val_generation, 2, "params.yaml: train.val_generation")
