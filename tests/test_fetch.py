"""Acquisition of real data: downloads from a real loopback HTTP server, safe archives, local copies.

The server (127.0.0.1, a thread started by each test and stopped after it) serves archives built from
the real AIST++ sample in ../shared/data plus generated music, and can cut a transfer, answer 404 or
503, ignore Range requests and serve corrupted bytes.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import socket
import stat
import tarfile
import threading
import time
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from mdlt.cli import main
from mdlt.data import safe_pickle
from mdlt.data.aistpp import AistppLayout, load_motion, validate_release
from mdlt.data.archive import SafeArchive, UnsafeArchiveError, check_archive
from mdlt.data.dataset import list_tracks, load_track_motion
from mdlt.data.download import AistppSource, PhantomDanceSource, acquire, download_aistpp, import_phantomdance
from mdlt.data.fetch import ChecksumError, DownloadError, FetchConfig, Manifest, Remote, fetch, sha256_of
from mdlt.project import ProjectConfig

FAST = FetchConfig(retries=2, backoff_s=0.01, timeout_s=5.0)
# The sample's sequences with motion files; the split lists of the test release name only these.
SEQUENCES = {
    "crossmodal_train.txt": ["gBR_sBM_cAll_d04_mBR2_ch08", "gBR_sBM_cAll_d06_mBR2_ch06", "gJS_sBM_cAll_d03_mJS2_ch07"],
    "crossmodal_test.txt": ["gJS_sFM_cAll_d02_mJS4_ch09"],
}
SELECTED = {
    "mBR2": "gBR_sBM_cAll_d04_mBR2_ch08",
    "mJS2": "gJS_sBM_cAll_d03_mJS2_ch07",
    "mJS4": "gJS_sFM_cAll_d02_mJS4_ch09",
}


# ----------------------------------------------------------------------------------------------
# A release laid out like AIST++, built from the real sample


@pytest.fixture(scope="module")
def release(aistpp_sample: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Real annotation files, split lists naming the four sampled sequences, generated music."""
    root = tmp_path_factory.mktemp("release") / "aistpp"
    shutil.copytree(aistpp_sample / "annotations", root / "annotations", ignore=shutil.ignore_patterns("keypoints3d"))
    for path in [root, *root.rglob("*")]:  # the shared copy is read-only; this one is the test's
        path.chmod(0o755 if path.is_dir() else 0o644)
    splits = root / "annotations" / "splits"
    for path in splits.iterdir():
        path.unlink()
    for name, sequences in SEQUENCES.items():
        (splits / name).write_text("".join(f"{s}\n" for s in sequences))
    (root / "audio").mkdir()
    sr = 22050
    for k, music_id in enumerate(SELECTED):
        t = np.arange(int(2.0 * sr)) / sr
        sf.write(
            root / "audio" / f"{music_id}.wav", 0.3 * np.sin(2 * np.pi * (220 + 110 * k) * t), sr, subtype="PCM_16"
        )
    return root


def source(dataset: str, values: dict):
    """The `data.<dataset>` section `values` as `mdlt.project` reads it from params.yaml."""
    return ProjectConfig.from_params({"data": {dataset: values}}).sources[dataset]


def _zip(path: Path, files: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in files.items():
            archive.writestr(name, data)
    return path


@pytest.fixture(scope="module")
def archives(release: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """The two official archives in their layouts: aist_plusplus_final/... and wav/<music_id>.wav."""
    out = tmp_path_factory.mktemp("archives")
    ann = {
        f"aist_plusplus_final/{p.relative_to(release / 'annotations')}": p.read_bytes()
        for p in sorted((release / "annotations").rglob("*"))
        if p.is_file()
    }
    music = {f"wav/{p.name}": p.read_bytes() for p in sorted((release / "audio").iterdir())}
    return {
        "fullset.zip": _zip(out / "fullset.zip", ann).read_bytes(),
        "wav.zip": _zip(out / "wav.zip", music).read_bytes(),
    }


# ----------------------------------------------------------------------------------------------
# The loopback server


@dataclass
class Served:
    body: bytes
    cut_at: int | None = None  # the next `cuts` responses stop after this many bytes of the file
    cuts: int = 0
    fail: int = 0  # the next `fail` requests get 503
    ignore_range: bool = False


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.routes: dict[str, Served] = {}
        self.requests: list[tuple[str, str | None]] = []

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}{path}"


class _Handler(BaseHTTPRequestHandler):
    timeout = 5  # bounded: a stuck client cannot hold a server thread

    def log_message(self, *args: object) -> None:
        pass

    def do_GET(self) -> None:
        server: _Server = self.server  # type: ignore[assignment]
        rng = self.headers.get("Range")
        server.requests.append((self.path, rng))
        served = server.routes.get(self.path)
        if served is None:
            self.send_error(404)
            return
        if served.fail:
            served.fail -= 1
            self.send_error(503)
            return
        start = int(rng.removeprefix("bytes=").rstrip("-")) if rng and not served.ignore_range else 0
        body = served.body
        if start >= len(body) and start:
            self.send_error(416)
            return
        self.send_response(206 if start else 200)
        if start:
            self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
        self.send_header("Content-Length", str(len(body) - start))
        self.end_headers()
        end = len(body)
        if served.cuts and served.cut_at is not None and served.cut_at > start:
            served.cuts -= 1
            end = served.cut_at
        self.wfile.write(body[start:end])
        self.close_connection = True


@pytest.fixture
def server() -> Iterator[_Server]:
    srv = _Server()
    thread = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()
    thread.join(timeout=5)


def _payload(n: int = 300_000) -> bytes:
    return np.random.default_rng(7).integers(0, 256, n, dtype=np.uint8).tobytes()


def sha256_of_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# ----------------------------------------------------------------------------------------------
# Downloads


def test_full_download_of_aistpp_gives_the_selected_pairs(
    server: _Server, archives: dict[str, bytes], release: Path, tmp_path: Path
) -> None:
    for name, body in archives.items():
        server.routes[f"/{name}"] = Served(body)
    source = AistppSource(
        download_dir=tmp_path / "downloads",
        manifest=tmp_path / "manifests" / "downloads.json",
        annotations=Remote("aistpp_fullset.zip", (server.url("/fullset.zip"),)),
        music=Remote("aistdancedb_wav.zip", (server.url("/wav.zip"),)),
        fetch=FAST,
    )
    out = download_aistpp(source, tmp_path / "raw" / "aistpp", progress=False)

    tracks = list_tracks("aistpp", out)
    assert {t.track: t.motion_path.stem for t in tracks} == SELECTED
    for track in tracks:  # the motions are the release's own bytes, read by the pipeline's reader
        original = release / "annotations" / "motions" / track.motion_path.name
        assert track.motion_path.read_bytes() == original.read_bytes()
        assert track.audio_path.read_bytes() == (release / "audio" / f"{track.track}.wav").read_bytes()
    mbr2 = load_track_motion("aistpp", tracks[0])
    assert mbr2.n_frames == 576 and mbr2.timestamps is not None and mbr2.fps == pytest.approx(60.0, abs=1e-3)
    # Manifest: recorded on this first download, with the served bytes' figures.
    manifest = json.loads(source.manifest.read_text())
    assert manifest["aistpp_fullset.zip"]["bytes"] == len(archives["fullset.zip"])
    assert manifest["aistdancedb_wav.zip"]["sha256"] == sha256_of(tmp_path / "downloads" / "aistdancedb_wav.zip")
    assert not list((tmp_path / "downloads").glob("*.part"))
    assert sorted(p.name for p in (tmp_path / "raw").iterdir()) == ["aistpp"]  # no temporary folders left
    summary = json.loads((out / "aistpp.json").read_text())
    assert summary["source"]["aistpp_fullset.zip"]["sha256"] == manifest["aistpp_fullset.zip"]["sha256"]

    # A second run uses the verified files in place: no request reaches the server.
    served = len(server.requests)
    download_aistpp(source, tmp_path / "raw" / "aistpp", progress=False)
    assert len(server.requests) == served


def _get(server: _Server, tmp_path: Path, *paths: str, config: FetchConfig = FAST, check=None) -> Path:
    """Fetch blob.bin from `paths` on the server (mirrors, in order) into tmp_path, manifest tmp_path/m.json."""
    remote = Remote("blob.bin", tuple(server.url(p) for p in paths))
    return fetch(remote, tmp_path, Manifest(tmp_path / "m.json"), config, check=check, progress=False)


def _record(tmp_path: Path, body: bytes) -> None:
    """A manifest that already records `body` as blob.bin."""
    (tmp_path / "m.json").write_text(json.dumps({"blob.bin": {"bytes": len(body), "sha256": sha256_of_bytes(body)}}))


def test_transfer_cut_midway_is_resumed_with_a_range_request(server: _Server, tmp_path: Path) -> None:
    body = _payload()
    server.routes["/blob"] = Served(body, cut_at=100_000, cuts=1)
    assert _get(server, tmp_path, "/blob").read_bytes() == body
    assert server.requests == [("/blob", None), ("/blob", "bytes=100000-")]


def test_interrupted_download_leaves_only_a_part_file_and_the_next_run_resumes(server: _Server, tmp_path: Path) -> None:
    body = _payload()
    server.routes["/blob"] = Served(body, cut_at=120_000, cuts=1)
    with pytest.raises(DownloadError, match=r"transfer ended at byte 120000 of 300000"):
        _get(server, tmp_path, "/blob", config=FetchConfig(retries=0, backoff_s=0.0, timeout_s=5.0))
    assert not (tmp_path / "blob.bin").exists()  # a partial file never looks complete
    assert (tmp_path / "blob.bin.part").stat().st_size == 120_000
    assert _get(server, tmp_path, "/blob").read_bytes() == body
    assert server.requests[-1] == ("/blob", "bytes=120000-")


def test_server_that_ignores_range_restarts_the_file(server: _Server, tmp_path: Path) -> None:
    body = _payload()
    server.routes["/blob"] = Served(body, cut_at=50_000, cuts=1, ignore_range=True)
    assert _get(server, tmp_path, "/blob").read_bytes() == body  # not the first 50 000 bytes twice


def test_server_errors_are_retried_with_backoff(server: _Server, tmp_path: Path) -> None:
    body = _payload(1000)
    server.routes["/blob"] = Served(body, fail=2)
    config = FetchConfig(retries=2, backoff_s=0.05, timeout_s=5.0)
    start = time.monotonic()
    assert _get(server, tmp_path, "/blob", config=config).read_bytes() == body and len(server.requests) == 3
    assert time.monotonic() - start >= 0.05 + 0.1  # waited 0.05 s, then 0.1 s
    server.routes["/blob"].fail = 3
    (tmp_path / "blob.bin").unlink()
    with pytest.raises(DownloadError, match=r"HTTP 503.*gave up after 3 attempts"):
        _get(server, tmp_path, "/blob", config=config)


def test_first_mirror_404_then_second_mirror_serves(server: _Server, tmp_path: Path) -> None:
    body = _payload(5000)
    server.routes["/mirror2/blob"] = Served(body)
    assert _get(server, tmp_path, "/mirror1/blob", "/mirror2/blob").read_bytes() == body
    assert [p for p, _ in server.requests] == ["/mirror1/blob", "/mirror2/blob"]  # 404 is not retried


def test_corrupted_download_is_refused_and_not_left_in_place(server: _Server, tmp_path: Path) -> None:
    body = _payload()
    _record(tmp_path, body)
    corrupt = bytearray(body)
    corrupt[1234] ^= 0xFF
    server.routes["/bad"] = Served(bytes(corrupt))
    with pytest.raises(DownloadError, match=r"/bad: refused: .*checksum mismatch for blob\.bin"):
        _get(server, tmp_path, "/bad")
    assert not (tmp_path / "blob.bin").exists() and not (tmp_path / "blob.bin.part").exists()
    # With a good mirror after the corrupt one, the good copy is taken.
    server.routes["/good"] = Served(body)
    assert _get(server, tmp_path, "/bad", "/good").read_bytes() == body
    # A wrong size is refused before a byte is written.
    server.routes["/short"] = Served(body[:-10])
    (tmp_path / "blob.bin").unlink()
    with pytest.raises(DownloadError, match=r"serves 299990 bytes, the manifest records 300000"):
        _get(server, tmp_path, "/short")
    assert not (tmp_path / "blob.bin.part").exists()


def test_a_corrupt_archive_on_first_download_is_not_recorded(
    server: _Server, archives: dict[str, bytes], tmp_path: Path
) -> None:
    damaged = bytearray(archives["wav.zip"])
    damaged[len(damaged) // 3] ^= 0xFF  # inside a member's data: its CRC no longer matches
    server.routes["/wav.zip"] = Served(bytes(damaged))
    with pytest.raises(DownloadError, match=r"refused: .*corrupt"):
        _get(server, tmp_path, "/wav.zip", check=check_archive)
    assert not (tmp_path / "m.json").exists() and not list(tmp_path.glob("blob.bin*"))


def test_a_hostile_archive_is_refused_on_download_and_not_kept(server: _Server, tmp_path: Path) -> None:
    server.routes["/a.zip"] = Served(_zip(tmp_path / "src.zip", {"../../evil.txt": b"x"}).read_bytes())
    with pytest.raises(DownloadError, match=r"refused: .*points outside"):
        _get(server, tmp_path, "/a.zip", check=check_archive)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src.zip"]  # no download, no manifest entry


def test_a_file_already_in_the_download_folder_is_verified_and_used(server: _Server, tmp_path: Path) -> None:
    body = _payload(2000)
    (tmp_path / "blob.bin").write_bytes(body)
    _record(tmp_path, body)
    assert _get(server, tmp_path, "/nothing").read_bytes() == body
    assert server.requests == []
    (tmp_path / "blob.bin").write_bytes(body[::-1])
    with pytest.raises(ChecksumError, match=r"blob\.bin: checksum mismatch"):
        _get(server, tmp_path, "/nothing")


def _closed_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_no_server_fails_within_seconds_saying_what_to_download_and_where(tmp_path: Path) -> None:
    port = _closed_port()
    params = {
        "download_dir": str(tmp_path / "downloads"),
        "manifest": str(tmp_path / "m.json"),
        "annotations": {"mirrors": [f"http://127.0.0.1:{port}/fullset.zip", f"http://127.0.0.1:{port}/m2/fullset.zip"]},
        "retries": 4,
        "backoff_s": 2.0,  # an unreachable mirror is not retried, so this never applies
    }
    start = time.monotonic()
    with pytest.raises(DownloadError) as caught:
        acquire(source("aistpp", params), tmp_path / "raw" / "aistpp", progress=False)
    assert time.monotonic() - start < 5.0
    message = str(caught.value)
    assert f"http://127.0.0.1:{port}/fullset.zip: cannot connect" in message
    assert f"save it as {tmp_path / 'downloads' / 'aistpp_fullset.zip'}" in message
    assert "data.aistpp.root" in message
    assert not (tmp_path / "raw" / "aistpp").exists()


# ----------------------------------------------------------------------------------------------
# Safe archives


def _zip_with_symlink(path: Path) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data/ok.txt", b"fine")
        link = zipfile.ZipInfo("data/passwd")
        link.external_attr = (stat.S_IFLNK | 0o777) << 16
        archive.writestr(link, "/etc/passwd")
    return path


def _tar(path: Path, entries: list[tarfile.TarInfo]) -> Path:
    with tarfile.open(path, "w:gz") as archive:
        for info in entries:
            data = b"x" * info.size if info.isreg() else None
            archive.addfile(info, io.BytesIO(data) if data is not None else None)
    return path


def _info(name: str, kind: bytes = tarfile.REGTYPE, linkname: str = "") -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type, info.linkname, info.size = kind, linkname, 3 if kind == tarfile.REGTYPE else 0
    return info


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda p: _zip(p / "a.zip", {"ok.txt": b"1", "../evil.txt": b"2"}), r"'\.\./evil\.txt' points outside"),
        (lambda p: _zip(p / "a.zip", {"data/../../evil.txt": b"2"}), r"points outside the target folder"),
        (lambda p: _zip(p / "a.zip", {"/etc/evil": b"2"}), r"'/etc/evil' is an absolute path"),
        (lambda p: _zip(p / "a.zip", {"..\\evil.txt": b"2"}), r"backslash"),
        (lambda p: _zip_with_symlink(p / "a.zip"), r"'data/passwd' is a symbolic link"),
        (lambda p: _tar(p / "a.tgz", [_info("ok"), _info("../evil")]), r"'\.\./evil' points outside"),
        (lambda p: _tar(p / "a.tgz", [_info("lnk", tarfile.SYMTYPE, "/etc/passwd")]), r"'lnk' is a link \(to '/etc/"),
        (lambda p: _tar(p / "a.tgz", [_info("ok"), _info("hard", tarfile.LNKTYPE, "ok")]), r"'hard' is a link"),
        (lambda p: _tar(p / "a.tgz", [_info("fifo", tarfile.FIFOTYPE)]), r"'fifo' is not a regular file"),
        (lambda p: _tar(p / "a.tgz", [_info("x"), _info("./x")]), r"'\./x' is listed twice"),
    ],
)
def test_hostile_archives_are_refused_whole(tmp_path: Path, build, message: str) -> None:
    archive = build(tmp_path)
    target = tmp_path / "target"
    with pytest.raises(UnsafeArchiveError, match=message):
        with SafeArchive(archive) as opened:
            opened.extract(list(opened.files), target)
    assert not target.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [archive.name]  # nothing written anywhere


def _payload_file(tmp_path: Path) -> Path:
    path = tmp_path / "noise.bin"
    path.write_bytes(_payload(1000))
    return path


def test_safe_archive_extracts_files_under_a_stripped_prefix(tmp_path: Path) -> None:
    archive = _zip(tmp_path / "a.zip", {"top/": b"", "top/a/x.txt": b"x", "top/b.txt": b"bb"})
    with SafeArchive(archive) as opened:
        assert opened.files == {"top/a/x.txt": 1, "top/b.txt": 2}
        opened.extract(["top/a/x.txt", "top/b.txt"], tmp_path / "out", strip="top/")
    assert (tmp_path / "out" / "a" / "x.txt").read_bytes() == b"x"
    assert (tmp_path / "out" / "b.txt").read_bytes() == b"bb"
    with pytest.raises(ValueError, match=r"neither a zip nor a tar"):
        SafeArchive(_payload_file(tmp_path))


# ----------------------------------------------------------------------------------------------
# Local copies


def test_local_aistpp_root_is_checked_and_trimmed(release: Path, tmp_path: Path) -> None:
    out = acquire(source("aistpp", {"root": str(release)}), tmp_path / "raw", progress=False)
    pairs = AistppLayout(out).pairs()
    assert {p.music_id: p.sequence for p in pairs} == SELECTED
    motions = sorted(p.name for p in (out / "annotations" / "motions").iterdir())
    assert motions == sorted(f"{s}.pkl" for s in SELECTED.values())
    for pair in pairs:
        k2d = release / "annotations" / "keypoints2d" / f"{pair.sequence}.pkl"
        original = load_motion(
            release / "annotations" / "motions" / f"{pair.sequence}.pkl", k2d if k2d.is_file() else None
        )
        copied = load_motion(pair.motion_path, pair.keypoints2d_path)
        np.testing.assert_array_equal(copied.poses, original.poses)
        if original.timestamps is None:
            assert pair.keypoints2d_path is None  # mJS4's sequence has no keypoints2d in the sample
        else:
            np.testing.assert_array_equal(copied.timestamps, original.timestamps)
            # Only the timestamps are kept: kilobytes instead of a megabyte per sequence.
            assert set(safe_pickle.load(pair.keypoints2d_path)) == {"timestamps"}
            assert pair.keypoints2d_path.stat().st_size < 10_000
    ignore = "annotations/ignore_list.txt"
    assert (out / ignore).read_bytes() == (release / ignore).read_bytes()
    summary = json.loads((out / "aistpp.json").read_text())
    assert [(p["music_id"], p["frames"], p["timestamps"]) for p in summary["pairs"]] == [
        ("mBR2", 576, True),
        ("mJS2", 576, True),
        ("mJS4", 1919, False),
    ]
    assert summary["pairs"][0]["seconds"] == 2.0


def test_local_root_restricted_to_genres(release: Path, tmp_path: Path) -> None:
    out = acquire(source("aistpp", {"root": str(release), "genres": ["JS"]}), tmp_path / "raw", progress=False)
    assert [t.track for t in list_tracks("aistpp", out)] == ["mJS2", "mJS4"]
    assert "gBR" not in (out / "annotations" / "splits" / "crossmodal_train.txt").read_text()
    with pytest.raises(ValueError, match=r"genres \['XX'\]"):
        acquire(source("aistpp", {"root": str(release), "genres": ["XX"]}), tmp_path / "raw2", progress=False)


def _broken_copy(release: Path, tmp_path: Path) -> Path:
    root = tmp_path / "copy"
    shutil.copytree(release, root)
    return root


def test_a_partial_copy_is_used_as_it_is_and_what_is_dropped_is_listed(release: Path, tmp_path: Path) -> None:
    root = _broken_copy(release, tmp_path)
    (root / "annotations" / "motions" / "gJS_sBM_cAll_d03_mJS2_ch07.pkl").unlink()  # mJS2's only dance
    (root / "audio" / "mJS4.wav").unlink()
    (root / "annotations" / "motions" / "gBR_sBM_cAll_d04_mBR2_ch08.pkl").unlink()  # mBR2 has another dance
    out = acquire(source("aistpp", {"root": str(root)}), tmp_path / "raw", progress=False)
    summary = json.loads((out / "aistpp.json").read_text())
    assert [p["music_id"] for p in summary["pairs"]] == ["mBR2"]
    assert summary["dropped"] == {
        "mJS2": "no motion file (annotations/motions/gJS_sBM_cAll_d03_mJS2_ch07.pkl is the paper's dance)",
        "mJS4": "no music file (audio/mJS4.wav or .mp3)",
    }
    assert summary["substituted"] == {
        "mBR2": "gBR_sBM_cAll_d06_mBR2_ch06 (the paper's gBR_sBM_cAll_d04_mBR2_ch08 is absent)"
    }
    # The written copy is whole: its split lists name the imported dance only, so the pipeline's reader agrees.
    assert [(p.music_id, p.sequence) for p in AistppLayout(out).pairs()] == [("mBR2", "gBR_sBM_cAll_d06_mBR2_ch06")]


def test_the_real_split_lists_over_the_four_sampled_dances(aistpp_sample: Path, tmp_path: Path) -> None:
    # The shared sample is what a partial copy looks like: the release's whole split lists (60 pieces),
    # motions of four sequences, and (here) generated music for their three pieces.
    root = tmp_path / "aistpp"
    shutil.copytree(aistpp_sample / "annotations", root / "annotations", ignore=shutil.ignore_patterns("keypoints3d"))
    (root / "audio").mkdir()
    for music_id in SELECTED:
        sf.write(root / "audio" / f"{music_id}.wav", np.zeros(22050) + 0.1 * np.sin(np.arange(22050)), 22050)
    release = validate_release(root)
    assert {p.music_id: p.sequence for p in release.pairs} == SELECTED
    assert len(release.dropped) == 57 and all(why.startswith("no motion file") for why in release.dropped.values())


def test_a_copy_without_any_pair_names_what_is_missing(release: Path, tmp_path: Path) -> None:
    root = _broken_copy(release, tmp_path)
    shutil.rmtree(root / "audio")
    (root / "audio").mkdir()
    with pytest.raises(FileNotFoundError) as caught:
        acquire(source("aistpp", {"root": str(root)}), tmp_path / "raw", progress=False)
    message = str(caught.value)
    assert "has no complete pair (motion and music) of the 3 music pieces" in message
    assert "mBR2: no music file (audio/mBR2.wav or .mp3)" in message
    assert not (tmp_path / "raw").exists()


def test_local_root_missing_ignore_list_or_annotations(release: Path, tmp_path: Path) -> None:
    root = _broken_copy(release, tmp_path)
    (root / "annotations" / "ignore_list.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"ignore_list\.txt: missing"):
        acquire(source("aistpp", {"root": str(root)}), tmp_path / "raw", progress=False)
    with pytest.raises(FileNotFoundError, match=r"annotations: missing; not an AIST\+\+ folder"):
        acquire(source("aistpp", {"root": str(tmp_path / "nowhere")}), tmp_path / "raw", progress=False)


def test_local_root_truncated_pickle_is_named_and_nothing_written(release: Path, tmp_path: Path) -> None:
    root = _broken_copy(release, tmp_path)
    motion = root / "annotations" / "motions" / "gJS_sBM_cAll_d03_mJS2_ch07.pkl"
    motion.write_bytes(motion.read_bytes()[:5000])
    out = tmp_path / "raw" / "aistpp"
    out.mkdir(parents=True)
    (out / "earlier.txt").write_text("an earlier, complete output")
    (out / ".mdlt-output").write_text("")  # written by mdlt earlier, so it may be replaced
    with pytest.raises(ValueError, match=r"gJS_sBM_cAll_d03_mJS2_ch07\.pkl: not a readable pickle"):
        acquire(source("aistpp", {"root": str(root)}), out, progress=False)
    assert [p.name for p in (tmp_path / "raw").iterdir()] == ["aistpp"]  # the temporary folder is gone
    assert (out / "earlier.txt").exists()  # and the earlier output untouched


def test_local_root_corrupt_music_is_named(release: Path, tmp_path: Path) -> None:
    root = _broken_copy(release, tmp_path)
    (root / "audio" / "mJS4.wav").write_bytes(b"RIFF....not audio")
    with pytest.raises(ValueError, match=r"mJS4\.wav: not a readable audio file"):
        acquire(source("aistpp", {"root": str(root)}), tmp_path / "raw", progress=False)


# ----------------------------------------------------------------------------------------------
# PhantomDance acquisition and the CLI


def _phantomdance_files() -> dict[str, bytes]:
    from mdlt.data.phantomdance import PHANTOMDANCE_BONES

    motion = {
        "bone_name": list(PHANTOMDANCE_BONES),
        "root_positions": [[0.0, 1.0, 0.0]] * 4,
        "rotations": [[[0.0, 0.0, 0.0, 1.0]] * 24] * 4,
    }
    wav = io.BytesIO()
    sf.write(wav, np.zeros(1600), 16000, format="WAV", subtype="PCM_16")
    return {
        f"{kind}/{track}.{ext}": (json.dumps(motion).encode() if kind == "motion" else wav.getvalue())
        for track in ("a01", "a02")
        for kind, ext in (("motion", "json"), ("music", "wav"))
    }


def test_phantomdance_from_archive_and_from_root(tmp_path: Path) -> None:
    files = {f"PhantomDance_v1.2/{k}": v for k, v in _phantomdance_files().items()}
    files["PhantomDance_v1.2/README.txt"] = b"not needed"
    archive = _zip(tmp_path / "phantomdance.zip", files)
    out = import_phantomdance(PhantomDanceSource(archive=archive), tmp_path / "raw" / "pd", progress=False)
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) == [
        ".mdlt-output",
        "motion/a01.json",
        "motion/a02.json",
        "music/a01.wav",
        "music/a02.wav",
        "phantomdance.json",
    ]
    summary = json.loads((out / "phantomdance.json").read_text())
    assert summary["source"]["sha256"] == sha256_of(archive)
    assert summary["pairs"][0] == {"track": "a01", "frames": 4, "sample_rate": 16000, "seconds": 0.1}
    assert sorted(p.name for p in (tmp_path / "raw").iterdir()) == ["pd"]

    again = import_phantomdance(PhantomDanceSource(root=tmp_path / "raw"), tmp_path / "raw2" / "pd", progress=False)
    assert [t.track for t in list_tracks("phantomdance", again)] == ["a01", "a02"]


def test_phantomdance_without_data_says_how_to_get_it(tmp_path: Path) -> None:
    out = tmp_path / "raw"
    with pytest.raises(FileNotFoundError, match=r"distributed through file-hosting links.*data\.phantomdance\.archive"):
        acquire(source("phantomdance", {"root": None, "archive": None}), out, progress=False)
    with pytest.raises(ValueError, match=r"set root or archive, not both"):
        acquire(
            source("phantomdance", {"root": str(tmp_path), "archive": str(tmp_path / "x.zip")}), out, progress=False
        )


def test_phantomdance_archive_with_a_bad_motion_names_it(tmp_path: Path) -> None:
    files = _phantomdance_files()
    files["motion/a02.json"] = b'{"bone_name": [], "root_positions": [], "rotations": []}'
    archive = _zip(tmp_path / "pd.zip", files)
    with pytest.raises(ValueError, match=r"pd\.zip \(unpacked\): .*a02\.json: bone_name must list the 24 SMPL bones"):
        import_phantomdance(PhantomDanceSource(archive=archive), tmp_path / "raw" / "pd", progress=False)
    assert list((tmp_path / "raw").iterdir()) == []


def test_cli_fetch_does_what_the_stage_does(release: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert (
        main(
            [
                "fetch",
                "aistpp",
                "--root",
                str(release),
                "--out",
                str(tmp_path / "a"),
                "--params",
                str(tmp_path / "absent.yaml"),
            ]
        )
        == 0
    )
    assert "3 pairs" in capsys.readouterr().out
    assert [t.track for t in list_tracks("aistpp", tmp_path / "a")] == list(SELECTED)
    archive = _zip(tmp_path / "pd.zip", _phantomdance_files())
    assert main(["fetch", "phantomdance", "--archive", str(archive), "--out", str(tmp_path / "p")]) == 0
    assert [t.track for t in list_tracks("phantomdance", tmp_path / "p")] == ["a01", "a02"]
    assert main(["fetch", "phantomdance", "--out", str(tmp_path / "q"), "--params", str(tmp_path / "absent.yaml")]) == 2
    assert "file-hosting links" in capsys.readouterr().err
    assert main(["fetch", "aistpp", "--archive", str(archive), "--out", str(tmp_path / "r")]) == 2


def test_the_aistpp_section_keeps_its_remotes_apart() -> None:
    with pytest.raises(ValueError, match=r"data\.aistpp: unknown key\(s\) mirrors"):
        ProjectConfig.from_params({"data": {"aistpp": {"mirrors": []}}})
    music = ProjectConfig.from_params(
        {"data": {"aistpp": {"music": {"mirrors": ["https://example.org/wav.zip"]}, "retries": 1}}}
    ).sources["aistpp"]
    assert music.music.file == AistppSource().music.file and music.music.mirrors == ("https://example.org/wav.zip",)
    assert music.fetch.retries == 1


@pytest.mark.parametrize("kind", ["zip", "tar.gz"])
def test_a_compression_bomb_is_refused_before_anything_is_extracted(tmp_path: Path, kind: str) -> None:
    from mdlt.data.archive import BOMB_MIN_BYTES

    size = BOMB_MIN_BYTES + (1 << 20)  # zeros: they compress about 1000x
    path = tmp_path / f"bomb.{kind}"
    if kind == "zip":
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
            with archive.open("motion/0001.json", "w") as entry:
                for _ in range(size >> 20):
                    entry.write(bytes(1 << 20))
    else:
        import io
        import tarfile

        with tarfile.open(path, "w:gz") as archive:
            info = tarfile.TarInfo("motion/0001.json")
            info.size = size
            archive.addfile(info, io.BytesIO(bytes(size)))
    assert path.stat().st_size < size / 200
    with pytest.raises(UnsafeArchiveError, match="a compression bomb"):
        SafeArchive(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
