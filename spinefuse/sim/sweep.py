"""Paramedian-sagittal sweeps for facet-joint detection (the paper's Dataset 3).

At a chosen level the probe is turned 90° about its axis (its long axis along the spine, convex, 7 cm) and
swept laterally across the back at 5 mm/s under a light contact force, from `half_width_mm` on the
subject's right to the same distance on the left (or from the left to the right with `first_side='left'`);
the metadata says which side comes first (`sweep_first_side`, and `scan_direction` in words). The truth:
the facet joints of that level lie at ± `facet_offset_mm` from the midline; the labels give each as a
position along the sweep [mm] (from the first pose sample) and the time the probe centre crossed it.

Lateral surface: a midline ridge over the spinous process (attenuated by tissue like the relief along the
spine) between two paraspinal muscle bulges that grow with muscularity.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..arrays import FloatArray
from ..errors import InputError
from ..io.writer import SessionWriter
from ..protocol import (
    SIDES,
    SWEEP_ACCEL_MM_S2,
    SWEEP_FIRST_SIDE,
    SWEEP_HALF_WIDTH_MM,
    SWEEP_SETPOINT_N,
    SWEEP_SPEED_MM_S,
    other_side,
)
from .anatomy import Subject
from .corruptions import draw_corruptions
from .dynamics import ScanProtocol, ScanState, simulate_scan
from .session import (
    EPOCH_NS,
    SimulatedSession,
    SimulationConfig,
    heading_rotation,
    session_metadata,
    write_frame_stream,
    write_robot_streams,
)

SWEEP_PROTOCOL = ScanProtocol(
    force_setpoint_n=SWEEP_SETPOINT_N, speed_mm_s=SWEEP_SPEED_MM_S, accel_mm_s2=SWEEP_ACCEL_MM_S2
)


def sweep_probe() -> dict[str, Any]:
    """Metadata of the simulated sweep probe (convex, imaging depth 70 mm)."""
    return {
        "model": "simulated convex array",
        "type": "convex",
        "orientation": "paramedian-sagittal",
        "depth_mm": 70.0,
    }


def lateral_offset_mm(path_mm: Any, half_width_mm: float, first_side: str = SWEEP_FIRST_SIDE) -> Any:
    """Offset to the subject's left of the midline [mm] at positions along a sweep of ±`half_width_mm` that
    starts on `first_side` (position 0 at that end)."""
    sign = 1.0 if first_side == SIDES[0] else -1.0
    return sign * (np.asarray(path_mm, dtype=np.float64) - half_width_mm)


def lateral_surface(subject: Subject, half_width_mm: float, first_side: str = SWEEP_FIRST_SIDE) -> Any:
    """Surface height [mm] across the back at sweep positions (0 at the `first_side` end), given
    compression."""

    def height(path_mm: FloatArray, compression_mm: float) -> FloatArray:
        x = lateral_offset_mm(path_mm, half_width_mm, first_side)
        thickness = max(2.0, subject.skin_mm + subject.fat_mm - compression_mm)
        ridge = 1.5 * np.exp(-thickness / 18.0) * (1.0 - 0.7 * subject.muscularity)
        bulge = 1.0 + 3.0 * subject.muscularity
        profile = ridge * np.exp(-0.5 * (x / 4.0) ** 2) + bulge * (
            np.exp(-0.5 * ((x - 22.0) / 8.0) ** 2) + np.exp(-0.5 * ((x + 22.0) / 8.0) ** 2)
        )
        return np.asarray(profile)

    return height


def facet_labels(
    subject: Subject,
    level: str,
    state: ScanState,
    half_width_mm: float,
    start_ns: int,
    first_side: str = SWEEP_FIRST_SIDE,
) -> dict[str, Any]:
    """The truth of a sweep: the level's facet planes along the sweep and in time, the first side first."""
    vertebra = next(v for v in subject.vertebrae if v.level == level)
    facets = []
    offset = vertebra.facet_offset_mm
    for side, position in (
        (first_side, half_width_mm - offset),
        (other_side(first_side), half_width_mm + offset),
    ):
        idx = min(int(np.searchsorted(state.s_mm, position)), len(state.t_s) - 1)
        facets.append(
            {
                "level": level,
                "side": side,
                "position_mm": round(position, 3),
                "t_ns": start_ns + round(float(state.t_s[idx]) * 1e9),
            }
        )
    return {
        "schema_version": 1,
        "levels": [],
        "facets": facets,
        "coordinate": {"axis": "scan arc length from the first pose sample", "time_base": "header"},
        "annotator": "spinefuse.sim (ground truth from the simulated anatomy)",
    }


def simulate_sweep(
    subject: Subject,
    level: str,
    out_path: str | Path,
    *,
    config: SimulationConfig | None = None,
    seed: int = 0,
    session_id: str | None = None,
    dataset: int | str | None = 3,
    half_width_mm: float = SWEEP_HALF_WIDTH_MM,
    first_side: str = SWEEP_FIRST_SIDE,
) -> SimulatedSession:
    """Simulate a lateral paramedian-sagittal sweep over `level`, from the subject's `first_side` ('right'
    or 'left') to the other, and write it as MCAP (atomically)."""
    from .sagittal import SagittalRenderer, sagittal_config, sagittal_section

    config = config or SimulationConfig(protocol=SWEEP_PROTOCOL)
    if level not in {v.level for v in subject.vertebrae}:
        raise InputError(f"level {level!r} is not one of {', '.join(v.level for v in subject.vertebrae)}")
    last_side = other_side(first_side)
    protocol = replace(config.protocol, length_mm=2 * half_width_mm)
    out_path = Path(out_path)
    rng = np.random.default_rng(seed)
    duration_guess = protocol.settle_s + protocol.hold_end_s + 2 * half_width_mm / protocol.speed_mm_s + 1.0
    corruptions = draw_corruptions(
        rng,
        config.corruptions,
        bmi=subject.bmi,
        duration_s=duration_guess,
        n_frames=int(duration_guess * config.sensors.frame_rate_hz),
    )
    scanned = subject
    if config.stiffness_scale != 1.0:
        scanned = replace(
            subject, tissue_stiffness_n_mm=subject.tissue_stiffness_n_mm * config.stiffness_scale
        )
    state = simulate_scan(
        scanned,
        protocol,
        config.contact,
        corruptions.motion,
        rng=rng,
        surface=lateral_surface(subject, half_width_mm, first_side),
    )
    vertebra = next(v for v in subject.vertebrae if v.level == level)
    start_ns = EPOCH_NS + int(rng.integers(0, 365 * 86_400)) * 1_000_000_000
    labels = facet_labels(subject, level, state, half_width_mm, start_ns, first_side)
    session_id = session_id or f"{subject.subject_id}-sweep-{level}"
    sweep_config = replace(config, protocol=protocol)
    metadata = session_metadata(
        subject, sweep_config, seed, session_id, dataset, corruptions, float(state.t_s[-1])
    )
    metadata["sweep_id"] = level
    metadata["scan_direction"] = f"{first_side} to {last_side} (lateral)"
    metadata["sweep_first_side"] = first_side
    metadata["probe"] = sweep_probe()
    spine_dir = heading_rotation(config.heading_deg)[:, 1]
    left = np.array([-spine_dir[1], spine_dir[0], 0.0])  # the prone subject's left, seen from above
    travel = left if first_side == SIDES[0] else -left
    origin = (
        np.asarray(config.start_position_m)
        + spine_dir * vertebra.centre_mm * 1e-3
        - travel * half_width_mm * 1e-3
    )
    n_frames = 0
    with SessionWriter(
        out_path, metadata=metadata, labels=labels, frame_id="base", sensor_frame_id="ft_sensor"
    ) as w:
        write_robot_streams(
            w,
            state,
            sweep_config,
            rng,
            start_ns,
            origin_m=origin,
            path_dir=travel,
            probe_rotation=heading_rotation(config.heading_deg + 90.0),
            wander_mm=0.3,
        )
        if config.frames:
            width, height = config.frame_size
            renderer = SagittalRenderer(
                replace(sagittal_config(), width_px=width, height_px=height), seed=seed
            )

            def render(path_mm: float, squeeze_mm: float) -> npt.NDArray[np.uint8]:
                x_mm = float(lateral_offset_mm(path_mm, half_width_mm, first_side))
                section = sagittal_section(subject, vertebra.centre_mm, x_mm, squeeze_mm)
                return renderer.render(
                    section,
                    visibility=corruptions.visibility,
                    coupling=corruptions.coupling,
                    device_noise=corruptions.device_noise,
                )

            n_frames = write_frame_stream(w, state, sweep_config, corruptions, rng, start_ns, render)
    return SimulatedSession(
        out_path, session_id, subject, corruptions, float(state.t_s[-1]), n_frames, labels, metadata
    )
