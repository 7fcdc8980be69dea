"""The README is a manual and docs/ a reference: sizes a reader takes in, no diary, links that resolve."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "experiments.md")
DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")


def test_the_readme_and_the_reference_pages_stay_short() -> None:
    assert len((ROOT / "README.md").read_bytes()) <= 15_000
    assert sum(len(p.read_bytes()) for p in REFERENCE) <= 60_000


@pytest.mark.parametrize("path", [ROOT / "README.md", *REFERENCE], ids=lambda p: p.name)
def test_no_dated_entries_and_every_relative_link_resolves(path: Path) -> None:
    text = path.read_text()
    assert not DATE.findall(text), f"{path.name}: dated entries {DATE.findall(text)[:3]} (history goes to git)"
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (path.parent / target).exists(), f"{path.name}: link to {target}, which does not exist"
