"""The vector layouts every stage shares: the 23-D observation, the 11-D keypose and the 10-D
action (DESIGN section 3). Each slice is written here once; the keypose's width comes from the
C++ core, which builds the keyposes.

Observation (world frame): ``object`` (robosuite 1.5's 14-D object-state: object-to-eef position
and xyzw quaternion, then the object's position and xyzw quaternion), ``robot0_eef_pos``,
``robot0_eef_quat`` (the hand body, xyzw), ``robot0_gripper_qpos`` (two finger joints).
Keypose: position (3), 6-D rotation ``[R[:, 0]; R[:, 1]]`` of the hand (6), finger joints (2).
Action: position (3) and 6-D rotation (6) of the grip site, gripper command (1).
"""

from __future__ import annotations

from . import _core

#: The observation's dataset keys, in order, with their widths.
OBS_KEYS = (("object", 14), ("robot0_eef_pos", 3), ("robot0_eef_quat", 4), ("robot0_gripper_qpos", 2))
OBS_DIM = sum(width for _, width in OBS_KEYS)


def _key_slices() -> dict[str, slice]:
    out, start = {}, 0
    for key, width in OBS_KEYS:
        out[key] = slice(start, start + width)
        start += width
    return out


#: Columns of each observation key in the observation vector.
OBS_SLICES = _key_slices()
EEF_POS = OBS_SLICES["robot0_eef_pos"]
EEF_QUAT = OBS_SLICES["robot0_eef_quat"]
GRIPPER_QPOS = OBS_SLICES["robot0_gripper_qpos"]
#: Inside ``object`` (robosuite 1.5's order; 1.4 had another): the object's world position and
#: quaternion, and its height (checked on the demos: it rests on the support, rises with a grasp).
_OBJECT = OBS_SLICES["object"].start
OBJECT_POS = slice(_OBJECT + 7, _OBJECT + 10)
OBJECT_QUAT = slice(_OBJECT + 10, _OBJECT + 14)
OBJECT_Z = OBJECT_POS.start + 2

#: The keypose vector (the core's ``kKeyposeDim``).
KEYPOSE_DIM = int(_core.KEYPOSE_DIM)
POS = slice(0, 3)
R6D = slice(3, 9)
FINGERS = slice(9, KEYPOSE_DIM)

#: The absolute action: position and 6-D rotation as in the keypose (POS, R6D), then the gripper.
ACTION_DIM = 10
GRIPPER_COMMAND = 9

__all__ = [
    "OBS_KEYS",
    "OBS_DIM",
    "OBS_SLICES",
    "EEF_POS",
    "EEF_QUAT",
    "GRIPPER_QPOS",
    "OBJECT_POS",
    "OBJECT_QUAT",
    "OBJECT_Z",
    "KEYPOSE_DIM",
    "POS",
    "R6D",
    "FINGERS",
    "ACTION_DIM",
    "GRIPPER_COMMAND",
]
