"""No data lost: an output path that is an input (or another output) is refused before any work,
and the input is byte-identical afterwards; stage scripts report user errors in one line."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest

from mdlt.cli import main
from mdlt.fileio import check_outputs

ROOT = Path(__file__).resolve().parents[1]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_check_outputs_resolves_paths(tmp_path: Path) -> None:
    song = tmp_path / "song.wav"
    song.write_bytes(b"RIFF")
    with pytest.raises(ValueError, match="--out is the song; refusing to overwrite an input"):
        check_outputs({"the song": song}, {"--out": tmp_path / "sub" / ".." / "song.wav"})
    with pytest.raises(ValueError, match="--video and --out are the same file"):
        check_outputs({"the song": song}, {"--out": tmp_path / "a.mp4", "--video": tmp_path / "a.mp4"})
    check_outputs({"the song": song, "unused": None}, {"--out": tmp_path / "a.csv", "--video": None})


@pytest.fixture(scope="module")
def tables(synthetic_root: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("tables")
    song = sorted((synthetic_root / "audio").glob("*.wav"))[0]
    motion = sorted((synthetic_root / "annotations" / "motions").glob("*.pkl"))[0]
    assert main(["features", str(song), "--out", str(root / "features.parquet")]) == 0
    return {"root": root, "song": song, "motion": motion, "features": root / "features.parquet"}


@pytest.mark.parametrize(
    "command",
    [
        lambda t: ["features", str(t["song"]), "--out", str(t["song"])],
        lambda t: ["retarget", str(t["motion"]), "--out", str(t["motion"])],
        lambda t: [
            "sync",
            "--features",
            str(t["features"]),
            "--angles",
            str(t["features"]),
            "--out",
            str(t["features"]),
        ],
        lambda t: ["folds", "--protocol", "aistpp-all", "--pairs", str(t["features"]), "--out", str(t["features"])],
        lambda t: ["dance", str(t["song"]), "--model", str(t["features"]), "--out", str(t["song"])],
        lambda t: [
            "dance",
            str(t["song"]),
            "--model",
            str(t["features"]),
            "--out",
            str(t["root"] / "d.csv"),
            "--urscript",
            str(t["features"]),
        ],
        lambda t: [
            "evaluate",
            "--model",
            str(t["features"]),
            "--pairs",
            str(t["features"]),
            "--out",
            str(t["features"]),
        ],
        lambda t: ["evaluate", "--model", str(t["features"]), "--pairs", str(t["song"]), "--angles", str(t["song"])],
    ],
    ids=["features", "retarget", "sync", "folds", "dance-out", "dance-urscript", "evaluate-out", "evaluate-angles"],
)
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(tables: dict, command, capsys) -> None:
    args = command(tables)
    before = {p: _digest(p) for p in (tables["song"], tables["motion"], tables["features"])}
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "refusing to overwrite an input" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert {p: _digest(p) for p in before} == before


def test_a_stage_script_reports_a_user_error_in_one_line(tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("dataset: synthetic\nprotocol: aistpp-all\nfolds: {select_pieces: [6]}\n")
    pairs_info = tmp_path / "pairs.json"
    pairs_info.write_text('{"per_track": {"mBR0": 10, "mBR1": 10, "mBR2": 10}}')
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "stages" / "folds.py"),
            "--params",
            str(params),
            "--pairs-info",
            str(pairs_info),
            "--out",
            str(tmp_path / "folds.json"),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert run.returncode == 2
    assert run.stderr.strip() == (
        "stage folds: error: params.yaml: folds.select_pieces must be a list of piece numbers 0..5, got [6]"
    )
    assert not (tmp_path / "folds.json").exists()


@pytest.mark.parametrize("target", ["cwd", "user folder", "file"])
def test_synth_never_replaces_a_folder_mdlt_did_not_write(target: str, tmp_path: Path, monkeypatch, capsys) -> None:
    """`mdlt synth --out .` (or any folder of the user's) is refused before any work; a folder mdlt
    wrote (it holds the marker) is replaced whole."""
    from mdlt.fileio import OUTPUT_MARKER

    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    out = {"cwd": ".", "user folder": str(tmp_path), "file": "notes.txt"}[target]
    args = ["synth", "--out", out, "--genres", "BR", "--pieces", "1", "--seconds", "2"]
    assert main(args) == 2
    assert "was not written by mdlt" in capsys.readouterr().err
    assert (
        sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"] and (tmp_path / "notes.txt").read_text() == "mine"
    )
    if target == "cwd":
        assert main(["synth", "--out", "raw", *args[3:]]) == 0 and (tmp_path / "raw" / OUTPUT_MARKER).is_file()
        assert main(["synth", "--out", "raw", *args[3:]]) == 0  # its own output: replaced whole


def test_an_output_that_cannot_be_written_is_refused_before_any_work(tables: dict, tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match=r"--out is a folder; give a file path"):
        check_outputs({"the song": tables["song"]}, {"--out": tmp_path})
    with pytest.raises(ValueError, match=r"--video cannot be written: .*a-file is a file, not a folder"):
        check_outputs({"the song": tables["song"]}, {"--video": blocker / "sub" / "dance.mp4"})
    check_outputs({"the song": tables["song"]}, {"--out": tmp_path / "new" / "deeper" / "dance.csv"})


@pytest.mark.parametrize("out", ["folder", "under-a-file"])
def test_features_refuses_an_unwritable_out_and_writes_nothing(tables: dict, tmp_path: Path, out: str, capsys) -> None:
    (tmp_path / "a-file").write_text("x")
    target = tmp_path if out == "folder" else tmp_path / "a-file" / "features.parquet"
    assert main(["features", str(tables["song"]), "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert "cannot be written" in err or "is a folder" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def _children(pid: int) -> set[int]:
    """Live child processes of `pid`, from /proc/<n>/stat (state and parent follow the command name)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, parent = stat.read_text().rsplit(")", 1)[1].split()[:2]
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        if int(parent) == pid and state != "Z":
            found.add(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc to see worker processes")
def test_sigterm_of_a_parallel_features_run_leaves_no_worker_and_no_file(synthetic_root: Path, tmp_path: Path) -> None:
    import signal
    import time

    songs = sorted((synthetic_root / "audio").glob("*.wav"))
    out = tmp_path / "out"
    out.mkdir()
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mdlt.cli",
            "features",
            *map(str, songs),
            "--jobs",
            "2",
            "--out",
            str(out / "features.parquet"),
            "--params",
            str(tmp_path / "none.yaml"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    workers: set[int] = set()
    while time.monotonic() < deadline and len(workers) < 2 and run.poll() is None:
        workers = _children(run.pid)
        time.sleep(0.05)
    assert len(workers) >= 2, "the run never started two workers"
    run.send_signal(signal.SIGTERM)
    assert run.wait(30) == 128 + signal.SIGTERM
    time.sleep(0.5)
    assert not [w for w in workers if _alive(w)], "workers outlived the run"
    assert list(out.iterdir()) == []  # no temporary file, no partial table
