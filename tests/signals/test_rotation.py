"""Probe orientations in numpy: the slerp and the rotations equal scipy's."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from spinefuse.signals.rotation import apply_rotations, rotations_at


def test_numpy_slerp_equals_scipys() -> None:
    """`rotations_at` (numpy slerp, shortest arc, held at the ends) rotates as scipy's Slerp does, for
    unnormalised quaternions of either sign."""
    from scipy.spatial.transform import Rotation, Slerp

    rng = np.random.default_rng(5)
    n = 40
    q = Rotation.from_rotvec(np.cumsum(rng.normal(0.0, 0.3, (n, 3)), axis=0)).as_quat()
    q *= rng.uniform(0.5, 2.0, (n, 1)) * np.where(rng.random((n, 1)) < 0.3, -1.0, 1.0)
    t = np.cumsum(rng.integers(5_000_000, 20_000_000, n)).astype(np.int64)
    at = np.concatenate([t, rng.integers(t[0] - 10**8, t[-1] + 10**8, 300)]).astype(np.int64)
    mine = rotations_at(SimpleNamespace(orientation_xyzw=q, t_ns=t), at)  # type: ignore[arg-type]
    span = (t[-1] - t[0]) * 1e-9
    ref = Slerp((t - t[0]) * 1e-9, Rotation.from_quat(q))(np.clip((at - t[0]) * 1e-9, 0.0, span))
    v = rng.normal(size=(len(at), 3))
    np.testing.assert_allclose(apply_rotations(mine, v), ref.apply(v), atol=1e-12)
    np.testing.assert_allclose(apply_rotations(mine, np.eye(3)[0]), ref.apply(np.eye(3)[0]), atol=1e-12)
