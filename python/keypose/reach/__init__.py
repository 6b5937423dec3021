"""Reachability maps: can a robot put its gripper site at a pose? (docs/reach.md)

A map is a voxel grid over the task workspace (0.05 m by default) times an orientation grid
(the cubed hypersphere, 4 n^3 bins; n = 8 gives bins of at most 19.4 degrees). It is built in
C++ from the robot's MJCF through the MuJoCo C API, with FCL collision checking, by FK sampling
and damped-least-squares IK, and queried in batches::

    import keypose.reach as reach
    m = reach.build("UR5e", "square", output="ur5e_square.kpreach")
    m = reach.load("ur5e_square.kpreach")
    ok, score = m.query(positions, quats_xyzw)        # (..., 3), (..., 4) -> (...), (...)

Quaternions are xyzw (robosuite's order); positions are metres in the world frame of the
robosuite arena; the pose is that of the gripper's ``grip_site`` (``robot0_eef_pos`` and
``robot0_eef_quat_site``).
"""

from __future__ import annotations

from .. import _core
from .mjcf import ROBOTS, ReachError, ReachModelError, ReachUnavailable, compose

if not getattr(_core, "with_reach", False):
    raise ReachUnavailable(
        "this keypose was built without reachability maps (CMake option "
        "KEYPOSE_WITH_REACH=OFF): rebuild it with the option on (needs libmujoco-dev "
        "and libfcl-dev)"
    )

from .build import BUILD_DEFAULTS, build  # noqa: E402  (after the check above)
from .evaluate import (
    ORIENTATION_SETS,
    QUERY_MODES,
    confusion,
    evaluate,
    evaluate_poses,  # noqa: E402
    evaluation_text,
    event_poses,
    perturb_poses,
    sample_poses,
)
from .map import (
    CELL_RULES,
    CENTRE_BIT,
    EXACT_DEFAULTS,
    MAP_SUFFIX,
    SCORE_MAX,
    ReachMap,  # noqa: E402
    ReachMapError,
    load,
    orientation_bins,
    orientation_grid,
    topdown_bins,
)
from .model import TASKS, PoseError, RobotModel, model_path, robot_model  # noqa: E402
from .plot import plot  # noqa: E402

__all__ = [
    "ROBOTS",
    "TASKS",
    "ReachError",
    "ReachModelError",
    "ReachMapError",
    "PoseError",
    "ReachUnavailable",
    "RobotModel",
    "ReachMap",
    "build",
    "load",
    "model_path",
    "robot_model",
    "sample_poses",
    "evaluate",
    "evaluate_poses",
    "evaluation_text",
    "event_poses",
    "perturb_poses",
    "plot",
    "compose",
    "confusion",
    "orientation_bins",
    "orientation_grid",
    "topdown_bins",
    "BUILD_DEFAULTS",
    "EXACT_DEFAULTS",
    "CELL_RULES",
    "QUERY_MODES",
    "ORIENTATION_SETS",
    "MAP_SUFFIX",
    "SCORE_MAX",
    "CENTRE_BIT",
]
