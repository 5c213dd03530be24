"""Mutated recordings (bit flips, overwrites, truncation, deletion, insertion, splices) open as a session
or are refused with a `SpinefuseError`, never another exception, never a hang: a short hypothesis run per
reader. The long run, with the figures, is benchmarks/fuzz_readers.py (which this shares its seeds and
mutations with)."""

from __future__ import annotations

import importlib.util
import logging
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

_SPEC = importlib.util.spec_from_file_location(
    "fuzz_readers", Path(__file__).resolve().parents[2] / "benchmarks" / "fuzz_readers.py"
)
assert _SPEC is not None and _SPEC.loader is not None
fz: Any = importlib.util.module_from_spec(_SPEC)
sys.modules.setdefault("fuzz_readers", fz)  # its dataclasses look their module up there
_SPEC.loader.exec_module(fz)

EXAMPLES = {"mcap": 60, "rosbag1": 30, "rosbag2": 30, "plus": 120}
"""A few hundred inputs in all (about 30 s on a quiet 2-core machine)."""
LIMIT_S = 20.0
"""Per input: far beyond what a small file takes, so only a hang trips it, even on a loaded machine."""

ops = st.lists(
    st.tuples(
        st.sampled_from(fz.KINDS),
        st.integers(0, 1 << 30),
        st.integers(0, 1 << 16),
        st.integers(0, 1 << 30),
    ),
    min_size=1,
    max_size=4,
)


@pytest.fixture(scope="module")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Any]]:
    return fz.build_seeds(tmp_path_factory.mktemp("seeds"))  # each checked to open as a session


def test_mutations_do_what_they_say() -> None:
    data = bytes(range(10))
    assert fz.mutate(data, [("flip", 3, 1, 0)]) == bytes([0, 1, 2, 3 ^ 2, 4, 5, 6, 7, 8, 9])
    assert fz.mutate(data, [("truncate", 4, 0, 0)]) == data[:4]
    assert fz.mutate(data, [("delete", 2, 1, 0)]) == data[:2] + data[4:]
    assert fz.mutate(data, [("splice-over", 0, 1, 8)]) == data[:8] + data[:2]
    assert fz.mutate(data, [("splice-in", 0, 1, 8)]) == data[:8] + data[:2] + data[8:]
    assert len(fz.mutate(data, [("insert", 5, 3, 7)])) == 14
    assert fz.mutate(b"", [("flip", 3, 1, 0)]) == b""


@pytest.mark.parametrize("reader", fz.READERS)
def test_mutated_recordings_open_or_are_refused(
    reader: str, seeds: dict[str, list[Any]], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    outcomes: dict[str, int] = {"session": 0, "refused": 0}
    caplog.set_level(logging.ERROR, logger="spinefuse")

    @settings(
        max_examples=EXAMPLES[reader],
        deadline=None,  # the hang limit below is the time limit; hypothesis's would trip on a busy machine
        database=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )
    @given(seed=st.sampled_from(seeds[reader]), data=st.data(), mutations=ops)
    def check(seed: Any, data: st.DataObject, mutations: list[tuple[str, int, int, int]]) -> None:
        target = data.draw(st.sampled_from(sorted(seed.files)))
        outcomes[fz.run_one(seed, mutations, tmp_path / "input", target, LIMIT_S)] += 1

    check()
    assert sum(outcomes.values()) >= EXAMPLES[reader] // 2  # the inputs ran (hypothesis may stop early)
    assert outcomes["refused"] > 0, outcomes  # the mutations reached the reader's checks
