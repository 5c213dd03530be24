"""Files written whole, folders swapped whole, JSON documents read with errors that name the file.

- `write_atomic(path, data)`: one file; the data goes to a hidden temporary beside `path`, is flushed to
  disk and renamed over `path` (`os.replace`), so a reader sees the old file or the new one, never a part.
- `write_json(path, doc)`: the same for a JSON document.
- `write_folder(out_dir, files)`: a set of files that belong together (a report): they are written into a
  hidden sibling folder, and that folder is swapped with `out_dir` in one step, so an interruption leaves
  the old set or the new one, never a mix (see `swap_folder`).
- `read_json(path)`: a JSON document, or `DocumentError` saying whether the file is missing or corrupt.
- `cache_key(parts)`, `CacheStamp` and `cached(...)`: an intermediate result a script keeps between runs
  (simulated recordings, a cohort, trained models, computed signals) is keyed by the SHA-256 of what made
  it (recipe, seed, subjects, frame size, input hashes, ...); the key and its parts are written beside the
  item (``NAME.cache-key.json``) once the item is complete, and the item is reused only when that key
  matches. On a mismatch the item is computed again and the reason is logged at INFO.
"""

from __future__ import annotations

import ctypes
import dataclasses
import errno
import hashlib
import json
import os
import secrets
import shutil
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Self, TypeVar

from .errors import ConfigError, DocumentError
from .log import logger

T = TypeVar("T")

TEMP_SUFFIX = ".partial"
"""Every temporary file or folder this module makes is hidden (a leading dot) and ends with this."""

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def temp_sibling(path: Path) -> Path:
    """A fresh hidden name beside `path` (``.NAME.PID.RANDOM.partial``)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{TEMP_SUFFIX}")


def _is_temp(name: str) -> bool:
    return name.startswith(".") and name.endswith(TEMP_SUFFIX)


class WholeOrNothing:
    """A writer used as a context manager: `close()` when the block ends cleanly, `abort()` (drop what was
    written) when an exception leaves it, so its output is written whole or not at all."""

    def close(self) -> object:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_new_file(path: Path, data: bytes) -> None:
    """Create the new file `path` (it must not exist; mode 0666 less the umask), write `data` and flush it
    to disk."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def fsync_dir(path: Path) -> None:
    """Flush a folder's entries to disk (best effort: not every platform or file system allows it)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: str | Path, data: bytes | str) -> Path:
    """Write `data` (text as UTF-8) to `path` whole: temporary beside it, flushed, renamed over it. The
    parent folder is created if missing; on failure `path` is as it was and no temporary is left."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(path)
    try:
        write_new_file(tmp, data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def json_text(
    doc: Any,
    *,
    indent: int | None = 2,
    sort_keys: bool = False,
    allow_nan: bool = True,
    default: Callable[[Any], Any] | None = None,
) -> str:
    """`doc` as JSON text with a final newline (the form every JSON file of spinefuse has)."""
    return json.dumps(doc, indent=indent, sort_keys=sort_keys, allow_nan=allow_nan, default=default) + "\n"


def write_json(
    path: str | Path,
    doc: Any,
    *,
    indent: int | None = 2,
    sort_keys: bool = False,
    allow_nan: bool = True,
    default: Callable[[Any], Any] | None = None,
) -> Path:
    """Write `doc` as JSON to `path` whole (`write_atomic`)."""
    text = json_text(doc, indent=indent, sort_keys=sort_keys, allow_nan=allow_nan, default=default)
    return write_atomic(path, text)


def read_json(path: str | Path, *, what: str = "JSON document", expect: type | None = dict) -> Any:
    """The JSON document in `path`, of type `expect` (None: any). Raises `DocumentError` with
    ``reason`` 'missing' when there is no such file and 'corrupt' when it cannot be read or parsed, or
    holds another type; the message names the file and what it should have held (`what`)."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise DocumentError(path, "missing", f"no {what} here") from None
    except IsADirectoryError:
        raise DocumentError(path, "corrupt", f"is a folder, not a {what}") from None
    except UnicodeDecodeError as exc:
        raise DocumentError(path, "corrupt", f"not a {what} (not UTF-8 text: {exc.reason})") from None
    except OSError as exc:
        raise DocumentError(path, "corrupt", f"cannot read the {what}: {exc.strerror or exc}") from None
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise DocumentError(path, "corrupt", f"not a valid {what} ({exc})") from None
    if expect is not None and not isinstance(doc, expect):
        raise DocumentError(
            path, "corrupt", f"a {what} must hold a JSON {_json_type(expect)}, not {_json_type(type(doc))}"
        )
    return doc


def _json_type(t: type) -> str:
    names = {dict: "object", list: "array", str: "string", int: "number", float: "number", bool: "boolean"}
    return names.get(t, "null" if t is type(None) else t.__name__)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux `renameat2(RENAME_EXCHANGE)`); False where that is unavailable."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    rc = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False  # the file system cannot exchange: fall back to two renames
    raise OSError(err, os.strerror(err), str(b))


def swap_folder(staged: Path, final: Path) -> None:
    """Put the complete folder `staged` in place of `final` (replaced if it exists; `staged` is gone after).

    Where the platform can exchange two paths in one step (Linux), readers see the old folder or the new
    one, never neither; elsewhere the old one is first renamed aside (hidden) and removed after, so an
    interruption between the two renames leaves no folder at `final` (the old one lies beside it, hidden),
    never a mix of old and new files."""
    if final.exists() and _exchange(staged, final):
        shutil.rmtree(staged, ignore_errors=True)  # the old folder, now at the staged name
        fsync_dir(final.parent)
        return
    old: Path | None = None
    if final.exists():
        old = final.with_name(f".{final.name}.old-{secrets.token_hex(4)}")
        os.replace(final, old)
    os.replace(staged, final)
    fsync_dir(final.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_folder(
    out_dir: str | Path,
    files: Mapping[str, bytes],
    *,
    owned: Collection[str] = (),
    writer: Callable[[Path, bytes], None] | None = None,
) -> dict[str, Path]:
    """Make `out_dir` hold exactly `files` (name → content), whole or not at all.

    The files are written into a hidden sibling folder, flushed, and that folder is swapped in
    (`swap_folder`). `out_dir` must be missing, empty, or hold only names of `files` or `owned` (older
    outputs of the same writer); a folder with anything else is refused with `ConfigError` before anything
    is written, since swapping it would remove what the writer does not own. On failure `out_dir` is as it
    was and no temporary is left. `writer` writes one new file (default `write_new_file`)."""
    out_dir = Path(out_dir)
    allowed = set(files) | set(owned)
    if out_dir.is_dir():
        foreign = sorted(p.name for p in out_dir.iterdir() if p.name not in allowed and not _is_temp(p.name))
        if foreign:
            shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
            raise ConfigError(
                f"{out_dir}: holds files that are not part of this output ({shown}); writing it there "
                "would replace them: choose an empty folder (or a new one)"
            )
    elif out_dir.exists():
        raise ConfigError(f"{out_dir}: is a file, not a folder")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staged = temp_sibling(out_dir)
    write = writer or write_new_file
    try:
        staged.mkdir()
        for name, data in files.items():
            write(staged / name, data)
        fsync_dir(staged)
        swap_folder(staged, out_dir)
    finally:
        if staged.exists():
            shutil.rmtree(staged, ignore_errors=True)
    return {name: out_dir / name for name in files}


# ------------------------------------------------------------------------------------------ cache keys
CACHE_KEY_SUFFIX = ".cache-key.json"
"""The key of a cached item ``NAME`` (file or folder) lives beside it, in ``NAME.cache-key.json``."""
cache_logger = logger.getChild("cache")
"""``spinefuse.cache``: which cached items are reused, made, or made again and why (INFO)."""


def _canonical(value: Any) -> Any:
    """`json.dumps` fallback for cache keys: configs by ``to_dict()``, other dataclasses field by field,
    paths as text, sets sorted, NumPy values as Python ones."""
    to_dict = getattr(value, "to_dict", None)
    if callable(to_dict) and not isinstance(value, type):
        return to_dict()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, set | frozenset):
        return sorted(value, key=repr)
    tolist = getattr(value, "tolist", None)  # NumPy arrays and scalars, without importing NumPy
    if callable(tolist):
        return tolist()
    raise TypeError(f"cannot key a cache on a {type(value).__name__} ({value!r})")


def canonical_parts(parts: Mapping[str, Any]) -> dict[str, Any]:
    """`parts` as plain JSON values (tuples as lists, configs as dicts), the form a key is computed from
    and stored in."""
    doc: dict[str, Any] = json.loads(json.dumps(dict(parts), default=_canonical, allow_nan=True))
    return doc


def sha256_json(doc: Any) -> str:
    """SHA-256 of a JSON document in canonical form (sorted keys, no spaces; what JSON cannot hold by its
    ``str``)."""
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def cache_key(parts: Mapping[str, Any]) -> str:
    """Hex SHA-256 of `parts` (what made a cached item: recipe or config dict, seed, subjects, frame size,
    family, input hashes, ...) as canonical JSON: keys sorted, no spaces, tuples as lists, configs by their
    ``to_dict()``. Equal parts give equal keys whatever the order of their keys; a value that JSON cannot
    hold raises TypeError rather than being keyed by its ``repr``."""
    text = json.dumps(canonical_parts(parts), sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def cache_stamp_path(item: str | Path) -> Path:
    """Where the key of the cached file or folder `item` is kept: ``item.cache-key.json`` beside it (never
    inside a folder, so removing or replacing the folder cannot leave a stamp claiming it)."""
    item = Path(item)
    return item.with_name(item.name + CACHE_KEY_SUFFIX)


@dataclasses.dataclass(frozen=True)
class CacheStamp:
    """The key a cached `item` (file or folder, with the files it `needs`) must carry to be reused:
    `cache_key(parts)`.

    `write()` records the key with its parts beside the item once the item is complete; `stale_reason()`
    says why an item on disk cannot be reused (None when it can); `clear()` removes the record before the
    item is computed again, so that an interrupted recomputation is never taken for a finished one."""

    item: Path
    parts: Mapping[str, Any]
    needs: tuple[Path, ...] = ()
    """Files that must exist too for the item to be reused (e.g. the checkpoints inside a folder)."""

    @property
    def path(self) -> Path:
        return cache_stamp_path(self.item)

    @property
    def key(self) -> str:
        return cache_key(self.parts)

    def read(self) -> dict[str, Any] | None:
        """The stored record (``{"key": ..., "parts": {...}}``), or None when there is none or it is
        unreadable."""
        try:
            doc = read_json(self.path, what="cache key")
        except DocumentError:
            return None
        return doc if isinstance(doc.get("key"), str) else None

    def stale_reason(self) -> str | None:
        """None when `item` exists and its stored key is this key; otherwise why it cannot be reused:
        no item, no (readable) key, or which parts differ (``seed: 0 → 1``)."""
        if not self.item.exists():
            return f"no cached {self.item.name}"
        missing = [p.name for p in self.needs if not p.exists()]
        if missing:
            return f"{', '.join(missing)} missing"
        stored = self.read()
        if stored is None:
            state = "unreadable" if self.path.exists() else "missing"
            return f"its cache key ({self.path.name}) is {state}"
        if stored["key"] == self.key:
            return None
        stored_parts = stored.get("parts")
        old = _leaves(stored_parts if isinstance(stored_parts, dict) else {})
        new = _leaves(canonical_parts(self.parts))
        changed = [
            f"{name}: {_short(old.get(name, _NONE))} → {_short(new.get(name, _NONE))}"
            for name in sorted(set(old) | set(new))
            if old.get(name, _NONE) != new.get(name, _NONE)
        ]
        if len(changed) > 5:
            changed = [*changed[:5], f"{len(changed) - 5} more"]
        return "made with other settings (" + ("; ".join(changed) or "another key") + ")"

    def matches(self) -> bool:
        """Whether `item` exists and was made by these parts."""
        return self.stale_reason() is None

    def write(self) -> Path:
        """Record this key and its parts beside the item (whole, `write_json`)."""
        return write_json(self.path, {"key": self.key, "parts": canonical_parts(self.parts)}, sort_keys=True)

    def clear(self) -> None:
        """Remove the record (before the item is computed again)."""
        self.path.unlink(missing_ok=True)


_NONE = "(none)"


def _leaves(doc: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested JSON objects as dotted names → values (``plan.subject.bmi``), to say which parts changed."""
    out: dict[str, Any] = {}
    for name, value in doc.items():
        if isinstance(value, dict) and value:
            out |= _leaves(value, f"{prefix}{name}.")
        else:
            out[f"{prefix}{name}"] = value
    return out


def _short(value: Any, limit: int = 60) -> str:
    text = value if value is _NONE else json.dumps(value, sort_keys=True, default=str)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def cached(
    stamp: CacheStamp, compute: Callable[[], T], load: Callable[[], T], *, what: str = "cached result"
) -> T:
    """`load()` the item of `stamp` when it was made by the stamp's parts; otherwise `compute()` it (which
    writes the item) and record the key. A stale item (made by other parts, or without a key) is logged at
    INFO with the reason; its key is removed before computing, so a run interrupted while computing leaves
    no key claiming a half-made item."""
    reason = stamp.stale_reason()
    if reason is None:
        cache_logger.info("%s: reusing %s (cache key %s)", what, stamp.item, stamp.key[:12])
        return load()
    if stamp.item.exists():
        cache_logger.info("%s: cache %s is stale, %s; computing it again", what, stamp.item, reason)
    else:
        cache_logger.info("%s: %s; computing it", what, reason)
    stamp.clear()
    result = compute()
    stamp.write()
    return result
