"""What report.md and report.html say, as renderer-neutral blocks (headings, paragraphs, tables …).

`report_blocks` decides the content once; `markdown` and `html` only render it, so both pages say the same.
Block text is plain (renderers escape it). Units are in the table headers. `Table` is spinefuse's one table
type (`spinefuse.table`), rendered by the same functions everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..evaluate.levels import table_iv
from ..fusion.localiser import RELIANCE_MIN_DROP
from ..levels.scheme import CORRECT_IOU, LEVELS
from ..notice import SESSION_BANNER
from ..table import Table
from .document import session_name

if TYPE_CHECKING:
    from ..results import Analysis, LevelResult, MethodResult


@dataclass(frozen=True)
class Heading:
    level: int
    text: str


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Banner:
    """A warning that must not be missed (the SIMULATED banner)."""

    text: str


@dataclass(frozen=True)
class Bullets:
    items: tuple[str, ...]


@dataclass(frozen=True)
class Image:
    """The result figure."""

    alt: str
    caption: str


Block = Heading | Paragraph | Banner | Bullets | Table | Image

SIMULATED_BANNER = SESSION_BANNER
"""The banner of a simulated session's report (`notice.SESSION_BANNER`)."""
NOT_PREDICTED = "–"


def mm(value: float | None) -> str:
    """A position or length [mm] as shown in the reports (0.1 mm)."""
    return NOT_PREDICTED if value is None else f"{value:.1f}"


def base_mm(level: LevelResult) -> tuple[str, str, str]:
    """The robot base position of a level, x/y/z [mm]."""
    if level.base_position_m is None:
        return (NOT_PREDICTED,) * 3
    x, y, z = (f"{v * 1000.0:.1f}" for v in level.base_position_m)
    return x, y, z


def _pct(share: float) -> str:
    return f"{100.0 * share:.0f}"


def _num(value: float | None, fmt: str = ".2f") -> str:
    if value is None or value != value:  # None or NaN
        return NOT_PREDICTED
    return format(value, fmt)


def _summary(analysis: Analysis) -> list[Block]:
    grid = analysis.signals.grid
    labels = analysis.labels
    labelled = (
        "labelled (" + ", ".join(s.level for s in labels.levels) + "): methods are scored against the labels"
        if labels is not None
        else "no level labels: predictions only, no scores"
    )
    return [
        Bullets(
            (
                f"Recording: {analysis.source}",
                f"Input SHA-256: {analysis.input_sha256}",
                f"Duration: {analysis.duration_s:.2f} s; grid: {grid.n} samples every {grid.step_mm:g} mm, "
                f"{mm(grid.start_mm)} to {mm(grid.end_mm)} mm along the scan",
                f"Labels: {labelled}",
                f"Created: {analysis.created}",
            )
        )
    ]


def _signals(analysis: Analysis) -> list[Block]:
    sig = analysis.signals
    rows = []
    if sig.force is not None:
        rows.append(("force", "computed", str(sig.force.config.get("name", "")), sig.force.description))
    else:
        rows.append(("force", "missing", "", sig.missing.get("force", "no force signal")))
    if sig.us is not None:
        source = (
            "frames scored by the frame CNN" if sig.us.source == "frames" else "a recorded probability stream"
        )
        detail = f"from {source}"
        detail += f"; {100.0 * sig.us.bridged_fraction:.1f} % of the grid bridged over frame drops"
        rows.append(("ultrasound", "computed", str(sig.us.config.get("name", "")), detail))
    else:
        rows.append(("ultrasound", "missing", "", sig.missing.get("us", "no ultrasound signal")))
    return [Heading(2, "Signals"), Table(("Signal", "Status", "Filter preset", "Details"), tuple(rows))]


def _force_convention(analysis: Analysis) -> list[Block]:
    """Which body's force the along-spine force was taken to be, and on what evidence."""
    force = analysis.signals.force
    decision = force.convention if force is not None else None
    if decision is None:
        return []
    rows = tuple(
        (
            e.name,
            _num(e.figure, "+.3g"),
            e.implies or "undecided",
            e.strength,
            "–" if e.p_value is None else f"{e.p_value:.3g} (5 % threshold {_num(e.null_threshold, '.3g')})",
            e.detail,
        )
        for e in decision.evidence
    )
    return [
        Heading(2, "Force convention"),
        Paragraph(f"Along-spine force: {decision.summary()}."),
        Table(
            ("Evidence", "Figure", "Implies", "Strength", "p against its null", "How it was measured"), rows
        ),
    ]


def _signal_check(analysis: Analysis) -> list[Block]:
    """Whether each signal carries a vertebral pattern, and the recording against the trained ranges."""
    from ..fusion.ranges import FIGURES

    out: list[Block] = []
    config = analysis.options.get("signal_check") or {}
    if analysis.signal_quality:
        band = config.get("band_mm") or ["?", "?"]
        rows = []
        for q in analysis.signal_quality.values():
            t = q.thresholds
            period = mm(q.dominant_period_mm)
            contrast = NOT_PREDICTED if q.contrast is None else f"{q.contrast:.3f} (≥ {t['contrast']:g})"
            rows.append(
                (
                    q.name,
                    "yes" if q.informative else "not informative here",
                    f"{q.band_fraction:.2f} (≥ {t['band_fraction']:g})",
                    f"{q.autocorrelation:.2f} (≥ {t['autocorrelation']:g})",
                    period,
                    contrast,
                )
            )
        enabled = config.get("enabled", True)
        out += [
            Heading(2, "Signal check"),
            Paragraph(
                "Each signal is checked for a vertebral pattern before it is used: the share of its power "
                f"at wavelengths of {band[0]:g}–{band[1]:g} mm along the spine (band fraction), the "
                "autocorrelation at its highest peak with a lag in that band (the dominant period), and for "
                "the ultrasound probability its robust range (5th–95th percentile, contrast). "
                + (
                    "A method reading only a signal that fails abstains; fusion runs without it."
                    if enabled
                    else "The check is off: the figures are shown, no method abstained on them."
                )
            ),
            Table(
                (
                    "Signal",
                    "Vertebral pattern",
                    "Band fraction",
                    "Autocorrelation peak",
                    "Dominant period [mm]",
                    "Contrast",
                ),
                tuple(rows),
            ),
        ]
        agreement = analysis.signal_agreement
        if agreement is not None:
            verdict = "they agree" if agreement.agrees else "they do not agree"
            use = (
                "Fusion reads both signals when one or neither passes alone but they agree."
                if agreement.acted_on
                else "Not acted on: its threshold holds for the spatial filters only."
            )
            out.append(
                Paragraph(
                    f"Force against ultrasound: {agreement.figures()}, threshold |r|·√mm ≥ "
                    f"{agreement.thresholds['agreement']:g} with each band fraction ≥ "
                    f"{agreement.thresholds['band_fraction']:g}: {verdict}. {use}"
                )
            )
    scan, trained = analysis.scan, analysis.trained_ranges
    if scan is None:
        return out
    out.append(Heading(3, "Trained ranges"))
    if trained is None:
        out.append(Paragraph("Trained ranges unknown: the model bundle does not record them."))
        return out
    tolerance = (analysis.options.get("ranges") or {}).get("tolerance", 0.0)
    figure_rows: list[tuple[str, str, str, str]] = []
    for name, (label, unit) in FIGURES.items():
        value, span = getattr(scan, name), getattr(trained, name)
        inside = "–"
        if value is not None and span is not None:
            ok = span[0] * (1 - tolerance) <= value <= span[1] * (1 + tolerance)
            inside = "yes" if ok else "no: outside"
        where = f" ({scan.period_source})" if name == "vertebral_period_mm" and scan.period_source else ""
        shown = NOT_PREDICTED if value is None else f"{value:.1f}{where}"
        figure_rows.append((f"{label} [{unit}]", shown, _span(span), inside))
    out += [
        Paragraph(
            f"The recording's figures beside the ranges of the {trained.n_sessions} training sessions; a "
            f"figure more than {100 * tolerance:.0f} % outside its range is warned about."
        ),
        Table(("Figure", "This recording", "Trained range", "Inside"), tuple(figure_rows)),
    ]
    return out


def _level_table(method: MethodResult) -> Table:
    with_reliance = any(lv.reliance is not None for lv in method.levels)
    headers = [
        "Level",
        "Start [mm]",
        "End [mm]",
        "Centre [mm]",
        "Robot base x [mm]",
        "Robot base y [mm]",
        "Robot base z [mm]",
        "Confidence [0-1]",
        "Runs",
    ]
    if with_reliance:
        headers += ["Relied on force [%]", "Relied on US [%]", "Either [%]"]
    rows = []
    for lv in method.levels:
        row = [
            lv.level,
            mm(lv.start_mm),
            mm(lv.end_mm),
            mm(lv.centre_mm),
            *base_mm(lv),
            f"{lv.confidence:.2f}" + (" (abstained)" if lv.abstained else ""),
        ]
        row.append(str(lv.n_runs))
        if with_reliance:
            r = lv.reliance
            row += [_pct(r["force"]), _pct(r["us"]), _pct(r["either"])] if r else [NOT_PREDICTED] * 3
        rows.append(tuple(row))
    return Table(tuple(headers), tuple(rows))


def _predictions(analysis: Analysis) -> list[Block]:
    out: list[Block] = [
        Heading(2, "Predicted levels"),
        Paragraph(
            "Positions along the scan [mm] from the first probe pose; the robot base position [mm] is where "
            "the probe was when it passed the level's centre (the robot's target). Confidence: mean "
            "probability of the level over its predicted run. A level predicted in several runs is placed "
            "at its longest run."
        ),
        *_decoding_note(analysis),
    ]
    for method in analysis.methods.values():
        out.append(Heading(3, method.name))
        if not method.ran:
            verdict = "Abstained (no levels reported)" if method.abstained else "Not run"
            out.append(Paragraph(f"{verdict}: {method.reason}"))
            continue
        if method.on_agreement:
            out.append(
                Paragraph(
                    f"{_failed_alone(analysis)} the signal check alone; fusion reads both because they "
                    "agree (Signal check)."
                )
            )
        if method.inputs_removed:
            removed = " and ".join("ultrasound" if m == "us" else m for m in method.inputs_removed)
            if method.fallback:
                kept = "force" if method.fallback == "force" else "ultrasound"
                absent = all(m in analysis.signals.missing for m in method.inputs_removed)
                why = "is missing from the recording" if absent else "is not informative here (Signal check)"
                out.append(Paragraph(f"The {removed} input {why}: fusion gives the {kept}-only levels."))
            else:
                text = f"Ran without the {removed} input: not informative here (Signal check)."
                out.append(Paragraph(text))
        if not method.levels:
            out.append(Paragraph("Ran, but predicted no lumbar level."))
            continue
        out.append(_level_table(method))
        if any(lv.reliance is not None for lv in method.levels):
            out.append(
                Paragraph(
                    "Relied on: share of the level's predicted run where removing that input costs the "
                    "prediction more probability; 'either' where removing either input changes it by less "
                    f"than {RELIANCE_MIN_DROP:.2f}."
                )
            )
    return out


def _decoding_note(analysis: Analysis) -> list[Block]:
    """How the levels were decoded and calibrated, and which were abstained (see `fusion.localiser`)."""
    ran = [m for m in analysis.methods.values() if m.localisation is not None]
    if not ran:
        return []
    levels = analysis.options.get("levels", {})
    temps = ", ".join(f"{m.name} T = {m.localisation.temperature:.2f}" for m in ran if m.localisation)
    decoded = any(m.localisation.constrained for m in ran if m.localisation)
    text = (
        (
            "Levels decoded under the anatomical order (L5 → L1, each at most once, with the level and gap "
            "lengths learned from the training labels); the raw per-sample argmax is in report.json. "
            if decoded
            else "Levels from the raw per-sample argmax (not decoded). "
        )
        + f"Probabilities calibrated by temperature scaling on the validation sessions ({temps}). "
        + f"A level whose confidence is below {levels.get('abstain_below', 0.5):.2f} is abstained: listed "
        "with its figures, not counted as found."
    )
    abstained = [f"{m.name}: {lv.level}" for m in ran for lv in m.levels if lv.abstained]
    out: list[Block] = [Paragraph(text)]
    if abstained:
        out.append(Paragraph("Abstained (low confidence): " + ", ".join(abstained) + "."))
    return out


def _span(bounds: tuple[float, float] | None) -> str:
    return NOT_PREDICTED if bounds is None else f"{mm(bounds[0])}–{mm(bounds[1])}"


def _scores(analysis: Analysis) -> list[Block]:
    if analysis.labels is None:
        return []
    scored = [m for m in analysis.methods.values() if m.scores is not None]
    out: list[Block] = [Heading(2, "Scores against the labels")]
    unscored = [m.name for m in analysis.methods.values() if m.scores is None]
    if unscored:
        out.append(Paragraph(f"Not scored (did not run): {', '.join(unscored)}."))
    if not scored:
        return out
    out += [
        Paragraph(
            "Table IV layout (Tirindelli et al.): the paper's numbers over 5 unseen subjects and 20 levels "
            "beside this one session's. A level is correctly classified when the IoU of its predicted run "
            f"with its labelled extent exceeds {CORRECT_IOU} and it is not abstained; an abstained level "
            "(below the confidence threshold, or every level of a method that abstained) is not found "
            "whatever its IoU. Wrong: reported with IoU ≤ 0.5; missed: not predicted; false positives: "
            "reported levels that are not labelled. Distance: |predicted − labelled centre| [mm]."
        ),
        table_iv(
            {m.name: [m.scores] for m in scored if m.scores},
            raw={m.name: [m.raw_scores] for m in scored if m.raw_scores},
        ).to_table(),
        Heading(3, "Per level"),
    ]
    rows = []
    extra = []
    for m in scored:
        assert m.scores is not None
        for s in m.scores.levels:
            rows.append(
                (
                    m.name,
                    s.level,
                    _span(s.labelled_mm),
                    _span(s.predicted_mm),
                    f"{s.iou:.2f}",
                    s.status,
                    mm(s.distance_mm),
                )
            )
        extra += [
            f"{m.name}: {p.level} predicted at {mm(p.start_mm)}–{mm(p.end_mm)} mm, not labelled ("
            + ("abstained" if p.level in m.scores.abstained else "a false positive")
            + ")"
            for p in m.scores.extra_levels
        ]
    out.append(
        Table(
            ("Method", "Level", "Labelled [mm]", "Predicted [mm]", "IoU", "Outcome", "Distance [mm]"),
            tuple(rows),
        )
    )
    if extra:
        out += [Paragraph("Predicted levels that are not labelled:"), Bullets(tuple(extra))]
    ks = sorted({k for m in scored if m.scores for k in m.scores.f1})
    metrics = []
    for m in scored:
        if not m.ran:
            continue
        assert m.scores is not None
        f1 = m.scores.f1
        metrics.append(
            (
                m.name,
                _num(m.scores.frame_accuracy, ".1f"),
                *(_num(f1.get(k), ".1f") for k in ks),
                _num(m.scores.edit, ".1f"),
            )
        )
    out += [
        Heading(3, "Segment metrics"),
        Table(
            ("Method", "Frame accuracy [%]", *(f"F1@{k:.2f} [×100]" for k in ks), "Edit [×100]"),
            tuple(metrics),
        ),
    ]
    return out


def _filter_text(doc: dict[str, Any], effective: dict[str, Any] | None) -> str:
    unit = doc.get("cutoff_unit", "")
    cut = []
    if "drift_cutoff" in doc:
        cut.append(f"drift {doc['drift_cutoff']:g}")
    cut.append(f"low-pass {doc.get('lowpass_cutoff', float('nan')):g}")
    text = (
        f"{doc.get('name', '')}: {doc.get('domain', '')} domain, {' / '.join(cut)} {unit}, order "
        f"{doc.get('order', '')}, {'zero-phase' if doc.get('zero_phase') else 'causal'}"
    )
    if effective:
        ran = []
        for name in ("drift", "lowpass"):
            hz, cpm = effective.get(f"{name}_cutoff_hz"), effective.get(f"{name}_cutoff_cycles_per_mm")
            if hz is not None and cpm is not None:
                ran.append(f"{'low-pass' if name == 'lowpass' else name} {hz:.3g} Hz = {cpm:.3g} cycles/mm")
        if ran:
            text += f" (ran as {', '.join(ran)})"
    return text


def _provenance(analysis: Analysis) -> list[Block]:
    rows: list[tuple[str, str]] = [(f"Software: {k}", v) for k, v in analysis.software.items()]
    rows += [("Input", str(analysis.source)), ("Input SHA-256", analysis.input_sha256)]
    models = analysis.models
    rows.append(("Model bundle", str(models.get("root", ""))))
    cnn = models.get("frame_cnn")
    if cnn:
        rows.append(
            (f"Frame CNN ({cnn.get('architecture')}) weights SHA-256", str(cnn.get("weights_sha256")))
        )
    else:
        rows.append(("Frame CNN", "none in the bundle"))
    for variant, loc in (models.get("localisers") or {}).items():
        detail = str(loc.get("weights_sha256"))
        if loc.get("epoch") is not None:
            detail += f" (epoch {loc['epoch']})"
        rows.append((f"Localiser {variant} weights SHA-256", detail))
    trained = (models.get("trained_on") or {}).get("simulated")
    rows.append(
        ("Models trained on simulated sessions", "unknown" if trained is None else "yes" if trained else "no")
    )
    settings = analysis.options.get("signals") or {}
    sig = analysis.signals
    if settings.get("force"):
        effective = sig.force.config.get("effective") if sig.force is not None else None
        rows.append(("Force filter", _filter_text(settings["force"], effective)))
    if settings.get("us"):
        effective = sig.us.config.get("effective") if sig.us is not None else None
        rows.append(("Ultrasound filter", _filter_text(settings["us"], effective)))
    rows.append(("Grid step [mm]", f"{settings.get('step_mm', sig.grid.step_mm):g}"))
    rows.append(("Reliance measured", "yes" if analysis.options.get("reliance") else "no"))
    scoring = analysis.options.get("scoring") or {}
    if scoring:
        rows.append(("Frame scoring", ", ".join(f"{k} {v}" for k, v in scoring.items())))
    rows.append(("Created", analysis.created))
    return [Heading(2, "Provenance"), Table(("Item", "Value"), tuple(rows))]


def _timings(analysis: Analysis) -> list[Block]:
    rows = tuple((stage, f"{t:.3f}") for stage, t in analysis.timings_s.items())
    return [Heading(2, "Timings"), Table(("Stage", "Time [s]"), rows)] if rows else []


def report_blocks(analysis: Analysis) -> list[Block]:
    """The report's content, top to bottom."""
    out: list[Block] = [Heading(1, f"Level localisation: {session_name(analysis)}")]
    if analysis.simulated:
        out.append(Banner(SIMULATED_BANNER))
    out += _summary(analysis)
    if analysis.warnings:
        out += [Heading(2, "Warnings"), Bullets(tuple(analysis.warnings))]
    out += _signals(analysis)
    out += _force_convention(analysis)
    out += _signal_check(analysis)
    out.append(
        Image(
            "Signals and predicted levels along the scan",
            "Top: force and US signals along the scan [mm]"
            + (" with the labelled level extents shaded" if analysis.labels is not None else "")
            + ". Below: one row per method, its predicted levels"
            + (" above the labelled ones" if analysis.labels is not None else "")
            + "; faint bars are further runs of a level besides its longest.",
        )
    )
    out += _predictions(analysis)
    out += _scores(analysis)
    out += _provenance(analysis)
    out += _timings(analysis)
    return out


def level_order(analysis: Analysis) -> list[str]:
    """The lumbar levels (L5 … L1) labelled or predicted by any method."""
    seen = {lv.level for m in analysis.methods.values() for lv in m.levels}
    if analysis.labels is not None:
        seen |= {s.level for s in analysis.labels.levels}
    return [level for level in LEVELS if level in seen]


def _failed_alone(analysis: Analysis) -> str:
    """'Neither input passes' or 'The <modality> does not pass', for fusion read on agreement."""
    failed = [q for q in analysis.signal_quality.values() if not q.informative]
    return "Neither input passes" if len(failed) != 1 else f"The {failed[0].name} signal does not pass"
