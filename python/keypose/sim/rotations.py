"""Small rotation helpers of the scripted experts (numpy/scipy). Quaternions are ``xyzw``.

The 6-D rotation has one implementation, in the C++ core (``keypose.quat_to_r6d``); quaternion
to matrix is ``keypose.geometry.quat_to_matrix``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def mat_to_quat(mat) -> np.ndarray:
    """``xyzw`` quaternion of a rotation matrix (or an ``(N, 3, 3)`` batch)."""
    return Rotation.from_matrix(np.asarray(mat, dtype=np.float64)).as_quat()


def mat_to_rotvec(mat) -> np.ndarray:
    """Axis-angle vector (radians) of a rotation matrix, as the absolute OSC action expects."""
    return Rotation.from_matrix(np.asarray(mat, dtype=np.float64)).as_rotvec()


def rotvec_to_mat(rotvec) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()


def rotz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(mat) -> float:
    """Heading of a rotation's x axis in the world xy plane, radians."""
    mat = np.asarray(mat)
    return float(np.arctan2(mat[1, 0], mat[0, 0]))


def wrap_angle(angle: float) -> float:
    """Angle wrapped to ``(-pi, pi]``."""
    wrapped = (angle + np.pi) % (2.0 * np.pi) - np.pi
    return float(np.pi if wrapped == -np.pi else wrapped)


def angle_between(mat_a, mat_b) -> float:
    """Geodesic angle between two rotations, radians."""
    return float(Rotation.from_matrix(np.asarray(mat_a).T @ np.asarray(mat_b)).magnitude())


class RotationPath:
    """Spherical interpolation between two rotation matrices, ``s`` in [0, 1]."""

    def __init__(self, mat_a, mat_b):
        self._slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([mat_a, mat_b])))

    def __call__(self, s: float) -> np.ndarray:
        return self._slerp(float(np.clip(s, 0.0, 1.0))).as_matrix()
