"""What made a results file: the header every file in examples/results/ starts with.

A results file states the command that wrote it, the commit of the code that ran (marked when the working
tree had uncommitted changes), and the bundle it used with its models SHA-256 (`fusion.bundle.models_sha256`:
weights, architectures, preprocessing and signal settings), or that it used none (a study that trains its
own models). A file kept for the record after the code or the bundle moved on says so in a `Historical:`
line. In Markdown the header is a block of `> Key: value` lines; in JSON a `provenance` object.
`tests/test_provenance.py` fails when a results file names a bundle other than the shipped one without
being marked historical.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from typing import Any, NamedTuple

_ROOT = Path(__file__).resolve().parents[1]
_KEYS = {"Command": "command", "Commit": "commit", "Bundle": "bundle", "Historical": "historical"}
_LINE = re.compile(r"^> (Command|Commit|Bundle|Historical): (.*)$")
_BUNDLE = re.compile(r"^`(?P<root>[^`]*)`, models SHA-256 `(?P<sha>[0-9a-f]{64})`$")
NO_BUNDLE = "none (no model bundle ran)"


class Provenance(NamedTuple):
    """Where a results file came from (see the module docstring)."""

    command: str
    commit: str
    bundle: str | None = None
    """The bundle's folder as given to the script; None: no bundle (the study trains its own models)."""
    bundle_sha256: str | None = None
    historical: str | None = None
    """Why the file is kept although it no longer describes the current code or bundle; None: current."""

    def markdown(self) -> str:
        """The header block (ends in a blank line)."""
        bundle = NO_BUNDLE
        if self.bundle is not None:
            bundle = f"`{self.bundle}`, models SHA-256 `{self.bundle_sha256}`"
        lines = [f"> Command: `{self.command}`", f"> Commit: {self.commit}", f"> Bundle: {bundle}"]
        if self.historical:
            lines.append(f"> Historical: {self.historical}")
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict[str, Any]:
        return self._asdict()


_NOT_CODE = (":(exclude)examples/results", ":(exclude)examples/figures")
"""Results being written are not code: a study rewriting its own results file is not a dirty checkout."""


def git_commit(root: Path = _ROOT) -> str:
    """`abc1234…` of the checkout holding spinefuse, '(with uncommitted changes)' when its tracked files
    other than results and figures differ from it; 'unknown (not a git checkout)' elsewhere."""
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", ".", *_NOT_CODE],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return f"`{head}`" + (" (with uncommitted changes)" if dirty else "")


def bundle_sha256(root: str | Path) -> str:
    """The models SHA-256 of the bundle in `root` (`fusion.bundle.models_sha256`)."""
    from ..fusion.bundle import load_bundle, models_sha256

    return models_sha256(load_bundle(root).describe())


def provenance(
    command: str, bundle: str | Path | None = None, *, historical: str | None = None
) -> Provenance:
    """The provenance of a file being written now: `command`, this checkout's commit, and the bundle in
    `bundle` (loaded to hash it) or none."""
    if bundle is None:
        return Provenance(command, git_commit(), historical=historical)
    return Provenance(command, git_commit(), str(bundle), bundle_sha256(bundle), historical)


def read_provenance(text: str) -> Provenance | None:
    """The header of a Markdown results file; None when it has none (a `Command` and a `Commit` line)."""
    found: dict[str, str] = {}
    for line in text.splitlines()[:40]:
        match = _LINE.match(line)
        if match:
            found[_KEYS[match.group(1)]] = match.group(2).strip()
    if "command" not in found or "commit" not in found:
        return None
    command = found["command"].strip("`")
    bundle = found.get("bundle", NO_BUNDLE)
    match = _BUNDLE.match(bundle)
    if match:
        return Provenance(command, found["commit"], match["root"], match["sha"], found.get("historical"))
    return Provenance(command, found["commit"], historical=found.get("historical"))


def provenance_from_dict(doc: Any) -> Provenance | None:
    """The `provenance` object of a JSON results file; None when it has none."""
    if not isinstance(doc, dict) or not isinstance(doc.get("provenance"), dict):
        return None
    p = doc["provenance"]
    if not isinstance(p.get("command"), str) or not isinstance(p.get("commit"), str):
        return None
    return Provenance(p["command"], p["commit"], p.get("bundle"), p.get("bundle_sha256"), p.get("historical"))
