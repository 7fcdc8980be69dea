"""Writing files so that a reader never sees a half-written one."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

_UMASK = os.umask(0)
os.umask(_UMASK)  # reading the umask means setting it: put it straight back


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is renamed onto `path`, else removed.

    Parent folders are created. The rename is atomic on one file system, so a killed writer leaves
    either the old file or none, never a partial one that DVC or a user would take as complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    tmp.chmod(0o666 & ~_UMASK)  # mkstemp makes it private; give it the permissions open() would
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


# Marks a folder as written (whole) by mdlt, so that it may be replaced whole again.
OUTPUT_MARKER = ".mdlt-output"


@contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield an empty temporary folder beside `path`; on success it replaces `path` whole.

    On any error (or interruption) the temporary folder is removed and `path` is left as it was,
    so a folder that exists is always complete. `path` is only replaced when it is absent, empty or
    written by mdlt (it holds `OUTPUT_MARKER`, which every folder written here gets): anything else,
    such as the working directory or a folder of the user's files, is refused before any work.
    """
    path = Path(path).expanduser().resolve()
    if path.exists() and (not path.is_dir() or (any(path.iterdir()) and not (path / OUTPUT_MARKER).is_file())):
        raise ValueError(
            f"{path}: exists and was not written by mdlt (no {OUTPUT_MARKER} in it); refusing to "
            "replace it: give a new or empty folder"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    tmp.chmod(0o777 & ~_UMASK)  # mkdtemp makes it private; give it the permissions mkdir would
    try:
        yield tmp
        (tmp / OUTPUT_MARKER).write_text("written by mdlt, which replaces this folder whole when it writes it again\n")
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def check_outputs(inputs: dict[str, str | Path | None], outputs: dict[str, str | Path | None]) -> None:
    """ValueError, before any work, when an output path is one of the inputs or another output, or
    could not be written: a folder, or a path under a file or an unwritable folder.

    Keys name the paths for the message (e.g. "--out", "the checkpoint"); None values are skipped.
    Paths are compared after resolving links and `..`, so `./a/../x.wav` is `x.wav`.
    """
    resolved_in = {Path(p).expanduser().resolve(): name for name, p in inputs.items() if p is not None}
    seen: dict[Path, str] = {}
    for name, path in outputs.items():
        if path is None:
            continue
        target = Path(path).expanduser().resolve()
        if target in resolved_in:
            raise ValueError(f"{path}: {name} is {resolved_in[target]}; refusing to overwrite an input")
        if target in seen:
            raise ValueError(f"{path}: {name} and {seen[target]} are the same file; give each its own path")
        seen[target] = name
        check_writable(path, name)


def check_output_folder(folder: str | Path, name: str, inputs: dict[str, str | Path]) -> None:
    """ValueError, before any work, when an output folder that is rewritten whole would hold an input:
    it is one of `inputs` (named by the keys), or one lies inside it; or it is a file."""
    target = Path(folder).expanduser().resolve()
    if target.exists() and not target.is_dir():
        raise ValueError(f"{folder}: {name} is a file, not a folder")
    for what, path in inputs.items():
        source = Path(path).expanduser().resolve()
        if source == target or target in source.parents:
            raise ValueError(f"{folder}: {name} holds {what} ({path}); refusing to write over an input")


def check_suffix(path: str | Path, suffixes: tuple[str, ...], what: str) -> Path:
    """`path` if its suffix is one of `suffixes` (checked before any work is done); ValueError else."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise ValueError(f"{path}: {what} must end in {' or '.join(suffixes)}")
    return path


def check_writable(path: str | Path, name: str = "the output") -> None:
    """ValueError unless a file could be written at `path` (its missing parent folders created)."""
    target = Path(path).expanduser().resolve()
    if target.is_dir():
        raise ValueError(f"{path}: {name} is a folder; give a file path")
    folder = target.parent
    while not folder.exists():  # the nearest existing ancestor is where the parents would be made
        folder = folder.parent
    if not folder.is_dir():
        raise ValueError(f"{path}: {name} cannot be written: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{path}: {name} cannot be written: no write permission in {folder}")
