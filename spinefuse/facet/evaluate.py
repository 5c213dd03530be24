"""Facet-joint planes from a paramedian-sagittal sweep, and the paper's facet scoring.

The paper's facet application: at the chosen level the probe turns 90° and sweeps laterally across
the back; a frame classifier gives each frame a facet probability, and the two most probable frames are
the left and right facet planes.

`detect_facet_planes` picks, along the sweep, the most probable frame, then the most probable *peak*
(a sample at least as probable as its neighbours along the sweep) at least `min_separation_mm` away from
it: the two facet joints of one vertebra lie on either side of the midline (simulated offsets 14–20 mm, so
28–40 mm apart), and the frames beside the first peak, which are just as bright, must not become the second
plane.

Side convention: positions are along the sweep, from the first pose sample, increasing in the direction of
travel (`spinefuse.signals.grid`). The plane crossed first (smaller position) is `first_side` (data_schema:
`side` is the subject's side). `first_side_of` reads it from a recording's metadata: its
`sweep_first_side` ('right' or 'left'), written by the simulator (`spinefuse.sim.sweep`) and the capture
driver (`spinefuse.robot.capture`), both of which sweep from the subject's right to the left by default
(`spinefuse.protocol.SWEEP_FIRST_SIDE`); for a recording without it, its `scan_direction` text ('left to
right …' makes 'left' the first side, anything else 'right', as the simulator's "right to left (lateral)").

Scoring (the paper): the error of a plane is the absolute distance [mm] along the sweep between the
detected and the labelled plane of the same side; a plane within 5 mm is clinically effective. The paper,
4 test subjects × 5 vertebrae × 2 facets = 40: 37/40 within 5 mm at 2.08 ± 2.63 mm, the other 3 at
8.43 ± 8.98 mm (`spinefuse.paper.FACETS`). Standard deviations here are numpy's population std (`ddof=0`)
unless told otherwise; the paper does not say which.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..config import Config
from ..errors import ConfigError, InputError, SignalError
from ..io.session import FacetPlane
from ..log import logger
from ..paper import FACETS
from ..protocol import SIDES as SIDES
from ..protocol import other_side
from ..table import Table, markdown_table

DEFAULT_MIN_SEPARATION_MM = 15.0
"""Default minimum distance [mm] between the two planes: about half the smallest expected distance
between a vertebra's left and right facet joints (simulated 28–40 mm)."""
CLINICAL_THRESHOLD_MM = FACETS.threshold_mm
"""A facet plane within this distance [mm] of the labelled one is clinically effective (the paper)."""


@dataclass(frozen=True)
class DetectedPlane(Config):
    """One detected facet plane: the side, its position along the sweep [mm], its probability and the index
    of its sample in the arrays given to `detect_facet_planes`."""

    side: str
    position_mm: float
    probability: float
    index: int


def first_side_of(metadata: Mapping[str, Any] | str | None) -> str:
    """The side crossed first by a lateral sweep, from its session metadata (or its `scan_direction` alone).

    The rule: the metadata's `sweep_first_side` when present ('right' or 'left'; anything else raises
    `ConfigError`); otherwise the `scan_direction` text: 'left' when it starts with 'left' ('left to right
    …'), else 'right' (the simulator's 'right to left (lateral)', and the default when nothing is said). When
    both are given and `scan_direction` names the other side first, `sweep_first_side` wins, with a warning.
    """
    if isinstance(metadata, Mapping):
        direction = metadata.get("scan_direction")
        explicit = metadata.get("sweep_first_side")
    else:
        direction, explicit = metadata, None
    text = str(direction or "").strip().lower()
    from_text = "left" if text.startswith("left") else "right"
    if explicit is None:
        return from_text
    if explicit not in SIDES:
        raise ConfigError(f"sweep_first_side must be 'right' or 'left', not {explicit!r}")
    if text.startswith(("left", "right")) and from_text != explicit:
        logger.warning(
            "the metadata says sweep_first_side %r but scan_direction %r; the sweep_first_side is used",
            explicit,
            direction,
        )
    return str(explicit)


def detect_facet_planes(
    positions_mm: npt.ArrayLike,
    probability: npt.ArrayLike,
    min_separation_mm: float = DEFAULT_MIN_SEPARATION_MM,
    *,
    first_side: str = "right",
) -> dict[str, DetectedPlane]:
    """The left and right facet planes of one sweep: {side: DetectedPlane}.

    Plane 1 is the most probable sample; plane 2 the most probable peak (a sample at least as probable as
    its neighbours along the sweep, the ends compared with their one neighbour) lying at least
    `min_separation_mm` from plane 1; when no peak lies that far, the most probable such sample. The plane
    at the smaller position is `first_side` (see the module docstring). Samples with a non-finite position
    or probability are ignored; ties go to the earlier sample. Raises `SignalError` when no two samples lie
    `min_separation_mm` apart.
    """
    s = np.asarray(positions_mm, dtype=np.float64)
    p = np.asarray(probability, dtype=np.float64)
    if s.shape != p.shape or s.ndim != 1:
        raise InputError(f"positions {s.shape} and probabilities {p.shape} must be 1-D of one length")
    if not np.isfinite(min_separation_mm) or min_separation_mm <= 0:
        raise ConfigError(
            f"the minimum separation must be a positive number of mm, not {min_separation_mm!r}"
        )
    other = other_side(first_side)
    ok = np.flatnonzero(np.isfinite(s) & np.isfinite(p))
    if len(ok) < 2:
        raise SignalError(f"{len(ok)} frame(s) with a finite position and probability; two planes need 2")
    ok = ok[np.argsort(s[ok], kind="stable")]  # sample indices in sweep order
    ss, pp = s[ok], p[ok]
    first = int(np.argmax(pp))
    far = np.abs(ss - ss[first]) >= min_separation_mm
    if not np.any(far):
        raise SignalError(
            f"the sweep spans {float(np.ptp(ss)):.1f} mm: no two frames lie the minimum separation "
            f"({min_separation_mm:g} mm) apart"
        )
    left_ok = np.r_[True, pp[1:] >= pp[:-1]]
    right_ok = np.r_[pp[:-1] >= pp[1:], True]
    candidates = far & left_ok & right_ok
    if not np.any(candidates):
        candidates = far
    masked = np.where(candidates, pp, -np.inf)
    second = int(np.argmax(masked))
    lo, hi = sorted((first, second), key=lambda k: (ss[k], k))
    return {
        first_side: DetectedPlane(first_side, float(ss[lo]), float(pp[lo]), int(ok[lo])),
        other: DetectedPlane(other, float(ss[hi]), float(pp[hi]), int(ok[hi])),
    }


def labelled_positions(labels: Iterable[FacetPlane], level: str | None = None) -> dict[str, float]:
    """{side: position_mm} of labelled facet planes (of `level` only, when given). A side labelled twice
    raises `ConfigError`; planes without a position are left out (convert their `t_ns` first)."""
    out: dict[str, float] = {}
    for plane in labels:
        if (level is not None and plane.level != level) or plane.position_mm is None:
            continue
        if plane.side in out:
            raise ConfigError(
                f"the labels give the {plane.side} facet plane twice"
                + (f" for {level}" if level else "")
                + "; pick a level"
            )
        out[plane.side] = float(plane.position_mm)
    return out


def facet_errors(
    detected: Mapping[str, DetectedPlane | float],
    labels: Iterable[FacetPlane] | Mapping[str, float],
    level: str | None = None,
) -> dict[str, float]:
    """Per side labelled in both: |detected − labelled| position along the sweep [mm].

    `labels` are `FacetPlane`s (with `position_mm`; of `level` only, when given) or {side: position_mm}.
    """
    truth = dict(labels) if isinstance(labels, Mapping) else labelled_positions(labels, level)
    out: dict[str, float] = {}
    for side in SIDES:
        if side in detected and side in truth:
            d = detected[side]
            position = d.position_mm if isinstance(d, DetectedPlane) else float(d)
            out[side] = abs(position - float(truth[side]))
    return out


@dataclass(frozen=True)
class FacetTable(Config):
    """The paper's facet summary: planes within the threshold with their error mean ± std [mm], and the
    others with theirs. Means and stds are None where a group is empty."""

    n: int
    within: int
    within_mean_mm: float | None
    within_std_mm: float | None
    beyond: int
    beyond_mean_mm: float | None
    beyond_std_mm: float | None
    threshold_mm: float = CLINICAL_THRESHOLD_MM
    ddof: int = 0

    def to_table(self, paper: FacetTable | None = None, title: str = "ours") -> Table:
        """Rows within / beyond the threshold: planes of n and error mean ± std [mm], ours (columns named
        `title`) and the paper's (`paper`, default `PAPER_FACETS`)."""
        paper = PAPER_FACETS if paper is None else paper
        t = f"{self.threshold_mm:g} mm"
        rows = tuple(
            (
                name,
                f"{mine[0]}/{self.n}",
                _fmt(mine[1], mine[2]),
                f"{theirs[0]}/{paper.n}",
                _fmt(theirs[1], theirs[2]),
            )
            for name, mine, theirs in (
                (f"within {t}", self._group(True), paper._group(True)),
                (f"beyond {t}", self._group(False), paper._group(False)),
            )
        )
        headers = (
            "facet planes",
            f"{title}: planes",
            f"{title}: error [mm]",
            "paper: planes",
            "paper: error [mm]",
        )
        return Table(headers, rows)

    def markdown(self, paper: FacetTable | None = None, title: str = "ours") -> str:
        """`to_table` as a Markdown pipe table, ending in a newline."""
        return markdown_table(self.to_table(paper, title)) + "\n"

    def _group(self, within: bool) -> tuple[int, float | None, float | None]:
        if within:
            return self.within, self.within_mean_mm, self.within_std_mm
        return self.beyond, self.beyond_mean_mm, self.beyond_std_mm


def _fmt(mean: float | None, std: float | None) -> str:
    if mean is None:
        return "–"
    return f"{mean:.2f} ± {std:.2f}" if std is not None else f"{mean:.2f}"


PAPER_FACETS = FacetTable(**FACETS._asdict())
"""The paper's facet result (`spinefuse.paper.FACETS`): 4 test subjects × 5 vertebrae × 2 facets."""


def facet_table(
    errors: Sequence[float], threshold_mm: float = CLINICAL_THRESHOLD_MM, *, ddof: int = 0
) -> FacetTable:
    """Count the errors [mm] below `threshold_mm` (strictly: '< 5 mm is clinically effective') and give the
    mean ± std (numpy, `ddof`) of those within and of those beyond. Non-finite errors raise `ValueError`."""
    e = np.asarray(list(errors), dtype=np.float64)
    if not np.all(np.isfinite(e)):
        raise InputError("facet errors must be finite numbers of mm")
    inside, outside = e[e < threshold_mm], e[e >= threshold_mm]

    def stats(v: FloatArray) -> tuple[float | None, float | None]:
        if len(v) == 0:
            return None, None
        return float(np.mean(v)), (float(np.std(v, ddof=ddof)) if len(v) > ddof else None)

    (wm, ws), (bm, bs) = stats(inside), stats(outside)
    return FacetTable(len(e), len(inside), wm, ws, len(outside), bm, bs, float(threshold_mm), ddof)


def chance_errors(
    positions_mm: npt.ArrayLike,
    labels: Mapping[str, float],
    min_separation_mm: float = DEFAULT_MIN_SEPARATION_MM,
    *,
    first_side: str = "right",
    draws: int = 200,
    seed: int = 0,
) -> list[float]:
    """The errors [mm] of an uninformed detector on one sweep: `draws` times, independent uniform random
    probabilities per frame, planes picked by `detect_facet_planes`; every side's error of every draw.
    The baseline a trained classifier has to beat (its expected table is `facet_table` of these)."""
    s = np.asarray(positions_mm, dtype=np.float64)
    rng = np.random.default_rng(seed)
    out: list[float] = []
    for _ in range(draws):
        planes = detect_facet_planes(s, rng.random(len(s)), min_separation_mm, first_side=first_side)
        out.extend(facet_errors(planes, labels).values())
    return out
