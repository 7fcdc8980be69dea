"""The typed reader of configuration mappings: a frozen dataclass from a mapping, every key and value checked.

`mdlt.project` reads params.yaml with it, section by section; `mdlt.checkpoint` reads a checkpoint's
stored model configuration with it.
"""

from __future__ import annotations

import math
from dataclasses import fields, is_dataclass
from pathlib import Path
from types import UnionType
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

DATASETS = ("synthetic", "aistpp", "phantomdance")
T = TypeVar("T")


def read_section(cls: type[T], values: Any, where: str, ignore: tuple[str, ...] = ()) -> T:
    """The frozen dataclass `cls` from the params.yaml mapping at `where` (None = all defaults).

    Every key must be a field of `cls` (or in `ignore`, keys another part of the project reads) and
    every value of the field's type: ValueError names the key. Lists become tuples, whole numbers
    become floats where a float is asked for, and nested dataclass fields are read the same way.
    """
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ValueError(f"params.yaml: {where} must be a mapping, got {values!r}")
    hints = get_type_hints(cls)
    known = [f.name for f in fields(cls) if f.init]
    unknown = sorted(set(values) - set(known) - set(ignore), key=str)
    if unknown:
        raise ValueError(
            f"params.yaml: {where}: unknown key(s) {', '.join(map(str, unknown))}; "
            f"known: {', '.join(sorted([*known, *ignore]))}"
        )
    typed = {name: _typed(values[name], hints[name], f"{where}.{name}") for name in known if name in values}
    try:
        return cls(**typed)
    except ValueError as err:  # a section's own check; name where it is, unless it does
        if str(err).startswith("params.yaml"):
            raise
        raise ValueError(f"params.yaml: {where}: {err}") from err


def _typed(value: Any, hint: Any, key: str) -> Any:
    """`value` as type `hint`, or ValueError naming `key`; no lossy conversions (3.5 for an int)."""
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, UnionType):
        if value is None and type(None) in args:
            return None
        errors = {}
        for option in (a for a in args if a is not type(None)):
            try:
                return _typed(value, option, key)
            except ValueError as err:
                errors[option] = err
        # A mapping was meant for the dataclass option: its error says what is wrong inside it.
        meant = [o for o in errors if is_dataclass(o)] if isinstance(value, dict) else []
        raise errors[meant[0] if meant else next(iter(errors))]
    if is_dataclass(hint):
        return read_section(hint, value, key)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"params.yaml: {key} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_typed(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ValueError(f"params.yaml: {key} must be a list of {len(args)}, got {value!r}")
        return tuple(_typed(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"params.yaml: {key} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"params.yaml: {key} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, str):  # YAML 1.1 reads 1e-4 (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"params.yaml: {key} must be a finite number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"params.yaml: {key} must be a string, got {value!r}")
        return value
    if hint is Path:
        if not isinstance(value, (str, Path)) or not str(value):
            raise ValueError(f"params.yaml: {key} must be a path, got {value!r}")
        return Path(value).expanduser()
    return value  # Any and the like: the dataclass checks it
