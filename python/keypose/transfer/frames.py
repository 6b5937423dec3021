"""The one conversion between the two end-effector frames of the project.

Labelled keyposes (and the policies' observations) take their rotation from
``robot0_eef_quat``, the gripper's hand body (robomimic's key); reachability maps and the OSC
controller use the grip site (``robot0_eef_quat_site``). Both share the position
(``robot0_eef_pos`` is the grip site's). On robosuite 1.5's grippers the site is the hand turned
by a constant rotation: ``R_site = R_hand @ HAND_TO_SITE[gripper]`` (measured on the scripted
Panda demos: -90 degrees about the hand's z axis at every frame, to 1e-7 rad).
"""

from __future__ import annotations

import numpy as np

from ..errors import KeyposeError
from ..geometry import r6d_to_matrix
from ..layout import POS, R6D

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
    from ..geometry import r6d_to_quat

    k = np.asarray(keyposes, np.float64)
    return k[..., POS], r6d_to_quat(r6d_hand_to_site(k[..., R6D], gripper))
