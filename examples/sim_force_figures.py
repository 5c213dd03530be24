"""Figures of simulated force traces, in the manner of the paper's force figures (SIMULATED data).

1. Tangential force along the spine at set points 2, 10 and 15 N, for a subject with BMI < 23 and one with
   BMI > 23 (the paper's force-vs-set-point figure).
2. The force trace over a single vertebra: tangential and normal components against position, with the
   spinous process's labelled extent.

    python examples/sim_force_figures.py examples/figures
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from spinefuse.io import Session, open_session
from spinefuse.sim.anatomy import Subject, sample_subject
from spinefuse.sim.dynamics import ScanProtocol
from spinefuse.sim.session import SimulationConfig, simulate_session


def _scan(subject: Subject, setpoint: float, folder: Path, seed: int) -> Session:
    path = folder / f"{subject.subject_id}-{setpoint:g}N.mcap"
    config = SimulationConfig(protocol=ScanProtocol(force_setpoint_n=setpoint, speed_mm_s=20.0), frames=False)
    simulate_session(subject, path, config=config, seed=seed)
    return open_session(path)


def _along(session: Session) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position along the scan [mm] at each wrench sample, and Fy, Fz [N]."""
    assert session.pose is not None and session.wrench is not None
    p = session.pose.position_m
    axis = (p[-1] - p[0]) / np.linalg.norm(p[-1] - p[0])
    s = np.interp(session.wrench.t_ns, session.pose.t_ns, (p - p[0]) @ axis * 1e3)
    return s, session.wrench.force_n[:, 1], session.wrench.force_n[:, 2]


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    subjects = [
        sample_subject(np.random.default_rng(21), "BMI<23", bmi=21.5, muscularity=0.3),
        sample_subject(np.random.default_rng(22), "BMI>23", bmi=27.5, muscularity=0.3),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for ax, subject in zip(axes, subjects, strict=True):
            for setpoint, color in ((2.0, "tab:green"), (10.0, "tab:blue"), (15.0, "tab:red")):
                s, fy, _ = _along(_scan(subject, setpoint, folder, seed=1))
                ax.plot(s, fy, color=color, lw=0.8, label=f"{setpoint:g} N")
            for v in subject.vertebrae:
                ax.axvspan(v.start_mm, v.end_mm, color="0.85", zorder=0)
                ax.text(v.centre_mm, ax.get_ylim()[1] * 0.85, v.level, ha="center", fontsize=8)
            ax.set_title(f"SIMULATED subject, BMI {subject.bmi:g}", fontsize=10)
            ax.set_ylabel("tangential force Fy [N]")
            ax.legend(loc="lower left", fontsize=8, ncol=3)
        axes[-1].set_xlabel("position along the scan [mm] (grey: labelled spinous processes)")
        fig.tight_layout()
        fig.savefig(out / "force_vs_setpoint.png", dpi=110)

        subject = subjects[0]
        vertebra = subject.vertebrae[2]
        s, fy, fz = _along(_scan(subject, 15.0, folder, seed=2))
        near = (s > vertebra.start_mm - 15) & (s < vertebra.end_mm + 15)
        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(
            s[near], fy[near] - np.median(fy[near]), label="Fy (tangential), median removed", color="tab:red"
        )
        ax.plot(
            s[near], fz[near] - np.median(fz[near]), label="Fz (normal), median removed", color="tab:blue"
        )
        ax.axvspan(
            vertebra.start_mm, vertebra.end_mm, color="0.85", zorder=0, label=f"{vertebra.level} extent"
        )
        ax.axvline(vertebra.centre_mm, color="k", lw=0.6, ls="--", label="apex")
        ax.set_xlabel("position along the scan [mm]")
        ax.set_ylabel("force [N]")
        ax.set_title(f"SIMULATED force over one vertebra ({vertebra.level}, 15 N, 20 mm/s)", fontsize=10)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "force_over_vertebra.png", dpi=110)
    print(f"wrote {out / 'force_vs_setpoint.png'} and {out / 'force_over_vertebra.png'}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("examples/figures"))
