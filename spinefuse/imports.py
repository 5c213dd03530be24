"""Importing heavy modules in a background thread, so that their import overlaps other work.

Importing scipy.signal takes about 0.6 s and matplotlib about 0.4 s on a 2-core machine, a large part of a
short `spinefuse analyze`. Most of that time is spent in Python and holds the GIL, but the work it can
overlap does not: hashing the recording (`hashlib` releases the GIL on large buffers) and scoring frames
(native inference). `import_in_background(*names)` queues the modules on one daemon thread that imports
them in order; `wait_for_imports(*names)` blocks until those queued have been tried.

A failed background import is only logged (at debug level): the module is then not in `sys.modules`, and
the code that needs it imports it again and meets the real error there. Code that imports a queued module
without waiting is still correct: Python's per-module import locks make it wait for the thread.
"""

from __future__ import annotations

import importlib
import sys
import threading
from collections import deque

from .log import logger

_cond = threading.Condition()
_pending: deque[str] = deque()
_queued: set[str] = set()
_tried: set[str] = set()
_worker: threading.Thread | None = None


def _run() -> None:
    global _worker
    while True:
        with _cond:
            if not _pending:
                _worker = None
                _cond.notify_all()
                return
            name = _pending.popleft()
        try:
            importlib.import_module(name)
        except BaseException as exc:  # whoever needs the module meets the error itself
            logger.debug("importing %s in the background failed: %s", name, exc)
        with _cond:
            _tried.add(name)
            _cond.notify_all()


def import_in_background(*names: str) -> None:
    """Queue `names` (dotted module names) for import on the background thread, in order; a module that is
    imported or queued already is skipped. Returns at once."""
    global _worker
    with _cond:
        for name in names:
            if name in _queued or name in sys.modules:
                continue
            _queued.add(name)
            _pending.append(name)
        if _pending and _worker is None:
            _worker = threading.Thread(target=_run, name="spinefuse-imports", daemon=True)
            _worker.start()


def wait_for_imports(*names: str) -> None:
    """Block until every one of `names` that was queued has been imported (or its import has failed);
    names never queued return at once."""
    with _cond:
        _cond.wait_for(lambda: all(n not in _queued or n in _tried for n in names))
