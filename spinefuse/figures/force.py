"""The paper's force figures on SIMULATED scans: the tangential force Fy along the spine at set points 2, 10
and 15 N for a subject with BMI < 23 and one with BMI > 23, and the force trace over a single vertebra.

Positions and the tangential force are the force signal's own (`signals.grid.fit_spine_axis`,
`signals.tangential.tangential_component`): the principal axis of the probe positions, the label coordinate,
and the force projected on it through the probe's orientation and the sensor's declared mounting yaw."""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..arrays import FloatArray
from ..config import Config
from ..errors import SignalError
from ..io import Session, open_session
from ..notice import SIMULATED, simulated_caption
from ..paper import SETPOINT_RULE, table_i
from ..signals.grid import fit_spine_axis, position_along_mm
from ..signals.tangential import metadata_sensor_yaw_deg, tangential_component
from ..sim.anatomy import Subject, sample_subject
from ..sim.dynamics import ScanProtocol
from ..sim.session import SimulationConfig, simulate_session
from .result import FigureResult
from .style import mark_simulated, new_figure, setpoint_colour


@dataclass(frozen=True)
class ForceFigureConfig(Config):
    """Who is scanned and how (SIMULATED subjects; the paper's set points and 20 mm/s)."""

    bmis: tuple[float, float] = (21.5, 27.5)
    setpoints_n: tuple[float, ...] = table_i(2).setpoints_n
    speed_mm_s: float = SETPOINT_RULE.optimal_speed_mm_s
    muscularity: float = 0.3
    seed: int = 1
    vertebra_index: int = 2
    """Which vertebra (0: L5, caudal first) the single-vertebra figure shows."""
    vertebra_setpoint_n: float = SETPOINT_RULE.high_n
    window_mm: float = 15.0
    """Margin either side of the vertebra in the single-vertebra figure [mm]."""


def _subjects(config: ForceFigureConfig) -> list[Subject]:
    names = ("BMI<23", "BMI>23")
    return [
        sample_subject(np.random.default_rng(21 + k), names[k], bmi=bmi, muscularity=config.muscularity)
        for k, bmi in enumerate(config.bmis)
    ]


def _scan(subject: Subject, setpoint: float, speed: float, folder: Path, seed: int) -> Session:
    path = folder / f"{subject.subject_id.replace('<', 'lt').replace('>', 'gt')}-{setpoint:g}N.mcap"
    config = SimulationConfig(
        protocol=ScanProtocol(force_setpoint_n=setpoint, speed_mm_s=speed), frames=False
    )
    simulate_session(subject, path, config=config, seed=seed)
    return open_session(path)


def along_spine(session: Session) -> tuple[FloatArray, FloatArray, FloatArray]:
    """At each wrench sample with a finite force and position: the position along the spine [mm] (on the
    fitted spine axis, from the first pose sample), the tangential force Fy along that axis [N] (as the
    force signal takes it, `tangential_component`) and the sensor's normal force Fz [N]. Raises
    `SignalError` without pose or wrench, or when the probe does not move."""
    pose, wrench = session.pose, session.wrench
    if pose is None or wrench is None:
        raise SignalError(f"{session.source}: the force figures need pose and wrench")
    axis = fit_spine_axis(pose)
    t_ns, fy, _ = tangential_component(
        session, axis, pose, sensor_yaw_deg=metadata_sensor_yaw_deg(session.metadata)
    )
    s = position_along_mm(axis, pose, t_ns)
    fz = np.asarray(wrench.force_n[:, 2], dtype=np.float64)
    ok = np.isfinite(s) & np.isfinite(fy) & np.isfinite(fz)
    return (
        np.asarray(s[ok], dtype=np.float64),
        np.asarray(fy[ok], dtype=np.float64),
        fz[ok],
    )


def spike_amplitude_n(s_mm: FloatArray, fy: FloatArray, extents: list[tuple[float, float]]) -> float:
    """Mean over the vertebrae of the peak-to-peak Fy [N] within each spinous process's extent."""
    amps = [
        float(np.ptp(fy[(s_mm >= a) & (s_mm < b)])) for a, b in extents if np.any((s_mm >= a) & (s_mm < b))
    ]
    return float(np.mean(amps)) if amps else float("nan")


def figure_force_vs_setpoint(config: ForceFigureConfig | None = None) -> FigureResult:
    """Fy along the scan at each set point, one panel per BMI group (SIMULATED)."""
    config = config or ForceFigureConfig()
    subjects = _subjects(config)
    fig = new_figure(7.0, 4.6)
    axes = fig.subplots(len(subjects), 1, sharex=True)
    groups: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for ax, subject in zip(axes, subjects, strict=True):
            extents = [(v.start_mm, v.end_mm) for v in subject.vertebrae]
            traces = []
            for setpoint in config.setpoints_n:
                s, fy, _ = along_spine(_scan(subject, setpoint, config.speed_mm_s, Path(tmp), config.seed))
                ax.plot(s, fy, color=setpoint_colour(setpoint), lw=0.8, label=f"{setpoint:g} N")
                traces.append(
                    {
                        "setpoint_n": setpoint,
                        "positions_mm": s,
                        "fy_n": fy,
                        "mean_spike_amplitude_n": spike_amplitude_n(s, fy, extents),
                    }
                )
            for v in subject.vertebrae:
                ax.axvspan(v.start_mm, v.end_mm, color="0.88", zorder=0)
                ax.text(
                    v.centre_mm, 0.92, v.level, ha="center", fontsize=7, transform=ax.get_xaxis_transform()
                )
            ax.set_title(f"{subject.subject_id}: {SIMULATED} subject, BMI {subject.bmi:g}")
            ax.set_ylabel("tangential force Fy [N]")
            ax.legend(loc="lower left", ncol=len(config.setpoints_n))
            groups.append(
                {
                    "group": subject.subject_id,
                    "bmi": subject.bmi,
                    "vertebrae": [
                        {"level": v.level, "start_mm": v.start_mm, "end_mm": v.end_mm}
                        for v in subject.vertebrae
                    ],
                    "traces": traces,
                }
            )
    axes[-1].set_xlabel("position along the scan [mm] (grey: labelled spinous processes)")
    mark_simulated(fig, True)
    amp = "; ".join(
        f"{g['group']}: "
        + ", ".join(f"{t['setpoint_n']:g} N {t['mean_spike_amplitude_n']:.2f} N" for t in g["traces"])
        for g in groups
    )
    caption = (
        f"{simulated_caption(True)}Tangential force Fy along the lumbar spine at set points "
        f"{', '.join(f'{f:g}' for f in config.setpoints_n)} N ({config.speed_mm_s:g} mm/s) for a "
        f"subject with BMI < 23 ({config.bmis[0]:g}) and one with BMI > 23 ({config.bmis[1]:g}). A higher "
        f"set point gives sharper vertebral spikes (mean peak-to-peak Fy over the spinous processes: {amp})."
    )
    return FigureResult(
        "force_vs_setpoint",
        caption,
        fig,
        {"groups": groups, "speed_mm_s": config.speed_mm_s, "config": config},
        simulated=True,
    )


def figure_force_over_vertebra(config: ForceFigureConfig | None = None) -> FigureResult:
    """Fy and Fz (median removed) against position over one vertebra, with its labelled extent and apex."""
    config = config or ForceFigureConfig()
    subject = _subjects(config)[0]
    vertebra = subject.vertebrae[config.vertebra_index]
    with tempfile.TemporaryDirectory() as tmp:
        s, fy, fz = along_spine(
            _scan(subject, config.vertebra_setpoint_n, config.speed_mm_s, Path(tmp), config.seed + 1)
        )
    near = (s > vertebra.start_mm - config.window_mm) & (s < vertebra.end_mm + config.window_mm)
    s, fy, fz = s[near], fy[near] - np.median(fy[near]), fz[near] - np.median(fz[near])
    fig = new_figure(6.0, 3.6)
    ax = fig.subplots()
    ax.plot(s, fy, color="#c0392b", label="Fy (tangential), median removed")
    ax.plot(s, fz, color="#1f4e79", label="Fz (normal), median removed")
    ax.axvspan(vertebra.start_mm, vertebra.end_mm, color="0.88", zorder=0, label=f"{vertebra.level} extent")
    ax.axvline(vertebra.centre_mm, color="k", lw=0.6, ls="--", label="apex")
    ax.set_xlabel("position along the scan [mm]")
    ax.set_ylabel("force [N]")
    ax.set_title(
        f"{SIMULATED} force over one vertebra ({vertebra.level}, {config.vertebra_setpoint_n:g} N, "
        f"{config.speed_mm_s:g} mm/s)"
    )
    ax.legend()
    mark_simulated(fig, True)
    caption = (
        f"{simulated_caption(True)}Force over a single vertebra ({vertebra.level} of a subject with BMI "
        f"{subject.bmi:g}, {config.vertebra_setpoint_n:g} N, {config.speed_mm_s:g} mm/s): over flat back the "
        "reaction force is along z; over the spinous process the tangential component Fy rises, crosses "
        "back at the apex and reverses sign on the far side."
    )
    data = {
        "level": vertebra.level,
        "extent_mm": (vertebra.start_mm, vertebra.end_mm),
        "apex_mm": vertebra.centre_mm,
        "positions_mm": s,
        "fy_n": fy,
        "fz_n": fz,
        "setpoint_n": config.vertebra_setpoint_n,
    }
    return FigureResult("force_over_vertebra", caption, fig, data, simulated=True)
