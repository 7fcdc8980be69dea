"""Archives that cannot harm the machine: `SafeArchive` opens a zip or tar archive and refuses it whole
if any entry could land outside the target folder (absolute paths, `..`, drive letters, backslashes),
is anything but a regular file or folder (symbolic and hard links, devices, FIFOs), is encrypted or
listed twice, or would expand like a compression bomb.
"""

from __future__ import annotations

import contextlib
import re
import shutil
import stat
import tarfile
import zipfile
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path, PurePosixPath

from tqdm import tqdm

# A compression bomb expands a small archive into gigabytes. Real data compresses a few times at most
# (float arrays, WAV, JSON of numbers: under 20x); an entry of more than 64 MiB that expands more than
# 200x is refused before anything is extracted.
BOMB_MIN_BYTES = 64 << 20
BOMB_RATIO = 200
_CORRUPT = (zipfile.BadZipFile, tarfile.TarError, EOFError, zlib.error)  # what damaged archive data raises
_CHUNK_BYTES = 1 << 20  # copy in 1 MiB pieces


class UnsafeArchiveError(ValueError):
    """An archive holds an entry that could escape the target folder or is not a plain file."""


def _checked_name(raw: str, archive: Path) -> str:
    """The entry name as a relative POSIX path; UnsafeArchiveError if it could leave the target."""

    def refuse(why: str) -> UnsafeArchiveError:
        return UnsafeArchiveError(f"{archive}: refused: entry {raw!r} {why}")

    if "\x00" in raw or "\\" in raw:
        raise refuse("has a NUL or backslash in its name")
    if raw.startswith("/") or re.match(r"^[A-Za-z]:", raw):
        raise refuse("is an absolute path")
    parts = [p for p in PurePosixPath(raw).parts if p != "."]
    if ".." in parts:
        raise refuse("points outside the target folder (..)")
    return "/".join(parts)


class SafeArchive:
    """A zip or tar archive, every entry checked on opening; use as a context manager.

    `files` maps each regular file's name (a relative POSIX path) to its size in bytes.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such archive")
        self.files: dict[str, int] = {}
        self._zip: zipfile.ZipFile | None = None
        self._tar: tarfile.TarFile | None = None
        self._members: dict[str, zipfile.ZipInfo | tarfile.TarInfo] = {}
        try:
            if zipfile.is_zipfile(self.path):
                self._zip = zipfile.ZipFile(self.path)
                self._scan_zip()
            elif tarfile.is_tarfile(self.path):
                self._tar = tarfile.open(self.path, "r:*")
                self._scan_tar()
            else:
                raise ValueError(f"{self.path}: neither a zip nor a tar archive")
        except (zipfile.BadZipFile, tarfile.TarError, EOFError, OSError) as err:
            self.close()
            raise ValueError(f"{self.path}: unreadable archive ({type(err).__name__}: {err})") from err
        except BaseException:
            self.close()
            raise

    def _add(self, raw: str, member: zipfile.ZipInfo | tarfile.TarInfo, size: int | None) -> None:
        name = _checked_name(raw, self.path)
        if name in self._members:
            raise UnsafeArchiveError(f"{self.path}: refused: entry {raw!r} is listed twice")
        self._members[name] = member
        if size is not None:
            self.files[name] = size

    def _scan_zip(self) -> None:
        assert self._zip is not None
        for info in self._zip.infolist():
            mode = info.external_attr >> 16
            kind = stat.S_IFMT(mode)
            if info.flag_bits & 0x1:
                raise UnsafeArchiveError(f"{self.path}: refused: entry {info.filename!r} is encrypted")
            if stat.S_ISLNK(mode):
                raise UnsafeArchiveError(f"{self.path}: refused: entry {info.filename!r} is a symbolic link")
            if kind not in (0, stat.S_IFREG, stat.S_IFDIR):
                raise UnsafeArchiveError(f"{self.path}: refused: entry {info.filename!r} is not a regular file")
            if info.file_size > BOMB_MIN_BYTES and info.file_size > BOMB_RATIO * max(info.compress_size, 1):
                raise UnsafeArchiveError(
                    f"{self.path}: refused: entry {info.filename!r} expands "
                    f"{info.file_size / max(info.compress_size, 1):.0f}x "
                    f"({info.compress_size} bytes to {info.file_size}), a compression bomb"
                )
            self._add(info.filename, info, None if info.is_dir() else info.file_size)

    def _scan_tar(self) -> None:
        assert self._tar is not None
        packed = self.path.stat().st_size
        unpacked = 0
        for member in self._tar.getmembers():
            unpacked += member.size if member.isreg() else 0
            if unpacked > BOMB_MIN_BYTES and unpacked > BOMB_RATIO * packed:
                raise UnsafeArchiveError(
                    f"{self.path}: refused: its files expand past {BOMB_RATIO}x the archive's "
                    f"{packed} bytes, a compression bomb"
                )
            if member.issym() or member.islnk():
                raise UnsafeArchiveError(
                    f"{self.path}: refused: entry {member.name!r} is a link (to {member.linkname!r})"
                )
            if not (member.isreg() or member.isdir()):
                raise UnsafeArchiveError(f"{self.path}: refused: entry {member.name!r} is not a regular file")
            self._add(member.name, member, member.size if member.isreg() else None)

    def __enter__(self) -> SafeArchive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for handle in (self._zip, self._tar):
            if handle is not None:
                handle.close()

    @contextlib.contextmanager
    def open(self, name: str) -> Iterator:
        """A binary stream of the file `name` (a zip entry's CRC is checked as it is read)."""
        member = self._members[name]
        if self._zip is not None:
            with self._zip.open(member) as stream:  # type: ignore[arg-type]
                yield stream
        else:
            assert self._tar is not None
            stream = self._tar.extractfile(member)  # type: ignore[arg-type]
            assert stream is not None
            with stream:
                yield stream

    def extract(self, names: Iterable[str], dest: str | Path, strip: str = "") -> list[Path]:
        """Write the files `names` under `dest`, each without the leading folder `strip`.

        Refuses (UnsafeArchiveError) any target outside `dest`; ValueError if a file is not in the
        archive, its data is corrupt or the disk has too little space.
        """
        dest = Path(dest)
        names = list(names)
        missing = [n for n in names if n not in self.files]
        if missing:
            raise ValueError(f"{self.path}: no file {missing[0]!r} in the archive ({len(missing)} missing)")
        needed = sum(self.files[n] for n in names)
        dest.mkdir(parents=True, exist_ok=True)
        free = shutil.disk_usage(dest).free
        if needed > free:
            raise ValueError(
                f"{dest}: extracting {self.path.name} needs {needed / 1e9:.2f} GB, {free / 1e9:.2f} GB free"
            )
        root = dest.resolve()
        written = []
        for name in names:
            if not name.startswith(strip):
                raise ValueError(f"{self.path}: {name!r} is not under {strip!r}")
            target = (dest / name[len(strip) :]).resolve()
            if root not in target.parents:
                raise UnsafeArchiveError(f"{self.path}: refused: {name!r} would be written outside {dest}")
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                with self.open(name) as stream, open(target, "wb") as out:
                    shutil.copyfileobj(stream, out, _CHUNK_BYTES)
            except _CORRUPT as err:
                raise ValueError(f"{self.path}: entry {name!r} is corrupt ({type(err).__name__}: {err})") from err
            written.append(target)
        return written

    def test(self, progress: bool = False) -> None:
        """Read every file through to its end, so that corrupt data (bad CRC, truncation) shows now."""
        bar = tqdm(self.files, desc=f"checking {self.path.name}", unit="file", disable=not progress, leave=False)
        for name in bar:
            try:
                with self.open(name) as stream:
                    while stream.read(_CHUNK_BYTES):
                        pass
            except _CORRUPT as err:
                raise ValueError(f"{self.path}: entry {name!r} is corrupt ({type(err).__name__}: {err})") from err


def check_archive(path: str | Path, progress: bool = False) -> None:
    """Accept `path` only as a readable, safe zip or tar archive whose every file reads intact."""
    with SafeArchive(path) as archive:
        archive.test(progress)
