"""Write a small synthetic example session (MCAP, per data_schema) for the quick start.

This is a toy trace, not the simulator: the probe moves 160 mm cranially along the robot's base y axis at
20 mm/s, the tangential force gains a smooth bump over each of five evenly spaced "vertebrae", and the
frames are noise with a brighter band over each vertebra. Its metadata says it is synthetic.

    python examples/make_example_session.py examples/out/example.mcap
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from spinefuse.io.writer import SessionWriter

SPEED_M_S = 0.020
DURATION_S = 8.0
START_NS = 1_765_000_000_000_000_000
LEVELS = ("L5", "L4", "L3", "L2", "L1")
FIRST_CENTRE_MM, SPACING_MM, HALF_WIDTH_MM = 20.0, 32.0, 9.0


def write_example(path: Path, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    centres_mm = FIRST_CENTRE_MM + SPACING_MM * np.arange(len(LEVELS))
    metadata = {
        "schema_version": 1,
        "subject_id": "example-01",
        "bmi": 22.5,
        "force_setpoint_n": 10.0,
        "speed_mm_s": SPEED_M_S * 1e3,
        "probe": {"type": "linear", "orientation": "transverse", "depth_mm": 40.0},
        "simulated": True,
        "operator_notes": "Synthetic toy trace from examples/make_example_session.py, not a recording.",
    }
    labels = {
        "schema_version": 1,
        "levels": [
            {"level": name, "start_mm": float(c - HALF_WIDTH_MM), "end_mm": float(c + HALF_WIDTH_MM)}
            for name, c in zip(LEVELS, centres_mm, strict=True)
        ],
    }

    def along_mm(t_s: np.ndarray) -> np.ndarray:
        return np.asarray(SPEED_M_S * 1e3 * t_s)

    def bump(s_mm: np.ndarray) -> np.ndarray:
        d = s_mm[:, None] - centres_mm[None, :]
        return np.asarray(np.sum(-d / HALF_WIDTH_MM * np.exp(-0.5 * (d / HALF_WIDTH_MM) ** 2), axis=1))

    with SessionWriter(path, metadata=metadata, labels=labels) as writer:
        t_pose = np.arange(0.0, DURATION_S, 0.01)
        y = along_mm(t_pose) / 1e3
        position = np.c_[0.45 + 0.0005 * rng.standard_normal(len(y)), y, np.full(len(y), 0.30)]
        orientation = np.tile([1.0, 0.0, 0.0, 0.0], (len(y), 1))  # probe pointing down the base z axis
        writer.write_pose(START_NS + (t_pose * 1e9).astype(np.int64), position, orientation)
        t_ft = np.arange(0.0, DURATION_S, 0.002)
        s = along_mm(t_ft)
        force = np.c_[
            0.1 * rng.standard_normal(len(s)),
            1.5 * bump(s) + 0.05 * rng.standard_normal(len(s)),
            -10.0 + 0.2 * rng.standard_normal(len(s)),
        ]
        writer.write_wrench(START_NS + (t_ft * 1e9).astype(np.int64), force, np.zeros_like(force))
        for t in np.arange(0.0, DURATION_S, 1 / 30):
            s_mm = float(along_mm(np.array([t]))[0])
            over = np.exp(-0.5 * (np.min(np.abs(s_mm - centres_mm)) / HALF_WIDTH_MM) ** 2)
            image = rng.gamma(2.0, 20.0, size=(96, 128))
            image[30:36, 40:88] += 120.0 * over
            writer.write_frame(START_NS + int(t * 1e9), np.clip(image, 0, 255).astype(np.uint8))
    return path


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("examples/out/example.mcap")
    print(write_example(out))
