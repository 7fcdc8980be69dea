"""The two MDLT variants (SPEC §5), built from the `model.<variant>` section of params.yaml."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from mdlt.config import read_section
from mdlt.models.mamba import MambaConfig, MDLTMamba
from mdlt.models.transformer import MDLTTransformer, TransformerConfig

VARIANTS: dict[str, tuple[type, type[nn.Module]]] = {
    "transformer": (TransformerConfig, MDLTTransformer),
    "mamba": (MambaConfig, MDLTMamba),
}

__all__ = [
    "VARIANTS",
    "MambaConfig",
    "MDLTMamba",
    "MDLTTransformer",
    "TransformerConfig",
    "build_model",
    "read_model_config",
    "count_parameters",
    "resolve_device",
]


def _check_variant(variant: str) -> None:
    if variant not in VARIANTS:
        raise ValueError(f"unknown model variant {variant!r}; expected one of {', '.join(VARIANTS)}")


def read_model_config(variant: str, values: dict[str, Any]) -> TransformerConfig | MambaConfig:
    """The variant's config from a mapping: params.yaml's `model.<variant>` (mdlt.project) or a checkpoint's
    stored config; ValueError names unknown keys and wrong types."""
    _check_variant(variant)
    return read_section(VARIANTS[variant][0], values, f"model.{variant}")


def build_model(variant: str, config: TransformerConfig | MambaConfig | None = None) -> nn.Module:
    """A freshly initialised model of the variant (params.yaml's configuration by default)."""
    _check_variant(variant)
    config_cls, model_cls = VARIANTS[variant]
    return model_cls(config if config is not None else config_cls())


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """`auto` = cuda if available else cpu; `cpu`, `cuda`, `cuda:N` as given (ValueError if unavailable)."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except RuntimeError as err:
        raise ValueError(f"device must be auto, cpu, cuda or cuda:N, got {device!r}") from err
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} asked for, but CUDA is not available here")
    return resolved
