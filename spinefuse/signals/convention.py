"""Which body's force the along-spine force is: decided per recording from the recording's own physics.

spinefuse's along-spine force is the **reaction** convention: the force the tissue exerts on the probe,
projected on the direction of travel (what `spinefuse.sim` writes). A sensor that reports the force the
probe exerts on the tissue (**applied**) gives the opposite sign, and so does a sensor frame turned 180°
about the probe axis that nobody declared; the along-travel force alone cannot tell these two apart, so
the decision is about the along-travel force as `signals.force.tangential_component` projects it, and the
correction is the same: flip its sign.

Evidence, none of it from the simulator (each over the steady-contact phase, `signals.contact`):

* **friction**: while the probe slides, kinetic friction on the probe opposes its motion, so the mean
  reaction force along the travel is negative. Figure: the apparent friction coefficient, mean
  along-travel force / mean normal force (unitless); negative → reaction. Weak when
  |μ| ≥ `friction_weak`, never strong: a sensor offset, thermal drift or the back's mean slope along the
  scan shift the mean along-travel force as much as friction does (μ ≈ 0.05 is 0.5 N at 10 N).
* **lag**: a force controller of finite bandwidth lags the surface, so the normal force rises where the
  surface rises ahead of the probe (the flank of a process the probe climbs first), exactly where the
  surface's reaction pushes the probe back against its travel. Figure: the correlation of the normal
  force with the along-travel force, both band-passed to the vertebral band on the grid; negative →
  reaction. Strong when |r| ≥ `lag_strong`, weak when |r| ≥ `lag_weak`.

Both are signed scores (strong 2, weak 1, towards reaction +, applied −); their sum decides, and a zero sum
keeps the reaction convention. Strength of the decision: `strong` (some strong evidence, none against),
`weak` (only weak evidence), `contradicting` (the pieces disagree), `none` (no usable evidence).
A declared convention (`--force-convention`, or `sensor.force_convention` in the session metadata) wins;
a warning is raised when the evidence is weak, absent or contradicts what was declared.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from ..config import Config
from ..errors import ConfigError
from ..log import logger

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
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
    """Thresholds of the evidence (unitless; see the module docstring)."""

    friction_weak: float = 0.005
    lag_strong: float = 0.4
    lag_weak: float = 0.15


@dataclass(frozen=True)
class Evidence:
    """One piece of evidence: its measured figure, which convention it points to, and how firmly."""

    name: str
    figure: float
    unit: str
    implies: ForceConvention | None
    strength: Literal["strong", "weak", "none"]
    detail: str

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
        }


@dataclass(frozen=True)
class ConventionDecision:
    """What the along-spine force was taken to be, and why.

    `decision`: the convention used; `sign`: the factor applied to the projected along-travel force to
    bring it to the reaction convention (+1 or −1); `source`: 'declared' (option or metadata), 'evidence',
    or 'default' (no usable evidence); `evidence_decision` / `strength`: what the evidence alone says.
    """

    decision: ForceConvention
    source: Literal["declared", "evidence", "default"]
    evidence_decision: ForceConvention | None
    strength: Strength
    evidence: tuple[Evidence, ...]
    declared: ForceConvention | None = None
    declared_from: Literal["option", "metadata"] | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def sign(self) -> float:
        return 1.0 if self.decision == "reaction" else -1.0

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
        return f"{self.decision}, {origin}; evidence {self.strength}: {pieces or 'none'}"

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
            "summary": self.summary(),
        }


def friction_evidence(
    along_n: FloatArray, normal_n: FloatArray, steady: BoolArray, config: ConventionConfig
) -> Evidence:
    """The apparent friction coefficient over the steady phase (samples on a uniform time base)."""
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
        f"thirds {', '.join(f'{x:+.2f}' for x in thirds)} N"
    )
    return Evidence(name, mu, unit, implies if strength != "none" else None, strength, detail)


def lag_evidence(
    along_band_n: FloatArray, normal_band_n: FloatArray, steady: BoolArray, config: ConventionConfig
) -> Evidence:
    """Correlation of the band-passed normal force with the band-passed along-travel force (on the grid)."""
    ok = steady & np.isfinite(along_band_n) & np.isfinite(normal_band_n)
    name, unit = "lag", ""
    if int(ok.sum()) < 10:
        return Evidence(name, float("nan"), unit, None, "none", "too few steady grid cells")
    a, b = along_band_n[ok], normal_band_n[ok]
    if float(np.std(a)) <= 1e-12 or float(np.std(b)) <= 1e-12:
        return Evidence(name, 0.0, unit, None, "none", "no variation in the vertebral band")
    r = float(np.corrcoef(a, b)[0, 1])
    implies: ForceConvention = "reaction" if r < 0 else "applied"
    if abs(r) >= config.lag_strong:
        strength: Literal["strong", "weak", "none"] = "strong"
    elif abs(r) >= config.lag_weak:
        strength = "weak"
    else:
        strength = "none"
    detail = (
        "correlation of the normal force with the along-travel force in the vertebral band over the "
        f"steady phase (band RMS normal {float(np.std(b)):.3g} N, along {float(np.std(a)):.3g} N)"
    )
    return Evidence(name, r, unit, implies if strength != "none" else None, strength, detail)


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
