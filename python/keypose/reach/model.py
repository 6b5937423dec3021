"""Robot arms loaded by the C++ core from MJCF (FK, limits, collisions, IK), and the poses and
configurations they take (docs/reach.md, sections 1-2)."""

from __future__ import annotations

import contextlib
import os

import numpy as np

from .. import _core
from ..progress import progress as progress_bar
from .mjcf import (
    COMPOSER_VERSION,
    TASK_ENVS,
    ReachError,
    ReachModelError,
    canonical_gripper,
    canonical_robot,
    canonical_task,
    compose,
)

#: Warm starts per pose, IK iterations, tolerances and the neighbours' stall ratio of the exact
#: rule: the C++ core's defaults (reach.hpp, ExactOptions), read from the binding.
EXACT_DEFAULTS = _core.ReachMapCore.exact_defaults()
#: Iterations and tolerances of the careful IK (``ik``, ``ground_truth``): the core's
#: (reach.hpp, reference_ik_defaults), read from the binding.
IK_DEFAULTS = _core.IK_DEFAULTS
#: Tasks with a robosuite arena to place the robot in.
TASKS = tuple(TASK_ENVS)


class PoseError(ReachError):
    """A pose or configuration array has the wrong shape or holds NaN, infinity or a zero
    quaternion."""


@contextlib.contextmanager
def _translate(kind: type, context: str = ""):
    """Core errors (ValueError from the bindings) as keypose errors of ``kind``."""
    try:
        yield
    except ReachError:
        raise
    except ValueError as error:
        prefix = f"{context}: " if context else ""
        raise kind(f"{prefix}{error}") from None


def _poses(pos, quat) -> tuple[np.ndarray, np.ndarray, tuple]:
    """(N, 3) and (N, 4) float64 views of pose arrays of shapes (..., 3) and (..., 4)."""
    pos = np.asarray(pos, dtype=np.float64)
    quat = np.asarray(quat, dtype=np.float64)
    if pos.ndim < 1 or pos.shape[-1] != 3:
        raise PoseError(f"positions must have shape (..., 3), got {pos.shape}")
    if quat.ndim < 1 or quat.shape[-1] != 4:
        raise PoseError(f"quaternions (xyzw) must have shape (..., 4), got {quat.shape}")
    if pos.shape[:-1] != quat.shape[:-1]:
        raise PoseError(f"positions {pos.shape} and quaternions {quat.shape} hold different numbers of poses")
    batch = pos.shape[:-1]
    return (np.ascontiguousarray(pos.reshape(-1, 3)), np.ascontiguousarray(quat.reshape(-1, 4)), batch)


def _configs(q, dof: int) -> tuple[np.ndarray, tuple]:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 1 or q.shape[-1] != dof:
        raise PoseError(f"configurations must have shape (..., {dof}), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise PoseError("configurations hold NaN or infinity")
    return np.ascontiguousarray(q.reshape(-1, dof)), q.shape[:-1]


class _Progress:
    """A progress bar per phase for the core's progress callbacks (or nothing)."""

    def __init__(self, enabled: bool, unit: str = "it"):
        self.enabled = enabled
        self.unit = unit
        self.bar = None
        self.phase = None

    def __call__(self, phase: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        if phase != self.phase:
            self.close()
            self.phase = phase
            self.bar = progress_bar(total, desc=phase, unit=self.unit, leave=False)
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


# --------------------------------------------------------------------------------------------
# Robot models


def _cache_dir(cache_dir: str | None) -> str:
    if cache_dir:
        return cache_dir
    if os.environ.get("KEYPOSE_CACHE_DIR"):
        return os.path.join(os.environ["KEYPOSE_CACHE_DIR"], "reach")
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "keypose", "reach")


def model_path(
    robot: str, task: str, *, gripper: str | None = None, cache_dir: str | None = None, refresh: bool = False
) -> str:
    """The composed MJCF file of ``robot`` in the arena of ``task`` (docs/reach.md).

    Composed once from robosuite (keypose.reach.mjcf) and cached under ``cache_dir`` (default
    ``$KEYPOSE_CACHE_DIR/reach`` or ``~/.cache/keypose/reach``), keyed by the robosuite version.
    ``gripper``: ``None`` for the Panda gripper on every arm, ``"default"`` for the robot's own.
    """
    from importlib.metadata import PackageNotFoundError, version

    robot = canonical_robot(robot)
    task = canonical_task(task)
    grip = canonical_gripper(robot, gripper)
    try:
        rs_version = version("robosuite")
    except PackageNotFoundError:
        rs_version = "unknown"
    folder = _cache_dir(cache_dir)
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"{robot}_{task}_{grip}_robosuite{rs_version}_v{COMPOSER_VERSION}.xml")
    if refresh or not os.path.exists(path):
        compose(robot, task, gripper=gripper, path=path)
    return path


class RobotModel:
    """A robot arm loaded by the C++ core from MJCF: FK to the gripper site, joint limits,
    FCL collision checking, IK.

    ``site`` and ``joints`` default to what the file's ``<custom>`` section names (files from
    :func:`model_path`); for another MJCF give them explicitly.
    """

    def __init__(self, path: str, *, site: str | None = None, joints: list[str] | None = None):
        path = os.fspath(path)
        with _translate(ReachModelError):
            self._core = _core.ReachRobot(path, site or "", list(joints or []))
        self.path = path

    @classmethod
    def from_robot(
        cls, robot: str, task: str, *, gripper: str | None = None, cache_dir: str | None = None
    ) -> "RobotModel":
        """The model of a robosuite robot in a task arena (see :func:`model_path`)."""
        return cls(model_path(robot, task, gripper=gripper, cache_dir=cache_dir))

    @property
    def dof(self) -> int:
        return self._core.dof

    @property
    def info(self) -> dict:
        """robot, gripper, task, site, joints, base_pose (xyzw), bounds, home as recorded."""
        return dict(self._core.info)

    @property
    def joints(self) -> list[str]:
        return list(self._core.info["joints"])

    @property
    def lower(self) -> np.ndarray:
        """Joint lower limits, rad (unlimited joints: -pi)."""
        return np.array(self._core.lower)

    @property
    def upper(self) -> np.ndarray:
        return np.array(self._core.upper)

    @property
    def bounds(self) -> np.ndarray | None:
        """The workspace box recorded in the file, shape (2, 3) [lo; hi], metres."""
        b = self._core.info["bounds"]
        return None if b is None else np.asarray(b, dtype=float).reshape(2, 3)

    @property
    def home(self) -> np.ndarray:
        return np.asarray(self._core.info["home"], dtype=float)

    @property
    def anchor_range(self) -> tuple[float, float]:
        """Smallest and largest distance (m) from the shoulder (the first joint's axis at the
        second joint) to the wrist anchor (the last joint's axis at the joint before it) over
        the joint limits, measured at load time: the exact rule's reach screen
        (docs/reach.md, "Exact queries")."""
        return tuple(self._core.anchor_range)

    def fk(self, q, *, reference: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Site pose of configurations q (..., dof), rad: positions (..., 3) and xyzw
        quaternions (..., 4) with w >= 0. ``reference`` uses MuJoCo's mj_kinematics."""
        flat, batch = _configs(q, self.dof)
        pos, quat = self._core.fk(flat, reference)
        return pos.reshape(batch + (3,)), quat.reshape(batch + (4,))

    def in_collision(self, q, *, reference: bool = False, depth: float = 0.0) -> np.ndarray:
        """True where the robot touches itself (non-adjacent links) or the static arena.
        ``reference`` asks MuJoCo's mj_collision instead of FCL, counting penetration deeper
        than ``depth`` metres."""
        flat, batch = _configs(q, self.dof)
        return self._core.in_collision(flat, reference, float(depth)).view(bool).reshape(batch)

    def screen(
        self, pos, quat, *, position_tolerance: float | None = None, orientation_tolerance: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The exact rule's two screens, which say "unreachable" without IK: ``(out_of_reach,
        blocked)`` of the batch shape. out_of_reach: the wrist anchor would lie outside
        :attr:`anchor_range` from the shoulder; blocked: the gripper (every geom rigid with the
        site), placed at the pose, penetrates the table, a bin or the arm's base deeper than
        any pose within the tolerances (default: the exact rule's, 1 mm and 0.01 rad) could
        move it. False says nothing about reachability."""
        p, w, batch = _poses(pos, quat)
        tp = EXACT_DEFAULTS["position_tolerance"] if position_tolerance is None else float(position_tolerance)
        tr = EXACT_DEFAULTS["orientation_tolerance"] if orientation_tolerance is None else float(orientation_tolerance)
        if not (tp >= 0 and tr >= 0):
            raise PoseError("tolerances must be non-negative numbers")
        with _translate(PoseError):
            far, blocked = self._core.screen(p, w, tp, tr)
        return far.view(bool).reshape(batch), blocked.view(bool).reshape(batch)

    def ik(
        self,
        pos,
        quat,
        *,
        seeds=None,
        restarts: int = 8,
        seed: int = 0,
        max_iterations: int = IK_DEFAULTS["max_iterations"],
        position_tolerance: float = IK_DEFAULTS["position_tolerance"],
        orientation_tolerance: float = IK_DEFAULTS["orientation_tolerance"],
        check_collision: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Multi-start damped-least-squares IK to site poses: (success (...), q (..., dof)).
        Tolerances in metres and radians; ``seeds`` (..., dof) are tried before the random
        restarts."""
        p, w, batch = _poses(pos, quat)
        seed_array = None
        if seeds is not None:
            seed_array, _ = _configs(seeds, self.dof)
        with _translate(PoseError):
            ok, q = self._core.ik(
                p,
                w,
                seed_array,
                int(restarts),
                int(seed),
                int(max_iterations),
                float(position_tolerance),
                float(orientation_tolerance),
                bool(check_collision),
            )
        return ok.view(bool).reshape(batch), q.reshape(batch + (self.dof,))

    def ground_truth(
        self,
        pos,
        quat,
        *,
        restarts: int = 64,
        seed: int = 0,
        max_iterations: int = IK_DEFAULTS["max_iterations"],
        position_tolerance: float = IK_DEFAULTS["position_tolerance"],
        orientation_tolerance: float = IK_DEFAULTS["orientation_tolerance"],
        progress: bool = False,
    ) -> np.ndarray:
        """Careful reachability of each pose: collision-free IK within joint limits from
        ``restarts`` random starts (parallel). The reference that maps are measured against."""
        p, w, batch = _poses(pos, quat)
        bar = _Progress(progress, unit="pose")
        try:
            with _translate(PoseError):
                out = self._core.ground_truth(
                    p,
                    w,
                    int(restarts),
                    int(seed),
                    int(max_iterations),
                    float(position_tolerance),
                    float(orientation_tolerance),
                    bar,
                )
        finally:
            bar.close()
        return out.view(bool).reshape(batch)


def robot_model(robot: str, task: str, *, gripper: str | None = None, cache_dir: str | None = None) -> RobotModel:
    """Shorthand for :meth:`RobotModel.from_robot`."""
    return RobotModel.from_robot(robot, task, gripper=gripper, cache_dir=cache_dir)
