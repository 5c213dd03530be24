"""Probe orientations in numpy: quaternion slerp at given times and rotation matrices applied to vectors.

Quaternions are (x, y, z, w), as `PoseTrack.orientation_xyzw`. numpy only: `scipy.spatial` takes ~0.25 s to
import, and these equal `scipy.spatial.transform.Slerp` and `Rotation.apply`.
"""

from __future__ import annotations

import numpy as np

from ..arrays import FloatArray, Int64Array
from ..io.session import PoseTrack

_IDENTITY_XYZW = np.array([0.0, 0.0, 0.0, 1.0])


def orientation_known(pose: PoseTrack | None) -> bool:
    """Whether `pose` carries a real orientation (finite, and not all the identity readers write for
    recordings without one)."""
    if pose is None or len(pose) < 1:
        return False
    q = pose.orientation_xyzw
    ok = np.all(np.isfinite(q), axis=1)
    if not np.any(ok):
        return False
    # readers write the identity for recordings without orientation (probe z up is not a scan pose)
    return not bool(np.all(q[ok] == _IDENTITY_XYZW))


def _quat_mul(p: FloatArray, q: FloatArray) -> FloatArray:
    """Hamilton products p ⊗ q of quaternions (x, y, z, w), row by row."""
    px, py, pz, pw = np.moveaxis(p, -1, 0)
    qx, qy, qz, qw = np.moveaxis(q, -1, 0)
    return np.stack(
        (
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
            pw * qw - px * qx - py * qy - pz * qz,
        ),
        axis=-1,
    )


def _matrices(q: FloatArray) -> FloatArray:
    """Rotation matrices (n, 3, 3) of unit quaternions (x, y, z, w)."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)), axis=-1),
            np.stack((2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)), axis=-1),
            np.stack((2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)), axis=-1),
        ),
        axis=-2,
    )


def rotations_at(pose: PoseTrack, t_ns: Int64Array) -> FloatArray:
    """The probe's rotation matrices (n, 3, 3, probe → base) at `t_ns` [ns]: the pose orientations
    interpolated by slerp along the shortest arc (as `scipy.spatial.transform.Slerp`), held at the ends.
    numpy only: scipy.spatial takes ~0.25 s to import."""
    q = pose.orientation_xyzw
    ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(np.nan_to_num(q), axis=1) > 1e-9)
    t_pose, index = np.unique(pose.t_ns[ok], return_index=True)
    quats = q[ok][index].astype(np.float64)
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    if len(t_pose) == 1:
        return np.repeat(_matrices(quats), len(t_ns), axis=0)
    ref = t_pose[0]
    xp = (t_pose - ref).astype(np.float64) * 1e-9
    x = np.clip((t_ns - ref).astype(np.float64) * 1e-9, xp[0], xp[-1])
    k = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
    alpha = (x - xp[k]) / (xp[k + 1] - xp[k])
    start = quats[k]
    conj = start * np.array([-1.0, -1.0, -1.0, 1.0])
    delta = _quat_mul(conj, quats[k + 1])
    delta[delta[:, 3] < 0] *= -1.0  # the shortest arc
    sin_half = np.linalg.norm(delta[:, :3], axis=1)
    half = np.arctan2(sin_half, delta[:, 3])  # half the relative angle, in [0, pi/2]
    axis_ = np.divide(
        delta[:, :3], sin_half[:, None], out=np.zeros_like(delta[:, :3]), where=sin_half[:, None] > 0
    )
    step = np.concatenate((axis_ * np.sin(alpha * half)[:, None], np.cos(alpha * half)[:, None]), axis=1)
    return _matrices(_quat_mul(start, step))


def apply_rotations(rotations: FloatArray, vectors: FloatArray) -> FloatArray:
    """Each rotation matrix (n, 3, 3) applied to its vector (n, 3), or all of them to one vector (3,)."""
    if vectors.ndim == 1:
        return rotations @ vectors
    return np.asarray(np.einsum("nij,nj->ni", rotations, vectors), dtype=np.float64)
