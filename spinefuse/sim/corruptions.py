"""Corruptions of a simulated session, each with a rate, drawn once per session and recorded.

A rate is the probability that a session suffers the corruption (frame drops: the fraction of frames
lost). What was drawn is written into the session metadata (`extra.corruptions`), so a failure can be
traced to its cause.

Where the sizes come from (each a physical range; none was chosen or moved to produce any accuracy — the
difficulty a study measures is whatever follows from these):

* Visibility falls with BMI: subcutaneous fat thickens by ~1.5 mm per BMI unit (`anatomy`), and fat both
  attenuates and aberrates (sound speed ~1450 m/s in fat against ~1580 m/s in muscle defocuses the beam),
  so bone echoes weaken and haze fills the shadows; visibility 1 − 0.04 (BMI − 22), at least 0.5, i.e. about
  −20 % at BMI 27, −30 % at BMI 30. Poor spinous-process visibility in high-BMI subjects is the paper's first
  failure mode of the US modality.
* Poor visibility (device noise, poor gel coupling): visibility × 0.2–0.5, coupling 0.5–0.9 (the gel layer
  thins or traps air: a loss of up to ~10 dB and reverberation bands), electronic noise 0.2–0.5 of the
  renderer's `noise_db` (high gain on a deep target).
* Subject motion during the ~10 s breath hold: 1–3 events of 0.3–1 s that lift or drop the back by 1–3 mm
  (residual breathing and postural shifts displace the lumbar back surface by a few millimetres) with a
  shear of 1–3 N as the skin drags the probe.
* Muscular subjects: muscularity +0.5–0.9 and tissue stiffness × (1.5–1.9): tense, bulky paraspinals carry
  the transverse probe over the midline and flatten the force peaks (the paper's failure mode of the force
  modality).
* Frame drops: USB frame grabbers lose single frames and, one time in five, short bursts of 2–5 under load.
* Clock skew: a grabber stamped by an unsynchronised PC clock is off by tens of ms (±40 ms); a clock that
  counts frames at a nominal 30 fps while the video runs at 29.97 fps drifts by 1000 ppm, hence up to
  ±800 ppm (crystal oscillators alone give ±20–100 ppm).

The `paper` preset's rates (a quarter of sessions with poor visibility, a fifth with motion, 15 % muscular,
0.5 % frames lost, a fifth with skewed clocks) are plausible frequencies for a volunteer cohort, stated here
as assumptions: they were not fitted to the paper's 18/20 (force) and 16/20 (US).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import ClassVar

import numpy as np

from ..checks import check_option
from ..config import Config
from .dynamics import Motion


@dataclass(frozen=True)
class CorruptionRates(Config):
    """Per-session probabilities (and the frame-drop fraction)."""

    poor_visibility: float = 0.0
    """Poor spinous-process visibility (device noise, poor coupling, high BMI adds to it)."""
    subject_motion: float = 0.0
    """Force transients from the subject moving during the breath hold."""
    muscular: float = 0.0
    """A muscular subject: stiff paraspinal tissue flattens the force peaks."""
    frame_drops: float = 0.0
    """Fraction of frames lost by the frame grabber (single drops and short bursts)."""
    clock_skew: float = 0.0
    """Probability that the frame clock runs off the robot clock (offset and drift)."""

    PRESETS: ClassVar[tuple[str, ...]] = ("none", "paper")

    @classmethod
    def preset(cls, name: str) -> CorruptionRates:
        """'none' (clean sessions) or 'paper' (the failure modes the paper shows, at plausible rates)."""
        if check_option("corruption preset", name, cls.PRESETS) == "paper":
            return cls(
                poor_visibility=0.25, subject_motion=0.2, muscular=0.15, frame_drops=0.005, clock_skew=0.2
            )
        return cls()


@dataclass(frozen=True)
class SessionCorruptions:
    """What one session actually suffers."""

    visibility: float = 1.0
    """Bone echo visibility in [0, 1] (1 clear)."""
    coupling: float = 1.0
    device_noise: float = 0.0
    motion: Motion = field(default_factory=Motion)
    muscularity_boost: float = 0.0
    dropped_frames: tuple[int, ...] = ()
    frame_clock_offset_ms: float = 0.0
    frame_clock_skew_ppm: float = 0.0

    def describe(self) -> dict[str, object]:
        """A JSON-ready record for the session metadata."""
        out = asdict(self)
        out["motion"] = {"events": len(self.motion.times_s), **asdict(self.motion)}
        out["dropped_frames"] = len(self.dropped_frames)
        return out


def draw_corruptions(
    rng: np.random.Generator, rates: CorruptionRates, *, bmi: float, duration_s: float, n_frames: int
) -> SessionCorruptions:
    """Draw what happens to one session. Visibility also falls with BMI (deeper bone, more attenuation)."""
    visibility = float(np.clip(1.0 - 0.04 * max(0.0, bmi - 22.0), 0.5, 1.0))
    coupling, noise = 1.0, 0.0
    if rng.random() < rates.poor_visibility:
        visibility *= float(rng.uniform(0.2, 0.5))
        coupling = float(rng.uniform(0.5, 0.9))
        noise = float(rng.uniform(0.2, 0.5))
    motion = Motion()
    if rng.random() < rates.subject_motion:
        events = int(rng.integers(1, 4))
        times = tuple(float(t) for t in np.sort(rng.uniform(1.5, max(2.0, duration_s - 1.0), events)))
        motion = Motion(
            times_s=times,
            durations_s=tuple(float(d) for d in rng.uniform(0.3, 1.0, events)),
            amplitudes_mm=tuple(
                float(a) for a in rng.uniform(1.0, 3.0, events) * rng.choice([-1, 1], events)
            ),
            shear_n=tuple(float(a) for a in rng.uniform(1.0, 3.0, events) * rng.choice([-1, 1], events)),
        )
    boost = float(rng.uniform(0.5, 0.9)) if rng.random() < rates.muscular else 0.0
    dropped: list[int] = []
    if rates.frame_drops > 0 and n_frames > 0:
        expected = rates.frame_drops * n_frames
        starts = rng.choice(n_frames, size=min(n_frames, int(rng.poisson(expected))), replace=False)
        for start in np.sort(starts):
            burst = 1 if rng.random() < 0.8 else int(rng.integers(2, 6))
            dropped.extend(range(int(start), min(n_frames, int(start) + burst)))
    offset, skew = 0.0, 0.0
    if rng.random() < rates.clock_skew:
        offset = float(rng.uniform(-40.0, 40.0))
        skew = float(rng.uniform(-800.0, 800.0))
    return SessionCorruptions(
        visibility=visibility,
        coupling=coupling,
        device_noise=noise,
        motion=motion,
        muscularity_boost=boost,
        dropped_frames=tuple(sorted(set(dropped))),
        frame_clock_offset_ms=offset,
        frame_clock_skew_ppm=skew,
    )
