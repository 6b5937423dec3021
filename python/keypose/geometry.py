"""The rotation helpers of the package (its one home in Python): the 6-D rotation from the C++
core, scipy's Rotation for the rest. Quaternions are xyzw."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from . import _core
from .errors import KeyposeError
from .layout import POS, R6D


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


# -- rotations of the scripted experts and headings (scipy) ---------------------------------


def heading(r: np.ndarray) -> np.ndarray:
    """Heading (radians) of rotations' x axes in the world xy plane; (..., 3, 3) -> (...)."""
    return np.arctan2(r[..., 1, 0], r[..., 0, 0])


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def mat_to_quat(mat, positive_w: bool = False) -> np.ndarray:
    """``xyzw`` quaternion of a rotation matrix (or an ``(N, 3, 3)`` batch); with ``positive_w``
    on the side of q ~ -q where w >= 0."""
    q = Rotation.from_matrix(np.asarray(mat, dtype=np.float64)).as_quat()
    if positive_w:
        q = np.where(q[..., 3:] < 0, -q, q)
    return q


def mat_to_rotvec(mat) -> np.ndarray:
    """Axis-angle vector (radians) of a rotation matrix, as the absolute OSC action expects."""
    return Rotation.from_matrix(np.asarray(mat, dtype=np.float64)).as_rotvec()


def rotvec_to_mat(rotvec) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()


def rotz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(mat) -> float:
    """Heading of a rotation's x axis in the world xy plane, radians (one matrix)."""
    return float(heading(np.asarray(mat)))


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


# -- the hand body and the grip site ----------------------------------------------------------
# The one conversion between the two end-effector frames of the project.
#
# Labelled keyposes (and the policies' observations) take their rotation from
# ``robot0_eef_quat``, the gripper's hand body (robomimic's key); reachability maps and the OSC
# controller use the grip site (``robot0_eef_quat_site``). Both share the position
# (``robot0_eef_pos`` is the grip site's). On robosuite 1.5's grippers the site is the hand turned
# by a constant rotation: ``R_site = R_hand @ HAND_TO_SITE[gripper]`` (measured on the scripted
# Panda demos: -90 degrees about the hand's z axis at every frame, to 1e-7 rad).

_RZ_MINUS_90 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

#: Rotation from the hand-body frame to the grip-site frame, per gripper model.
HAND_TO_SITE = {"PandaGripper": _RZ_MINUS_90}


def hand_to_site_rotation(gripper: str = "PandaGripper") -> np.ndarray:
    try:
        return HAND_TO_SITE[gripper]
    except KeyError:
        raise KeyposeError(
            f"no hand-to-site rotation known for gripper {gripper!r} (known: {', '.join(sorted(HAND_TO_SITE))})"
        ) from None


def r6d_hand_to_site(r6d: np.ndarray, gripper: str = "PandaGripper") -> np.ndarray:
    """6-D rotations (..., 6) of the hand frame to the grip-site frame: columns of R @ offset,
    with R orthonormalised first (Gram-Schmidt)."""
    r = r6d_to_matrix(np.asarray(r6d, np.float64)) @ hand_to_site_rotation(gripper)
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def keyposes_to_site_poses(keyposes: np.ndarray, gripper: str = "PandaGripper") -> tuple[np.ndarray, np.ndarray]:
    """Site positions (..., 3) and xyzw quaternions (..., 4) of 11-D keyposes (hand frame)."""
    k = np.asarray(keyposes, np.float64)
    return k[..., POS], r6d_to_quat(r6d_hand_to_site(k[..., R6D], gripper))
