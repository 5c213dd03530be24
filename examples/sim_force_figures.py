"""Figures of simulated force traces, in the manner of the paper's force figures (SIMULATED data).

1. Tangential force along the spine at set points 2, 10 and 15 N, for a subject with BMI < 23 and one with
   BMI > 23 (the paper's force-vs-set-point figure).
2. The force trace over a single vertebra: tangential and normal components against position, with the
   spinous process's labelled extent.

The logic lives in `spinefuse.figures.force`; this is a thin caller.

    python examples/sim_force_figures.py examples/figures
"""

from __future__ import annotations

import sys
from pathlib import Path

from spinefuse.figures import figure_force_over_vertebra, figure_force_vs_setpoint, write_figures


def main(out: Path) -> None:
    results = [figure_force_vs_setpoint(), figure_force_over_vertebra()]
    index = write_figures(results, out, title="Simulated force figures")
    print(f"wrote {', '.join(r.name for r in results)} (PDF, SVG, PNG) and {index}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("examples/figures"))
