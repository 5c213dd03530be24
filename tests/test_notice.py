"""The SIMULATED notice: one module holds its texts, and no other code spells the mark itself."""

from __future__ import annotations

import ast
from pathlib import Path

from spinefuse import notice
from spinefuse.figures.result import sim_prefix
from spinefuse.report.content import SIMULATED_BANNER
from spinefuse.studies.unseen.study import SIMULATED_NOTICE

ROOT = Path(__file__).resolve().parents[1]


def test_notice_texts() -> None:
    assert notice.simulated_notice() == "SIMULATED sessions (spinefuse.sim), not recordings of people"
    assert notice.simulated_notice(1) == "SIMULATED session (spinefuse.sim), not a recording of a person"
    assert notice.simulated_notice(1, 1) == notice.simulated_notice(1)
    assert notice.simulated_notice(3, 3) == notice.simulated_notice(7) == notice.simulated_notice()
    assert notice.simulated_notice(2, 5) == "2 of 5 sessions are SIMULATED (spinefuse.sim)"
    assert notice.data_description(True) == notice.simulated_notice()
    assert notice.data_description(False) == "recorded sessions"
    assert notice.simulated_title("Table", True) == "Table (SIMULATED)"
    assert notice.simulated_title("Table", False) == "Table"
    assert sim_prefix(True) == notice.simulated_caption(True) == "SIMULATED data. "
    assert sim_prefix(False) == ""
    assert SIMULATED_BANNER is notice.SESSION_BANNER and SIMULATED_NOTICE is notice.UNSEEN_STUDY_NOTICE
    for text in (notice.SESSION_BANNER, notice.UNSEEN_STUDY_NOTICE, notice.REPRODUCE_NOTICE):
        assert notice.SIMULATED in text


def _literals(tree: ast.AST) -> list[tuple[int, str]]:
    """String constants of a module that are not docstrings, with their line (names in `__all__` are
    left out by the caller: they are identifiers)."""
    docstrings: set[int] = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            for stmt in body:
                if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
                    docstrings.add(id(stmt.value))
    return [
        (node.lineno, node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
    ]


def test_no_code_but_the_notice_module_spells_the_mark() -> None:
    offenders = []
    for folder in ("spinefuse", "cli"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name == "notice.py":
                continue
            tree = ast.parse(path.read_text(), str(path))
            rel = path.relative_to(ROOT)
            marked = [line for line, s in _literals(tree) if "SIMULATED" in s and not s.isidentifier()]
            offenders += [f"{rel}:{line}" for line in marked]
    assert offenders == []
