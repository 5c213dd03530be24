"""Which body's force the along-spine force is: decided per recording from the recording's own physics.

spinefuse's along-spine force is the **reaction** convention: the force the tissue exerts on the probe,
projected on the direction of travel (what `spinefuse.sim` writes). A sensor that reports the force the
probe exerts on the tissue (**applied**) gives the opposite sign, and so does a sensor frame turned 180°
about the probe axis that nobody declared; the along-travel force alone cannot tell these two apart, so
the decision is about the along-travel force as `signals.tangential.tangential_component` projects it, and the
correction is the same: flip its sign.

Evidence, none of it from the simulator (each over the steady-contact phase, `signals.contact`). The lag
figure is tested against a null made from the recording itself (`signals.nulls`) at a stated
false-positive rate (`fpr`, 5 %; `strong_fpr`, 1 %): the rate at which it would claim a convention from a
recording whose two force components are unrelated. The fixed figures `friction_weak`, `lag_weak` and
`lag_strong` are least effect sizes; on their own they control no error rate (on simulated scans and the
real one, |r| ≥ 0.15 arose by chance in 30-100 % of circular shifts and |r| ≥ 0.4 in 0-94 %;
`examples/results/signal_thresholds.md`).

* **friction**: while the probe slides, kinetic friction on the probe opposes its motion, so the mean
  reaction force along the travel is negative. Figure: the apparent friction coefficient, mean
  along-travel force / mean normal force (unitless); negative → reaction. Weak when |μ| ≥
  `friction_weak`, never strong, and not tested against a null: a mean is kept by circular shifts and by
  phase randomisation, and the spread of a scan's mean is set by wavelengths longer than the scan, which
  the scan cannot show (a window-mean null made from the recording passed its own zero-mean surrogates in
  46 % of draws at a nominal 5 %: `signals.nulls.window_mean_null`). A sensor offset, thermal drift or
  the back's mean slope along the scan shift the mean along-travel force as much as friction does (μ ≈
  0.05 is 0.5 N at 10 N). What would test it: a short reversal of the travel, across which friction
  changes sign and an offset does not.
* **lag**: a force controller of finite bandwidth lags the surface, so the normal force rises where the
  surface rises ahead of the probe (the flank of a process the probe climbs first), exactly where the
  surface's reaction pushes the probe back against its travel. Figure: the correlation r of the normal
  force with the along-travel force, both band-passed to the vertebral band on the grid; negative →
  reaction. Null: the normal force circularly shifted against the along-travel force by every shift of
  at least `null_min_shift_mm` (each keeps its spectrum, their alignment is gone). Strong when |r| ≥
  `lag_strong` and p ≤ `strong_fpr`, weak when |r| ≥ `lag_weak` and p ≤ `fpr`. The null cannot reject a
  relation of another cause (cross-talk between sensor axes); the 95 % point of |r| under it is recorded
  with the evidence (0.29 on the real scan, 0.66-0.97 on simulated ones: narrowband forces align by
  chance). Measured on 25 recordings, the test claims a relation for a phase-randomised normal force in
  5.4 % of draws (strong: 1.4 %).

Both are signed scores (strong 2, weak 1, towards reaction +, applied −); their sum decides, and a zero sum
keeps the reaction convention. Strength of the decision: `strong` (some strong evidence, none against),
`weak` (only weak evidence), `contradicting` (the pieces disagree), `none` (no usable evidence).
A declared convention (`--force-convention`, or `sensor.force_convention` in the session metadata) wins;
a warning is raised when the evidence is weak, absent or contradicts what was declared.

**Verification.** The evidence is a model of the physics, tested only against nulls; a recording has no
label of its convention, so every decision is `unverified` (`ConventionDecision.verified` False,
`verification`, `evidence_basis`) unless a ground truth is attached with `with_truth` (a simulated
session's sensor, `studies.unseen.outcomes.true_convention`). Power on simulated scans shows that the tests
detect the physics as the simulator models it, not that real sensors behave so.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from ..arrays import BoolArray, FloatArray
from ..config import Config
from ..errors import ConfigError
from ..log import logger
from .nulls import p_value, shift_correlations, upper_threshold

ForceConvention = Literal["reaction", "applied"]
ConventionChoice = Literal["auto", "reaction", "applied"]
Strength = Literal["strong", "weak", "contradicting", "none"]

CONVENTIONS: tuple[str, ...] = ("reaction", "applied")
CHOICES: tuple[str, ...] = ("auto", *CONVENTIONS)
METADATA_FIELD = "force_convention"
"""Key of the declared convention in the session metadata's `sensor` object."""


def check_choice(value: str, where: str = "force convention") -> ConventionChoice:
    """`value` as a convention choice; `ConfigError` naming `where` when it is none of `CHOICES`."""
    if value not in CHOICES:
        raise ConfigError(f"{where} must be one of {', '.join(CHOICES)}; got {value!r}")
    choice: ConventionChoice = value  # type: ignore[assignment]
    return choice


def declared_in_metadata(metadata: dict[str, Any]) -> ForceConvention | None:
    """The convention the session metadata declares (`sensor.force_convention`), if any."""
    sensor = metadata.get("sensor")
    value = sensor.get(METADATA_FIELD) if isinstance(sensor, dict) else None
    if value is None:
        return None
    if value not in CONVENTIONS:
        raise ConfigError(f"metadata sensor.{METADATA_FIELD} must be 'reaction' or 'applied', got {value!r}")
    declared: ForceConvention = value
    return declared


@dataclass(frozen=True)
class ConventionConfig(Config):
    """Thresholds of the evidence (see the module docstring): least effect sizes (unitless) and the
    false-positive rates, against the recording's own nulls (`signals.nulls`), at which evidence counts."""

    friction_weak: float = 0.005
    """Least |apparent friction coefficient| of weak evidence: the only gate of the friction figure, an
    effect size that controls no error rate (no null calibrates it; module docstring)."""
    lag_strong: float = 0.4
    """Least |r| of strong lag evidence (an effect size; the test is `strong_fpr`)."""
    lag_weak: float = 0.15
    """Least |r| of weak lag evidence (an effect size; the test is `fpr`)."""
    fpr: float = 0.05
    """False-positive rate of weak lag evidence: its p-value against circular shifts must be ≤ this."""
    strong_fpr: float = 0.01
    """False-positive rate of strong (lag) evidence."""
    null_min_shift_mm: float = 15.0
    """Least circular shift [mm] of the lag's null: one shortest vertebral wavelength, so a shift never
    keeps the alignment it is meant to destroy."""

    def __post_init__(self) -> None:
        if not 0.0 < self.strong_fpr <= self.fpr < 1.0:
            raise ConfigError(f"need 0 < strong_fpr <= fpr < 1, got {self.strong_fpr!r}, {self.fpr!r}")
        if not self.null_min_shift_mm > 0:
            raise ConfigError(f"null_min_shift_mm must be positive, got {self.null_min_shift_mm!r}")


@dataclass(frozen=True)
class Evidence:
    """One piece of evidence: its measured figure, which convention it points to, and how firmly."""

    name: str
    figure: float
    unit: str
    implies: ForceConvention | None
    strength: Literal["strong", "weak", "none"]
    detail: str
    p_value: float | None = None
    """Of |figure| against the null (`null`); None when not tested."""
    null_threshold: float | None = None
    """The |figure| that the null reaches with probability `fpr` (the threshold at that false-positive
    rate, for this recording)."""
    null: str | None = None
    """Which null the p-value is from."""

    @property
    def score(self) -> int:
        weight = {"strong": 2, "weak": 1, "none": 0}[self.strength]
        return 0 if self.implies is None else weight * (1 if self.implies == "reaction" else -1)

    def to_dict(self) -> dict[str, Any]:
        figure = self.figure if np.isfinite(self.figure) else None
        return {
            "name": self.name,
            "figure": figure,
            "unit": self.unit,
            "implies": self.implies,
            "strength": self.strength,
            "detail": self.detail,
            "p_value": self.p_value,
            "null_threshold": self.null_threshold,
            "null": self.null,
        }


EVIDENCE_BASIS: dict[str, str] = {
    "evidence": "a physical model (friction opposes the travel; a lagging force controller); the lag tested "
    "against circular shifts of the recording's forces, the friction not testable",
    "declared": "a declaration",
    "default": "an assumption (no usable evidence)",
}
"""What a decision rests on, by its `source`."""


@dataclass(frozen=True)
class ConventionDecision:
    """What the along-spine force was taken to be, and why.

    `decision`: the convention used; `sign`: the factor applied to the projected along-travel force to
    bring it to the reaction convention (+1 or −1); `source`: 'declared' (option or metadata), 'evidence',
    or 'default' (no usable evidence); `evidence_decision` / `strength`: what the evidence alone says.
    `truth`: the convention known from outside the recording (a simulated sensor), None for a recording
    without one: then the decision is unverified, whatever its source (`verified`, `verification`).
    """

    decision: ForceConvention
    source: Literal["declared", "evidence", "default"]
    evidence_decision: ForceConvention | None
    strength: Strength
    evidence: tuple[Evidence, ...]
    declared: ForceConvention | None = None
    declared_from: Literal["option", "metadata"] | None = None
    warnings: list[str] = field(default_factory=list)
    truth: ForceConvention | None = None

    @property
    def sign(self) -> float:
        return 1.0 if self.decision == "reaction" else -1.0

    @property
    def verified(self) -> bool:
        """True only when a ground truth is attached and the decision agrees with it."""
        return self.truth is not None and self.truth == self.decision

    @property
    def verification(self) -> Literal["unverified", "verified", "contradicted"]:
        """'unverified' (no ground truth: the usual case), 'verified' or 'contradicted' by the truth."""
        if self.truth is None:
            return "unverified"
        return "verified" if self.truth == self.decision else "contradicted"

    @property
    def evidence_basis(self) -> str:
        """What the decision rests on (`EVIDENCE_BASIS` by `source`)."""
        return EVIDENCE_BASIS[self.source]

    def with_truth(self, truth: ForceConvention | None) -> ConventionDecision:
        """This decision with the ground truth `truth` attached (None: detached)."""
        if truth is not None and truth not in CONVENTIONS:
            raise ConfigError(f"a true force convention must be 'reaction' or 'applied', got {truth!r}")
        return replace(self, truth=truth)

    def verification_note(self) -> str:
        """One phrase on whether the decision was checked, for reports."""
        if self.truth is None:
            return f"unverified: no ground-truth label; the decision rests on {self.evidence_basis}"
        return f"{self.verification} by the ground truth '{self.truth}'"

    @property
    def contradicts_declared(self) -> bool:
        return (
            self.declared is not None
            and self.evidence_decision is not None
            and self.evidence_decision != self.declared
        )

    def summary(self) -> str:
        """One line: the decision, where it came from, and each piece of evidence with its figure."""
        pieces = "; ".join(
            f"{e.name} {e.figure:+.3g}{' ' + e.unit if e.unit else ''} → {e.implies or 'undecided'} "
            f"({e.strength})"
            for e in self.evidence
        )
        origin = {
            "declared": f"declared ({self.declared_from})",
            "evidence": "from the evidence",
            "default": "assumed (no usable evidence)",
        }[self.source]
        return (
            f"{self.decision}, {origin}; evidence {self.strength}: {pieces or 'none'}; "
            f"{'unverified (no ground-truth label)' if self.truth is None else self.verification}"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "decision": self.decision,
            "sign": self.sign,
            "source": self.source,
            "declared": self.declared,
            "declared_from": self.declared_from,
            "evidence_decision": self.evidence_decision,
            "strength": self.strength,
            "contradicts_declared": self.contradicts_declared,
            "evidence": [e.to_dict() for e in self.evidence],
            "warnings": list(self.warnings),
            "verified": self.verified,
            "verification": self.verification,
            "evidence_basis": self.evidence_basis,
            "truth": self.truth,
            "summary": self.summary(),
        }


def friction_evidence(
    along_n: FloatArray, normal_n: FloatArray, steady: BoolArray, config: ConventionConfig
) -> Evidence:
    """The apparent friction coefficient over the steady phase (samples on a uniform time base). Not tested
    against a null: none made from the recording calibrates a mean (module docstring)."""
    ok = steady & np.isfinite(along_n) & np.isfinite(normal_n)
    name, unit = "friction", ""
    if int(ok.sum()) < 10 or not float(np.mean(normal_n[ok])) > 0:
        return Evidence(name, float("nan"), unit, None, "none", "too few steady samples with contact")
    mean_normal = float(np.mean(normal_n[ok]))
    mu = float(np.mean(along_n[ok])) / mean_normal
    thirds = [float(np.mean(part)) for part in np.array_split(along_n[ok], 3)]
    implies: ForceConvention = "reaction" if mu < 0 else "applied"
    strength: Literal["weak", "none"] = "weak" if abs(mu) >= config.friction_weak else "none"
    detail = (
        f"mean along-travel force / mean normal force over the steady phase (normal {mean_normal:.3g} N); "
        f"thirds {', '.join(f'{x:+.2f}' for x in thirds)} N; the sign of a mean, not tested against a null"
    )
    return Evidence(
        name, mu, unit, implies if strength != "none" else None, strength, detail, null="none (a mean)"
    )


def lag_evidence(
    along_band_n: FloatArray,
    normal_band_n: FloatArray,
    steady: BoolArray,
    config: ConventionConfig,
    *,
    step_mm: float = 1.0,
) -> Evidence:
    """Correlation of the band-passed normal force with the band-passed along-travel force (on the grid
    of `step_mm` [mm]), tested against their circular shifts (module docstring)."""
    ok = steady & np.isfinite(along_band_n) & np.isfinite(normal_band_n)
    name, unit = "lag", ""
    if int(ok.sum()) < 10:
        return Evidence(name, float("nan"), unit, None, "none", "too few steady grid cells")
    a, b = along_band_n[ok], normal_band_n[ok]
    if float(np.std(a)) <= 1e-12 or float(np.std(b)) <= 1e-12:
        return Evidence(name, 0.0, unit, None, "none", "no variation in the vertebral band")
    r = float(np.corrcoef(a, b)[0, 1])
    implies: ForceConvention = "reaction" if r < 0 else "applied"
    band = (
        "correlation of the normal force with the along-travel force in the vertebral band over the "
        f"steady phase (band RMS normal {float(np.std(b)):.3g} N, along {float(np.std(a)):.3g} N)"
    )
    min_shift = int(np.ceil(config.null_min_shift_mm / step_mm))
    null = np.abs(shift_correlations(a, b, min_shift))
    if null.size < int(np.ceil(1.0 / config.fpr)) - 1:
        shifts = f"{null.size} circular shifts of ≥ {config.null_min_shift_mm:g} mm"
        detail = f"{band}; too short for its null ({shifts})"
        return Evidence(name, r, unit, None, "none", detail)
    p = p_value(abs(r), null)
    threshold = upper_threshold(null, config.fpr)
    if abs(r) >= config.lag_strong and p <= config.strong_fpr:
        strength: Literal["strong", "weak", "none"] = "strong"
    elif abs(r) >= config.lag_weak and p <= config.fpr:
        strength = "weak"
    else:
        strength = "none"
    detail = (
        f"{band}; p {p:.3g} against {null.size} circular shifts of the normal force "
        f"(|r| ≥ {threshold:.2f} at {config.fpr:.0%} false positives)"
    )
    return Evidence(
        name,
        r,
        unit,
        implies if strength != "none" else None,
        strength,
        detail,
        p,
        threshold,
        f"circular shifts ≥ {config.null_min_shift_mm:g} mm ({null.size})",
    )


def decide(
    evidence: tuple[Evidence, ...],
    declared: ForceConvention | None = None,
    declared_from: Literal["option", "metadata"] | None = None,
) -> ConventionDecision:
    """Combine the evidence (module docstring) with what was declared; warn (logger and record) when the
    evidence is weak, absent, or contradicts the declaration."""
    score = sum(e.score for e in evidence)
    implied = {e.implies for e in evidence if e.implies is not None}
    evidence_decision: ForceConvention | None = None
    if score > 0:
        evidence_decision = "reaction"
    elif score < 0:
        evidence_decision = "applied"
    if len(implied) > 1:
        strength: Strength = "contradicting"
    elif any(e.strength == "strong" and e.implies for e in evidence):
        strength = "strong"
    elif implied:
        strength = "weak"
    else:
        strength = "none"
    figures = "; ".join(f"{e.name} {e.figure:+.3g} ({e.strength})" for e in evidence)
    warnings: list[str] = []
    if declared is not None:
        decision, source = declared, "declared"
        if evidence_decision is not None and evidence_decision != declared:
            warnings.append(
                f"force convention: declared '{declared}' ({declared_from}) but the recording's evidence "
                f"points to '{evidence_decision}' ({strength}: {figures}); the declaration is used"
            )
    elif evidence_decision is not None:
        decision, source = evidence_decision, "evidence"
        if strength != "strong":
            warnings.append(
                f"force convention: '{decision}' decided on {strength} evidence ({figures}); declare it "
                "with --force-convention or sensor.force_convention in the metadata if it is known"
            )
    else:
        decision, source = "reaction", "default"
        warnings.append(
            f"force convention: no usable evidence ({figures}); assumed 'reaction' (force of the tissue on "
            "the probe); declare it with --force-convention or sensor.force_convention if it is known"
        )
    for warning in warnings:
        logger.warning(warning)
    return ConventionDecision(
        decision,
        source,  # type: ignore[arg-type]
        evidence_decision,
        strength,
        evidence,
        declared,
        declared_from,
        warnings,
    )
