"""The `spinefuse` command line: a thin Typer front end over the library."""

import time

STARTED = time.perf_counter()
"""When the command line's package was first imported [s, `time.perf_counter`]: the start of `startup` in
report.json's `timings_s` (the interpreter's own start, ~30 ms, comes before)."""
