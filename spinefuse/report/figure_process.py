"""levels.png drawn by a helper process that imports matplotlib while the analysis runs.

In a fresh `spinefuse analyze` of a short recording, matplotlib's import and the figure took about 0.65 s
of a 1.7-s process (benchmarks/README.md): the import is Python holding the GIL, so in a background thread
it slowed the localisers beside it and the figure still waited for it. `FigureProcess` starts
`python -m spinefuse.report.drawing` before the analysis: the helper imports matplotlib on the other core,
then reads `figure_data`'s output on its stdin (`drawing.encode_request`) and answers with the PNG on its
stdout, drawn by the same code (`drawing.data_png`), so the bytes are those drawn here.

Whatever goes wrong with the helper (it cannot start, dies, answers with something else, takes longer
than `timeout_s`), the figure is drawn in this process instead: the report is the same, only slower.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from types import TracebackType
from typing import TYPE_CHECKING

from ..log import logger
from .drawing import PNG_DPI, encode_request

if TYPE_CHECKING:
    from ..results import Analysis

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class FigureProcess:
    """The helper process (module docstring); `png(analysis)` gives levels.png, and `close` (or leaving the
    `with` block) ends the helper if it is still running. Importing this module is cheap (neither numpy nor
    the rest of the report), so that a command can start the helper first. On a single core the helper
    would only compete with the analysis: none is started and the figure is drawn here."""

    def __init__(self, timeout_s: float = 60.0, command: Sequence[str] | None = None) -> None:
        self.timeout_s = timeout_s
        self._proc: subprocess.Popen[bytes] | None = None
        if (os.cpu_count() or 1) < 2:
            return
        try:
            self._proc = subprocess.Popen(
                list(command or (sys.executable, "-m", "spinefuse.report.drawing")),
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
            )
        except OSError as exc:
            logger.debug("figure helper did not start (%s): levels.png is drawn in this process", exc)

    def png(self, analysis: Analysis, dpi: int = PNG_DPI) -> bytes:
        """levels.png of `analysis`: from the helper, else drawn in this process."""
        from .figure import figure_data, figure_png

        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                out, err = proc.communicate(
                    encode_request(figure_data(analysis), dpi), timeout=self.timeout_s
                )
            except (OSError, TypeError, ValueError, subprocess.TimeoutExpired) as exc:
                proc.kill()
                proc.communicate()
                out, err = b"", str(exc).encode()
            if proc.returncode == 0 and out.startswith(PNG_SIGNATURE):
                return out
            why = err.decode(errors="replace").strip().splitlines()[-1:] or [f"exit {proc.returncode}"]
            logger.debug("figure helper failed (%s): levels.png is drawn in this process", why[0])
        return figure_png(analysis, dpi)

    def close(self) -> None:
        """End the helper if `png` has not used it."""
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.kill()
            proc.communicate()

    def __enter__(self) -> FigureProcess:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
