"""Downloads and archives that cannot harm the machine or leave half-written files behind.

* `fetch` downloads one file from a list of mirrors tried in order: resumable (HTTP Range, the
  partial bytes live in `<file>.part` and never under the final name), with retries and exponential
  backoff after a broken transfer, a progress bar, and size + SHA-256 verification against a
  manifest (`Manifest`): a file's figures are recorded on its first download and enforced on every
  later one. An unreachable mirror (no server, no network) is skipped at once, so offline the call
  fails within seconds.
* The archives downloaded are opened by `mdlt.data.archive.SafeArchive`, which refuses harmful ones.
* `mdlt.fileio.atomic_dir` builds a folder beside its destination and moves it into place only when complete.
"""

from __future__ import annotations

import hashlib
import http.client
import json
import os
import re
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from tqdm import tqdm

from mdlt.fileio import atomic_path

_CHUNK_BYTES = 1 << 20  # read and hash in 1 MiB pieces
_USER_AGENT = "mdlt-fetch/1"


class DownloadError(FileNotFoundError):
    """No mirror delivered a verified copy of a file; the message lists what each mirror did."""


class ChecksumError(ValueError):
    """A file's size or SHA-256 differs from the one recorded in the manifest."""


@dataclass(frozen=True)
class FetchConfig:
    """How hard to try (defaults match params.yaml `data.aistpp`)."""

    retries: int = 4  # further attempts per mirror after a transfer breaks off or the server errs (5xx)
    backoff_s: float = 1.0  # wait before retry k (k = 0, 1, ...): backoff_s * 2**k seconds
    timeout_s: float = 20.0  # socket timeout for connecting and for each read

    def __post_init__(self) -> None:
        if not (isinstance(self.retries, int) and self.retries >= 0):
            raise ValueError(f"retries must be a whole number >= 0, got {self.retries!r}")
        if not (isinstance(self.backoff_s, (int, float)) and self.backoff_s >= 0):
            raise ValueError(f"backoff_s must be a number >= 0, got {self.backoff_s!r}")
        if not (isinstance(self.timeout_s, (int, float)) and self.timeout_s > 0):
            raise ValueError(f"timeout_s must be a number > 0, got {self.timeout_s!r}")


@dataclass(frozen=True)
class Remote:
    """A file to download: its name (on disk and in the manifest) and the addresses that serve it."""

    file: str
    mirrors: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.mirrors:
            raise ValueError(f"{self.file}: no mirrors given")
        if "/" in self.file or "\\" in self.file or self.file in ("", ".", ".."):
            raise ValueError(f"{self.file!r}: a download's file name must be a plain name")


def sha256_of(path: str | Path, progress: bool = False) -> str:
    """Hex SHA-256 of a file, read in pieces."""
    path = Path(path)
    digest = hashlib.sha256()
    with (
        open(path, "rb") as handle,
        tqdm(
            total=path.stat().st_size,
            unit="B",
            unit_scale=True,
            unit_divisor=1024,
            desc=f"sha256 {path.name}",
            disable=not progress,
            leave=False,
        ) as bar,
    ):
        for block in iter(lambda: handle.read(_CHUNK_BYTES), b""):
            digest.update(block)
            bar.update(len(block))
    return digest.hexdigest()


class Manifest:
    """Sizes and SHA-256 sums of downloaded files, kept in a JSON file committed with the project.

    The first verified download of a file records its figures (trust on first use: commit the
    manifest afterwards); every later download or reuse of that file must match them.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.entries: dict[str, dict] = {}
        if self.path.is_file():
            try:
                entries = json.loads(self.path.read_text() or "{}")
            except json.JSONDecodeError as err:
                raise ValueError(f"{self.path}: not valid JSON: {err}") from err
            if not isinstance(entries, dict) or not all(
                isinstance(e, dict) and isinstance(e.get("bytes"), int) and isinstance(e.get("sha256"), str)
                for e in entries.values()
            ):
                raise ValueError(f"{self.path}: expected {{file: {{bytes, sha256, ...}}}}")
            self.entries = entries

    def expected_bytes(self, name: str) -> int | None:
        entry = self.entries.get(name)
        return entry["bytes"] if entry else None

    def verify(self, name: str, path: Path, source: str, progress: bool = False) -> None:
        """Check `path` against the entry for `name`, or record it when there is none yet."""
        size, digest = path.stat().st_size, sha256_of(path, progress)
        entry = self.entries.get(name)
        if entry is None:
            self.entries[name] = {
                "bytes": size,
                "sha256": digest,
                "source": source,
                "recorded": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            }
            with atomic_path(self.path) as tmp:
                tmp.write_text(json.dumps(self.entries, indent=2, sort_keys=True) + "\n")
        elif (size, digest) != (entry["bytes"], entry["sha256"]):
            raise ChecksumError(
                f"{path}: checksum mismatch for {name}: {size} bytes, sha256 {digest}; "
                f"{self.path} records {entry['bytes']} bytes, sha256 {entry['sha256']}"
            )


# ----------------------------------------------------------------------------------------------
# Downloading


class _Unreachable(Exception):
    """No connection to the mirror at all: skip it without retrying."""


class _Refused(Exception):
    """The mirror answered but will not serve the file (404, 403, wrong size): skip it."""


class _Broken(Exception):
    """The transfer broke off or the server failed (5xx): retry, resuming from the bytes we have."""


_CONTENT_RANGE = re.compile(r"bytes (\d+)-(\d+)/(\d+|\*)")


def _transfer(url: str, part: Path, expected: int | None, config: FetchConfig, desc: str, progress: bool) -> None:
    """One attempt: append the missing bytes of `url` to `part` (creating it when absent)."""
    offset = part.stat().st_size if part.exists() else 0
    if expected is not None and offset > expected:
        part.unlink()  # longer than the file can be: not a prefix of it
        offset = 0
    headers = {"User-Agent": _USER_AGENT}
    if offset:
        headers["Range"] = f"bytes={offset}-"
    try:
        response = urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=config.timeout_s)
    except urllib.error.HTTPError as err:
        if err.code == 416 and offset and offset == expected:
            return  # we already hold every byte; the checksum decides
        if err.code == 416:
            part.unlink(missing_ok=True)
            raise _Broken(f"HTTP 416 for a resume at byte {offset}; starting over") from err
        if err.code >= 500 or err.code in (408, 429):
            raise _Broken(f"HTTP {err.code} {err.reason}") from err
        raise _Refused(f"HTTP {err.code} {err.reason}") from err
    except (urllib.error.URLError, OSError, http.client.HTTPException) as err:
        reason = getattr(err, "reason", err)
        raise _Unreachable(f"cannot connect ({reason})") from err

    with response:
        if response.status == 206:
            match = _CONTENT_RANGE.fullmatch(response.headers.get("Content-Range", ""))
            if match is None or int(match[1]) != offset:
                part.unlink(missing_ok=True)
                raise _Broken(f"bad Content-Range {response.headers.get('Content-Range')!r}; starting over")
            total = int(match[3]) if match[3] != "*" else None
        else:  # 200: the server sends the whole file (it ignored or was not asked for a range)
            offset = 0
            length = response.headers.get("Content-Length")
            total = int(length) if length and length.isdigit() else None
        if expected is not None and total is not None and total != expected:
            raise _Refused(f"serves {total} bytes, the manifest records {expected}")
        mode = "ab" if offset else "wb"
        try:
            with (
                open(part, mode) as out,
                tqdm(
                    total=total,
                    initial=offset,
                    unit="B",
                    unit_scale=True,
                    unit_divisor=1024,
                    desc=desc,
                    disable=not progress,
                    leave=False,
                ) as bar,
            ):
                for block in iter(lambda: response.read(_CHUNK_BYTES), b""):
                    out.write(block)
                    bar.update(len(block))
        except (OSError, http.client.HTTPException) as err:  # reset, timeout, IncompleteRead
            raise _Broken(f"transfer broke off at byte {part.stat().st_size} ({type(err).__name__}: {err})") from err
    size = part.stat().st_size
    if total is not None and size != total:
        raise _Broken(f"transfer ended at byte {size} of {total}")


def _from_mirror(url: str, part: Path, expected: int | None, config: FetchConfig, desc: str, progress: bool) -> None:
    """Download `url` into `part`, retrying broken transfers with exponential backoff."""
    for attempt in range(config.retries + 1):
        try:
            _transfer(url, part, expected, config, desc, progress)
            return
        except _Unreachable:
            if attempt == 0:
                raise  # nothing listens there: the next mirror, not a retry
            error: Exception = _Broken("connection lost")
        except _Broken as err:
            error = err
        if attempt == config.retries:
            raise _Broken(f"{error} (gave up after {config.retries + 1} attempts)")
        time.sleep(config.backoff_s * 2**attempt)


def fetch(
    remote: Remote,
    dest_dir: str | Path,
    manifest: Manifest,
    config: FetchConfig = FetchConfig(),
    *,
    check: Callable[[Path], None] | None = None,
    hint: str = "",
    progress: bool = True,
) -> Path:
    """`dest_dir/remote.file`, downloaded from the first mirror that delivers a verified copy.

    A file already at that path (an earlier download, or one the user put there) is verified and
    used. A download is verified against `manifest`; on its first download, `check` (e.g.
    `check_archive`) must accept it before its figures are recorded. Raises DownloadError naming
    every mirror and what went wrong there, followed by `hint`; ChecksumError when a file already in
    place does not match the manifest.
    """
    dest_dir = Path(dest_dir)
    final = dest_dir / remote.file
    if final.is_file():
        if remote.file not in manifest.entries and check is not None:
            check(final)
        manifest.verify(remote.file, final, source=str(final), progress=progress)
        return final
    dest_dir.mkdir(parents=True, exist_ok=True)
    part = final.with_name(final.name + ".part")
    failures = []
    for url in remote.mirrors:
        try:
            _from_mirror(url, part, manifest.expected_bytes(remote.file), config, remote.file, progress)
            if remote.file not in manifest.entries and check is not None:
                check(part)
            manifest.verify(remote.file, part, source=url, progress=progress)
        except (_Unreachable, _Refused, _Broken) as err:
            failures.append(f"  {url}: {err}")
            continue
        except ValueError as err:  # checksum mismatch or a broken archive: never keep those bytes
            part.unlink(missing_ok=True)
            failures.append(f"  {url}: refused: {err}")
            continue
        os.replace(part, final)
        return final
    kept = f"\n{part} keeps the bytes received so far; the next run resumes from them." if part.exists() else ""
    raise DownloadError(
        f"could not download {remote.file} into {dest_dir}:\n"
        + "\n".join(failures)
        + kept
        + (f"\n{hint}" if hint else "")
    )


def default_download_dir() -> Path:
    """Where downloads are kept unless params say otherwise: $XDG_CACHE_HOME/mdlt or ~/.cache/mdlt."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mdlt"
