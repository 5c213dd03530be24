"""Background imports (`spinefuse.imports`): modules imported on another thread, in order, once; a failure
there is harmless and the real error comes where the module is imported; `analyze_session` queues what it
is given, and the CLI's report figure is imported that way."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from spinefuse.imports import import_in_background, wait_for_imports


@pytest.fixture
def modules(tmp_path: Path) -> Iterator[Path]:
    """A folder on `sys.path` for throw-away modules; they are forgotten afterwards."""
    sys.path.insert(0, str(tmp_path))
    before = set(sys.modules)
    try:
        yield tmp_path
    finally:
        sys.path.remove(str(tmp_path))
        for name in set(sys.modules) - before:
            if name.startswith("sfbg_"):
                del sys.modules[name]


def _module(folder: Path, name: str, body: str) -> None:
    (folder / f"{name}.py").write_text(textwrap.dedent(body))


RECORDS = """
import threading, time
import sfbg_log
time.sleep(0.05)
sfbg_log.imported.append((__name__, threading.current_thread().name))
"""


def test_queued_modules_are_imported_in_order_on_one_other_thread(modules: Path) -> None:
    _module(modules, "sfbg_log", "imported = []\n")
    for name in ("sfbg_a", "sfbg_b"):
        _module(modules, name, RECORDS)
    import sfbg_log  # type: ignore[import-not-found]

    import_in_background("sfbg_a", "sfbg_b", "sfbg_a")
    import_in_background("sfbg_b")  # queued already: not imported twice
    wait_for_imports("sfbg_a", "sfbg_b")
    assert "sfbg_a" in sys.modules and "sfbg_b" in sys.modules
    assert [name for name, _ in sfbg_log.imported] == ["sfbg_a", "sfbg_b"]
    threads = {thread for _, thread in sfbg_log.imported}
    assert threads == {"spinefuse-imports"} and threading.current_thread().name not in threads


def test_a_failed_background_import_is_harmless_and_fails_again_where_used(modules: Path) -> None:
    _module(modules, "sfbg_broken", "raise RuntimeError('broken on purpose')\n")
    _module(modules, "sfbg_fine", "VALUE = 7\n")
    import_in_background("sfbg_broken", "sfbg_fine")
    wait_for_imports("sfbg_broken", "sfbg_fine")
    assert "sfbg_broken" not in sys.modules
    assert sys.modules["sfbg_fine"].VALUE == 7  # the queue went on after the failure
    with pytest.raises(RuntimeError, match="broken on purpose"):
        import sfbg_broken  # type: ignore[import-not-found]  # noqa: F401


def test_waiting_for_a_module_never_queued_returns_at_once() -> None:
    done = threading.Event()
    waiter = threading.Thread(target=lambda: (wait_for_imports("sfbg_never_queued"), done.set()))
    waiter.start()
    waiter.join(timeout=5.0)
    assert done.is_set()


CHILD = r"""
import json, sys
from spinefuse.analyze import AnalyzeOptions, analyze_session
from spinefuse.fusion.bundle import load_bundle
from spinefuse.imports import wait_for_imports
from spinefuse.report import FIGURE_MODULES
queue = FIGURE_MODULES if sys.argv[3] == "figure" else ()
before = "matplotlib" in sys.modules
options = AnalyzeOptions(reliance=False)
analyze_session(sys.argv[1], load_bundle(sys.argv[2]), options, background_imports=queue)
wait_for_imports(*FIGURE_MODULES)
print(json.dumps({"before": before, "after": all(m in sys.modules for m in FIGURE_MODULES)}))
"""


@pytest.mark.parametrize("queued", [True, False])
def test_analyze_session_imports_what_it_is_given(
    queued: bool, labelled_session: Path, tiny_bundle: Path
) -> None:
    args = [str(labelled_session), str(tiny_bundle), "figure" if queued else "none"]
    out = subprocess.run(
        [sys.executable, "-c", CHILD, *args], capture_output=True, text=True, check=True, timeout=300
    )
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc == {"before": False, "after": queued}
