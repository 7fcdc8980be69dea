"""The DVC project: `dvc repro` caching and `dvc exp run -S`, on a copy of the repository."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import yaml

from mdlt.data.aistpp import music_tempo
from mdlt.data.synthetic_music import MusicPlan, genre_style, render_music

ROOT = Path(__file__).resolve().parents[1]


def _run(args: list[str], cwd: Path) -> str:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
    env.update(
        GIT_AUTHOR_NAME="t",
        GIT_AUTHOR_EMAIL="t@example.org",
        GIT_COMMITTER_NAME="t",
        GIT_COMMITTER_EMAIL="t@example.org",
    )
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")
    return done.stdout + done.stderr


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            h.update(path.read_bytes())
    return h.hexdigest()


@pytest.fixture()
def project(tmp_path: Path) -> Path:
    """A git + DVC copy of the project with a tiny synthetic data set configured."""
    repo = tmp_path / "repo"
    repo.mkdir()
    for name in ("dvc.yaml", "params.yaml", ".dvcignore"):
        shutil.copy(ROOT / name, repo / name)
    shutil.copytree(ROOT / "stages", repo / "stages")
    shutil.copytree(ROOT / "src", repo / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    (repo / ".dvc").mkdir()
    shutil.copy(ROOT / ".dvc" / "config", repo / ".dvc" / "config")
    (repo / ".gitignore").write_text("/data/\n/.dvc/cache\n/.dvc/tmp\n")
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["data"]["synthetic"].update(genres=["BR"], pieces=2, seconds=[3, 3])
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    _run(["git", "init", "-q", "-b", "main"], repo)
    _run(["git", "add", "-A"], repo)
    _run(["git", "commit", "-qm", "copy"], repo)
    return repo


def test_offline_config_is_committed() -> None:
    config = (ROOT / ".dvc" / "config").read_text()
    assert "analytics = false" in config and "check_update = false" in config


def test_every_training_setting_that_changes_a_run_reruns_its_stage() -> None:
    """`dvc exp run -S train.X=...` must re-run training for every setting that changes what a run learns
    (all but the ones a resumed run may change); DVC re-runs a stage only for the params it lists."""
    from dataclasses import fields

    from mdlt.train.config import RESUMABLE_CHANGES, TrainConfig

    train = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["train"]
    listed = set(train["params"])
    missing = [
        f"train.{f.name}"
        for f in fields(TrainConfig)  # per-variant settings: the run's variant's
        if f.name not in (*RESUMABLE_CHANGES, "seed")
        and not {f"train.{f.name}", f"train.{f.name}.${{item.variant}}"} & listed
    ]
    assert not missing, f"dvc.yaml's train stage does not depend on {missing}"
    assert "model.${item.variant}" in listed
    # The seed is an axis of the matrix: a run per seed of train.seeds, named after it.
    assert train["matrix"]["seed"] == "${train.seeds}" and "--seed ${item.seed}" in train["cmd"]
    assert "-s${item.seed}" in train["cmd"]


@pytest.mark.slow
def test_repro_twice_then_experiment(project: Path) -> None:
    out = _run(["dvc", "repro", "download"], project)
    assert "Running stage 'download'" in out
    raw = project / "data" / "raw" / "synthetic"
    assert sorted(p.name for p in (raw / "audio").iterdir()) == ["mBR0.wav", "mBR1.wav"]
    first = _digest(raw)

    out = _run(["dvc", "repro", "download"], project)
    assert "didn't change, skipping" in out and "Running stage" not in out

    # A parameter the stage does not read leaves it cached.
    _run(["git", "add", "-A"], project)
    _run(["git", "commit", "-qm", "lock"], project)
    out = _run(["dvc", "exp", "run", "-S", "data.aistpp.root=/nowhere", "download"], project)
    assert "Running stage 'download'" not in out

    # The seed it does read re-runs it, with other data.
    out = _run(["dvc", "exp", "run", "-S", "data.synthetic.seed=1", "download"], project)
    assert "Running stage 'download'" in out
    assert _digest(raw) != first
    assert "seed: 1" in (project / "params.yaml").read_text()


def _partial_aistpp_root(aistpp_sample: Path, root: Path) -> Path:
    """The shared sample as a partial AIST++ copy: real motions and the release's whole split lists
    (60 pieces), with generated music for the sample's three pieces (AIST's own music is not shared)."""
    shutil.copytree(aistpp_sample / "annotations", root / "annotations", ignore=shutil.ignore_patterns("keypoints3d"))
    (root / "audio").mkdir()
    sr = 22050
    for k, (music_id, seconds) in enumerate([("mBR2", 10.0), ("mJS2", 10.0), ("mJS4", 32.5)]):
        plan = MusicPlan(
            music_id, music_tempo(music_id), seconds, first_beat=0.1, key=k, section_intensity=(0.6, 1.0) * 4
        )
        audio = render_music(plan, genre_style(music_id[1:3]), sr, np.random.default_rng(k))
        sf.write(root / "audio" / f"{music_id}.wav", audio, sr, subtype="PCM_16")
    return root


@pytest.mark.slow
def test_a_partial_aistpp_copy_runs_from_download_to_report(project: Path, aistpp_sample: Path, tmp_path: Path) -> None:
    root = _partial_aistpp_root(aistpp_sample, tmp_path / "aistpp")
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["dataset"] = "aistpp"
    params["data"]["aistpp"]["root"] = str(root)
    params["folds"]["select_pieces"] = []  # 3 pieces cannot spare selection pieces (docs/pipeline.md)
    params["train"].update(steps=2, eval_every=2, folds=[0, 1], seeds=[0])
    params["model"]["transformer"].update(d_model=16, heads=2, feedforward=32, encoder_layers=1, decoder_layers=1)
    params["model"]["mamba"].update(d_model=16, layers=1)
    params["report"]["video_seconds"] = 1.0
    params["other_music"].update(seconds=5.0, swing_seconds=1.0, jobs=1)  # in process: no worker start-up per run
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    _run(["dvc", "repro"], project)

    imported = json.loads((project / "data" / "raw" / "aistpp" / "aistpp.json").read_text())
    assert [p["music_id"] for p in imported["pairs"]] == ["mBR2", "mJS2", "mJS4"]
    assert len(imported["dropped"]) == 57  # the pieces the split lists name and the copy lacks
    folds = json.loads((project / "data" / "folds" / "aistpp-all.json").read_text())["folds"]
    assert [f["test"] for f in folds] == [["mBR2", "mJS2"], ["mJS4"]]
    metrics = json.loads((project / "reports" / "metrics.json").read_text())
    assert set(metrics["own"]) >= {"transformer", "mamba"}
    index = (project / "reports" / "index.md").read_text()
    assert "fold all-4: selection none (best.pt: last); test mJS4" in index, index[:2500]
    # Each run danced to the five other clips; the report shows them beside the test pieces.
    ranges = json.loads((project / "data" / "dance_range" / "mamba-1-s0.json").read_text())
    assert [(r["kind"], r["music"]) for r in ranges["rows"]][-2:] == [("test piece", "mJS4"), ("true dance", "mJS4")]
    assert len([r for r in ranges["rows"] if r["kind"] == "other music"]) == 5
    assert "| MDLT-M | waltz-swelling |" in index and "| MDLT-T | true dances |" in index


@pytest.mark.slow
def test_a_second_clone_pulls_what_the_first_pushed_and_runs_nothing(project: Path, tmp_path: Path) -> None:
    """The default remote (.dvc/config: a folder beside the repository): `dvc push --run-cache` from one
    clone, `dvc pull` in another clone of the same commit; there `dvc status` is clean and `dvc repro`
    runs no stage."""
    _run(["dvc", "repro", "sync"], project)
    _run(["git", "add", "-A"], project)
    _run(["git", "commit", "-qm", "lock"], project)
    _run(["dvc", "push", "--run-cache"], project)
    assert any((tmp_path / "mdlt-dvc-remote").rglob("*")), "nothing was pushed to the default remote"
    clone = tmp_path / "clone"
    _run(["git", "clone", "-q", str(project), str(clone)], tmp_path)
    _run(["dvc", "pull", "sync", "--with-deps"], clone)
    assert "up to date" in _run(["dvc", "status", "sync", "--with-deps"], clone)
    out = _run(["dvc", "repro", "sync"], clone)
    assert "Running stage" not in out and "didn't change, skipping" in out
    for table in ("features/synthetic.parquet", "angles/synthetic.parquet", "pairs/synthetic.parquet"):
        assert _digest_file(clone / "data" / table) == _digest_file(project / "data" / table)


def _digest_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _queue_done(project: Path) -> bool:
    status = _run(["dvc", "queue", "status"], project)
    return not any(word in status for word in ("Queued", "Running"))


@pytest.mark.slow
def test_a_queued_grid_runs_and_a_second_clone_pulls_its_experiments(project: Path, tmp_path: Path) -> None:
    """`dvc exp run --queue` over two values, `dvc queue start -j 2`, `dvc exp push` to a bare git remote,
    `dvc exp pull` in a second clone: the experiments and their params arrive there."""
    import csv
    import time

    remote = tmp_path / "origin.git"
    _run(["git", "init", "-q", "--bare", "-b", "main", str(remote)], tmp_path)
    _run(["git", "remote", "add", "origin", str(remote)], project)
    _run(["git", "push", "-q", "origin", "main"], project)
    _run(["dvc", "exp", "run", "--queue", "-S", "data.synthetic.seed=1,2", "download"], project)
    _run(["dvc", "queue", "start", "-j", "2"], project)
    deadline = time.monotonic() + 240
    while not _queue_done(project):
        assert time.monotonic() < deadline, _run(["dvc", "queue", "status"], project)
        time.sleep(2)
    status = _run(["dvc", "queue", "status"], project)
    assert status.count("Success") == 2, status
    names = [line.split(",")[0] for line in _run(["dvc", "exp", "ls", "--name-only"], project).split()]
    names = [n for n in names if n and n != "main:"]
    assert len(names) == 2, names
    for name in names:
        _run(["dvc", "exp", "push", "origin", name], project)
    clone = tmp_path / "second"
    _run(["git", "clone", "-q", str(remote), str(clone)], tmp_path)
    for name in names:
        _run(["dvc", "exp", "pull", "origin", name], clone)
    rows = list(csv.DictReader(_run(["dvc", "exp", "show", "--csv"], clone).splitlines()))
    seeds = {row["Experiment"]: row["data.synthetic.seed"] for row in rows if row["Experiment"] in names}
    assert sorted(seeds.values()) == ["1", "2"], rows
