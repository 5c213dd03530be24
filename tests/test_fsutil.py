"""Cache keys (`fsutil.cache_key`, `CacheStamp`, `cached`): the same inputs give the same key and reuse the
item; a changed seed or subject count gives another key and a recomputation, logged with the reason."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from spinefuse.fsutil import CacheStamp, cache_key, cache_stamp_path, cached


@dataclass(frozen=True)
class _Recipe:
    epochs: int = 3
    frame_size: tuple[int, int] = (48, 36)


def _parts(seed: int = 0, subjects: int = 3, **extra: object) -> dict[str, object]:
    return {"recipe": _Recipe(), "seed": seed, "subjects": subjects, "family": "paper", **extra}


def test_the_key_is_the_sha256_of_the_canonical_parts() -> None:
    key = cache_key(_parts())
    assert len(key) == 64 and int(key, 16) >= 0
    assert cache_key(_parts()) == key
    # key order, tuples against lists and dataclasses against their dicts do not matter
    reordered = {"family": "paper", "subjects": 3, "seed": 0, "recipe": {"frame_size": [48, 36], "epochs": 3}}
    assert cache_key(reordered) == key
    assert cache_key(_parts(seed=np.int64(0))) == key  # type: ignore[arg-type]
    assert cache_key(_parts(seed=1)) != key
    assert cache_key(_parts(subjects=4)) != key
    assert cache_key(_parts(frame=Path("a/b"))) == cache_key(_parts(frame="a/b"))
    with pytest.raises(TypeError, match="cannot key"):
        cache_key({"x": object()})


class _Computation:
    """A fake expensive step: writes its parts into `item` and counts the calls."""

    def __init__(self, item: Path) -> None:
        self.item = item
        self.calls = 0

    def run(self, parts: dict[str, object]) -> str:
        stamp = CacheStamp(self.item, parts)

        def compute() -> str:
            self.calls += 1
            text = f"computed {self.calls} with seed {parts['seed']} and {parts['subjects']} subjects"
            self.item.write_text(text)
            return text

        return cached(stamp, compute, self.item.read_text, what="test")


def test_same_parts_reuse_and_changed_parts_recompute(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    step = _Computation(tmp_path / "sequences.npz")
    caplog.set_level(logging.INFO, logger="spinefuse")
    assert step.run(_parts()) == "computed 1 with seed 0 and 3 subjects"
    stamp_file = cache_stamp_path(step.item)
    assert stamp_file == tmp_path / "sequences.npz.cache-key.json"
    record = json.loads(stamp_file.read_text())
    assert record["key"] == cache_key(_parts()) and record["parts"]["seed"] == 0
    assert record["parts"]["recipe"] == {"epochs": 3, "frame_size": [48, 36]}
    assert step.run(_parts()) == "computed 1 with seed 0 and 3 subjects" and step.calls == 1  # reused

    caplog.clear()
    assert step.run(_parts(seed=1)) == "computed 2 with seed 1 and 3 subjects" and step.calls == 2
    stale = [r.getMessage() for r in caplog.records if "stale" in r.getMessage()]
    assert len(stale) == 1 and "seed: 0 → 1" in stale[0] and "subjects" not in stale[0]
    assert all(r.levelno == logging.INFO and r.name == "spinefuse.cache" for r in caplog.records)

    caplog.clear()
    assert step.run(_parts(seed=1, subjects=5)) == "computed 3 with seed 1 and 5 subjects"
    assert any("subjects: 3 → 5" in r.getMessage() for r in caplog.records)
    assert step.run(_parts(seed=1, subjects=5)) == "computed 3 with seed 1 and 5 subjects" and step.calls == 3
    # back to the first parts: the item holds the last ones, so it is computed again
    assert step.run(_parts()) == "computed 4 with seed 0 and 3 subjects" and step.calls == 4


def test_an_item_without_a_key_or_with_a_broken_one_is_recomputed(tmp_path: Path) -> None:
    step = _Computation(tmp_path / "cached.txt")
    step.item.write_text("made before keys were recorded")
    stamp = CacheStamp(step.item, _parts())
    assert stamp.stale_reason() == "its cache key (cached.txt.cache-key.json) is missing"
    assert step.run(_parts()) == "computed 1 with seed 0 and 3 subjects"
    assert stamp.matches()
    stamp.path.write_text("{not json")
    assert stamp.stale_reason() == "its cache key (cached.txt.cache-key.json) is unreadable"
    assert step.run(_parts()).startswith("computed 2") and step.calls == 2
    # the key alone is not enough: the item must be there
    step.item.unlink()
    assert stamp.stale_reason() == "no cached cached.txt"
    assert step.run(_parts()).startswith("computed 3")


def test_an_interrupted_recomputation_leaves_no_key(tmp_path: Path) -> None:
    step = _Computation(tmp_path / "folder")
    first = CacheStamp(step.item, _parts())

    def make_folder() -> None:
        step.item.mkdir()

    cached(first, make_folder, lambda: None)
    assert first.matches() and first.path == tmp_path / "folder.cache-key.json"  # beside, not inside

    def fails() -> None:
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        cached(CacheStamp(step.item, _parts(seed=2)), fails, lambda: None)
    assert not first.path.exists()  # the old key is gone: neither parts can reuse the half-made folder
    assert not first.matches() and not CacheStamp(step.item, _parts(seed=2)).matches()
