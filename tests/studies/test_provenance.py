"""Results headers: their format, and that every file in examples/results/ says what made it and names no
bundle but the shipped one unless it is marked historical."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from spinefuse.models import SHIPPED_BUNDLE
from spinefuse.studies.provenance import (
    Provenance,
    bundle_sha256,
    git_commit,
    provenance_from_dict,
    read_provenance,
)

RESULTS = Path(__file__).resolve().parents[2] / "examples" / "results"


def test_header_round_trips() -> None:
    sha = "ab" * 32
    with_bundle = Provenance("python examples/x.py --subjects 6", "`0123abc`", "models/b", sha)
    text = "# Title\n\n" + with_bundle.markdown() + "body\n"
    assert "> Bundle: `models/b`, models SHA-256 `" + sha + "`" in text
    assert read_provenance(text) == with_bundle
    old = Provenance("python examples/y.py", "`0123abc`", historical="made with the 64-px bundle")
    assert read_provenance(old.markdown()) == old and "> Bundle: none" in old.markdown()
    assert provenance_from_dict({"provenance": with_bundle.to_dict()}) == with_bundle
    assert read_provenance("# no header\n\nCommand: x\n") is None
    assert provenance_from_dict({"command": "x"}) is None


def test_commit_names_this_checkout() -> None:
    commit = git_commit()
    assert (commit.startswith("`") and len(commit.split("`")[1]) == 40) or commit.startswith("unknown")


def _headers() -> list[tuple[Path, Provenance | None]]:
    out: list[tuple[Path, Provenance | None]] = []
    for path in sorted(RESULTS.iterdir()):
        if path.suffix == ".md":
            out.append((path, read_provenance(path.read_text())))
        elif path.suffix == ".json":
            out.append((path, provenance_from_dict(json.loads(path.read_text()))))
    return out


@pytest.mark.skipif(not RESULTS.is_dir(), reason="examples/results is not in this installation")
def test_every_results_file_says_what_made_it_and_names_only_the_shipped_bundle() -> None:
    shipped = bundle_sha256(SHIPPED_BUNDLE)
    files = _headers()
    assert files, "no results files"
    missing = [p.name for p, h in files if h is None]
    assert not missing, f"results files without a provenance header: {missing}"
    stale = [
        f"{p.name} ({h.bundle_sha256})"
        for p, h in files
        if h is not None and h.bundle_sha256 is not None and h.bundle_sha256 != shipped and not h.historical
    ]
    assert not stale, f"results files naming a bundle other than the shipped one ({shipped}): {stale}"
    for path, header in files:
        assert header is not None and header.command.startswith("python "), path.name
