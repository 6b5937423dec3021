"""Rotation helpers on numpy arrays, backed by the C++ core. Quaternions are xyzw."""

from __future__ import annotations

import numpy as np

from . import _core


def quat_to_r6d(quats: np.ndarray) -> np.ndarray:
    """6-D rotations ``[R[:,0]; R[:,1]]`` of xyzw quaternions; shape (..., 4) -> (..., 6)."""
    q = np.asarray(quats, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quats must have shape (..., 4), got {q.shape}")
    return _core.quats_to_r6d(q.reshape(-1, 4)).reshape(q.shape[:-1] + (6,))


def r6d_to_quat(r6d: np.ndarray) -> np.ndarray:
    """xyzw quaternions (w >= 0) of 6-D rotations by Gram-Schmidt; (..., 6) -> (..., 4)."""
    r = np.asarray(r6d, dtype=np.float64)
    if r.shape[-1:] != (6,):
        raise ValueError(f"r6d must have shape (..., 6), got {r.shape}")
    return _core.r6d_to_quats(r.reshape(-1, 6)).reshape(r.shape[:-1] + (4,))


# Plain numpy forms, for batched analysis (the C++ conversions above are the reference ones).


def r6d_to_matrix(r6d: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt (DESIGN section 3)."""
    a, b = r6d[..., :3], r6d[..., 3:6]
    x = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b - (x * b).sum(-1, keepdims=True) * x
    y = b / np.linalg.norm(b, axis=-1, keepdims=True)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) xyzw -> (..., 3, 3) (scipy's Rotation; the quaternion is normalised)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def rotation_angle_deg(ra: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """Geodesic angle between rotation matrices, degrees."""
    tr = np.einsum("...ij,...ij->...", ra, rb)
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
