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

import contextlib
import json
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from . import _core
from ._version import __version__
from .reach_mjcf import (COMPOSER_VERSION, ROBOTS, TASK_ENVS, ReachError, ReachModelError, ReachUnavailable,
                         canonical_gripper, canonical_robot, canonical_task, compose)

if not getattr(_core, "with_reach", False):
    raise ReachUnavailable("this keypose was built without reachability maps (CMake option "
                           "KEYPOSE_WITH_REACH=OFF): rebuild it with the option on (needs libmujoco-dev "
                           "and libfcl-dev)")

__all__ = [
    "ROBOTS", "TASKS", "ReachError", "ReachModelError", "ReachMapError", "PoseError",
    "RobotModel", "ReachMap", "build", "load", "model_path", "robot_model", "sample_poses",
    "evaluate", "evaluate_poses", "evaluation_text", "event_poses", "perturb_poses", "plot",
]

#: Tasks with a robosuite arena to place the robot in.
TASKS = tuple(TASK_ENVS)
#: Suffix of map files (any name works).
MAP_SUFFIX = ".kpreach"


#: Rules of :meth:`ReachMap.query`: "exact" (the default) asks IK for poses in reached cells;
#: "any" and "centre" are one lookup each.
CELL_RULES = ("exact", "any", "centre")
#: Warm starts per pose, IK iterations and the neighbours' stall ratio of the exact rule: the
#: C++ core's defaults (reach.hpp, ExactOptions), read from the binding.
EXACT_DEFAULTS = _core.ReachMapCore.exact_defaults()
#: Largest cell score value (bits 0-6 of a cell); bit 7 marks a reachable centre.
SCORE_MAX = 127
CENTRE_BIT = 0x80


class ReachMapError(ReachError):
    """A map file is missing, truncated, corrupt or of another format version."""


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
        raise PoseError(f"positions {pos.shape} and quaternions {quat.shape} hold different "
                        f"numbers of poses")
    batch = pos.shape[:-1]
    return (np.ascontiguousarray(pos.reshape(-1, 3)), np.ascontiguousarray(quat.reshape(-1, 4)),
            batch)


def _configs(q, dof: int) -> tuple[np.ndarray, tuple]:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 1 or q.shape[-1] != dof:
        raise PoseError(f"configurations must have shape (..., {dof}), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise PoseError("configurations hold NaN or infinity")
    return np.ascontiguousarray(q.reshape(-1, dof)), q.shape[:-1]


class _Progress:
    """A tqdm bar per phase for the core's progress callbacks (or nothing)."""

    def __init__(self, enabled: bool, unit: str = "it"):
        self.enabled = enabled
        self.unit = unit
        self.bar = None
        self.phase = None

    def __call__(self, phase: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        from tqdm.auto import tqdm

        if phase != self.phase:
            self.close()
            self.phase = phase
            self.bar = tqdm(total=total, desc=phase, unit=self.unit, file=sys.stderr,
                            dynamic_ncols=True, leave=False)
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


def model_path(robot: str, task: str, *, gripper: str | None = None,
               cache_dir: str | None = None, refresh: bool = False) -> str:
    """The composed MJCF file of ``robot`` in the arena of ``task`` (docs/reach.md).

    Composed once from robosuite (keypose.reach_mjcf) and cached under ``cache_dir`` (default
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
    path = os.path.join(folder, f"{robot}_{task}_{grip}_robosuite{rs_version}"
                                f"_v{COMPOSER_VERSION}.xml")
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
    def from_robot(cls, robot: str, task: str, *, gripper: str | None = None,
                   cache_dir: str | None = None) -> "RobotModel":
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

    def ik(self, pos, quat, *, seeds=None, restarts: int = 8, seed: int = 0,
           max_iterations: int = 100, position_tolerance: float = 1e-3,
           orientation_tolerance: float = 0.01,
           check_collision: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Multi-start damped-least-squares IK to site poses: (success (...), q (..., dof)).
        Tolerances in metres and radians; ``seeds`` (..., dof) are tried before the random
        restarts."""
        p, w, batch = _poses(pos, quat)
        seed_array = None
        if seeds is not None:
            seed_array, _ = _configs(seeds, self.dof)
        with _translate(PoseError):
            ok, q = self._core.ik(p, w, seed_array, int(restarts), int(seed), int(max_iterations),
                                  float(position_tolerance), float(orientation_tolerance),
                                  bool(check_collision))
        return ok.view(bool).reshape(batch), q.reshape(batch + (self.dof,))

    def ground_truth(self, pos, quat, *, restarts: int = 64, seed: int = 0,
                     max_iterations: int = 100, position_tolerance: float = 1e-3,
                     orientation_tolerance: float = 0.01,
                     progress: bool = False) -> np.ndarray:
        """Careful reachability of each pose: collision-free IK within joint limits from
        ``restarts`` random starts (parallel). The reference that maps are measured against."""
        p, w, batch = _poses(pos, quat)
        bar = _Progress(progress, unit="pose")
        try:
            with _translate(PoseError):
                out = self._core.ground_truth(p, w, int(restarts), int(seed),
                                              int(max_iterations), float(position_tolerance),
                                              float(orientation_tolerance), bar)
        finally:
            bar.close()
        return out.view(bool).reshape(batch)


def robot_model(robot: str, task: str, *, gripper: str | None = None,
                cache_dir: str | None = None) -> RobotModel:
    """Shorthand for :meth:`RobotModel.from_robot`."""
    return RobotModel.from_robot(robot, task, gripper=gripper, cache_dir=cache_dir)


# --------------------------------------------------------------------------------------------
# Maps


class ReachMap:
    """A reachability map (load with :func:`load`, make with :func:`build`)."""

    def __init__(self, core, path: str | None = None, phases: list | None = None,
                 model: RobotModel | None = None):
        self._core = core
        self.path = path
        #: What each build phase did (name, work, reached, seconds); empty for loaded maps.
        self.phases = list(phases or [])
        self._model = model

    @property
    def model(self) -> RobotModel:
        """The arm the exact rule solves IK for: the model the map was built from, or for a
        loaded map the composed model of its robot, task and gripper (set it for a map built
        from another MJCF)."""
        if self._model is None:
            try:
                self._model = RobotModel.from_robot(self.robot, self.task, gripper=self.gripper)
            except ReachError as e:
                raise ReachModelError(f"the exact rule needs this map's robot model: {e}; pass "
                                      "rule='any' or set map.model = RobotModel(...)") from e
        return self._model

    @model.setter
    def model(self, model: RobotModel) -> None:
        self._model = model

    @classmethod
    def load(cls, path) -> "ReachMap":
        path = os.fspath(path)
        with _translate(ReachMapError):
            return cls(_core.ReachMapCore.load(path), path)

    def save(self, path) -> None:
        """Writes the map atomically (temporary file, then rename; keypose.outputs)."""
        from .outputs import atomic_output

        path = os.fspath(path)
        with atomic_output(path) as temporary, _translate(ReachMapError):
            self._core.save(os.fspath(temporary))
        self.path = path

    # Header -----------------------------------------------------------------------------
    @property
    def header(self) -> dict:
        return dict(self._core.header)

    robot = property(lambda self: self._core.header["robot"])
    gripper = property(lambda self: self._core.header["gripper"])
    task = property(lambda self: self._core.header["task"])
    resolution = property(lambda self: float(self._core.header["resolution"]))
    orientation_n = property(lambda self: int(self._core.header["orientation_n"]))
    bins = property(lambda self: int(self._core.header["orientation_bins"]))

    @property
    def dims(self) -> tuple[int, int, int]:
        return tuple(int(v) for v in self._core.header["dims"])

    @property
    def origin(self) -> np.ndarray:
        return np.asarray(self._core.header["origin"], dtype=float)

    @property
    def bounds(self) -> np.ndarray:
        """The grid's box, shape (2, 3) [lo; hi], metres."""
        lo = self.origin
        return np.stack([lo, lo + self.resolution * np.asarray(self.dims)])

    @property
    def base_pose(self) -> np.ndarray:
        """Robot base position (m) and xyzw quaternion, world frame."""
        return np.asarray(self._core.header["base_pose"], dtype=float)

    @property
    def cells(self) -> np.ndarray:
        """Cell values, a read-only view of shape (nx, ny, nz, bins): bits 0-6 the score
        (0 unreachable, else 1..127), bit 7 set when the cell's centre is reachable."""
        return self._core.cells.reshape(self.dims + (self.bins,))

    # Queries ----------------------------------------------------------------------------
    def query(self, pos, quat, *, rule: str = "exact", interpolate: bool = False,
              threshold: float = 0.5, min_score: float | None = None, threads: int = 1,
              seeds: int = EXACT_DEFAULTS["seeds"],
              max_iterations: int = EXACT_DEFAULTS["max_iterations"],
              stall_ratio: float = EXACT_DEFAULTS["stall_ratio"],
              colliding_seeds: int = EXACT_DEFAULTS["colliding_seeds"]) -> tuple[np.ndarray, np.ndarray]:
        """Reachability of site poses: ``(reachable, score)`` of the batch shape of
        ``pos`` (..., 3) and ``quat`` (..., 4, xyzw, any non-zero norm).

        ``rule="exact"`` (default): reachable when damped-least-squares IK from the stored
        configurations of the pose's cell and of its reached neighbours (up to ``seeds``,
        ``max_iterations`` each, each stopping early once its error stalls by less than
        ``stall_ratio``; the pose is given up after ``colliding_seeds`` seeds that reach it in
        collision, 0: never) puts the site exactly there (1 mm, 0.01 rad), collision-free, on
        :attr:`model` (docs/reach.md, "Exact queries"; ``threads`` OpenMP threads).

        One lookup, the pose's cell decides: ``rule="any"`` (optimistic: reachable when some
        pose in the cell is, the map's definition); ``rule="centre"``: when the cell's centre
        pose is. ``score`` is the cell's score in [0, 1] (the share of its neighbours that are
        reachable; 0 unreachable or outside the map) and ``min_score`` optionally demands a
        higher one (lookups only).

        ``interpolate=True``: the centre bits of the 64 cells around the pose are interpolated
        (6-D multilinear) and compared with ``threshold``; ``score`` is then the interpolated
        value. The most accurate on random poses, about 6x slower (docs/reach.md).

        NaN, infinity or a zero quaternion raise :class:`PoseError`.
        """
        p, w, batch = _poses(pos, quat)
        n = p.shape[0]
        reachable = np.empty(n, dtype=np.uint8)
        score = np.empty(n, dtype=np.float32)
        if rule not in CELL_RULES:
            raise PoseError(f"rule must be one of {', '.join(CELL_RULES)}, got {rule!r}")
        if interpolate and (rule != "exact" or min_score is not None):
            raise PoseError("rule and min_score choose the lookup's cell test; interpolate=True "
                            "uses the interpolated centre bits and threshold instead")
        if rule == "exact" and not interpolate:
            if min_score is not None:
                raise PoseError("min_score belongs to the lookup rules ('any', 'centre')")
            model = self.model
            with _translate(PoseError):
                self._core.query_exact(model._core, p, w, reachable, score, int(seeds),
                                       int(max_iterations), float(stall_ratio), int(colliding_seeds),
                                       int(threads))
            return reachable.view(bool).reshape(batch), score.reshape(batch)
        min_value = 1
        if min_score is not None:
            if not 0.0 <= float(min_score) <= 1.0:
                raise PoseError(f"min_score must be in [0, 1], got {min_score}")
            min_value = max(1, int(np.ceil(float(min_score) * SCORE_MAX - 1e-9)))
        with _translate(PoseError):
            self._core.query(p, w, reachable, score, min_value, "any" if interpolate else rule,
                             bool(interpolate), float(threshold))
        return reachable.view(bool).reshape(batch), score.reshape(batch)

    def reachable(self, pos, quat, **options) -> np.ndarray:
        """Only the flags of :meth:`query`."""
        return self.query(pos, quat, **options)[0]

    def cell_of(self, pos, quat) -> np.ndarray:
        """Flat cell index of each pose (-1 outside the grid)."""
        p, w, batch = _poses(pos, quat)
        with _translate(PoseError):
            return self._core.cell_of(p, w).reshape(batch)

    def cell_centres(self, cells) -> tuple[np.ndarray, np.ndarray]:
        """Centre position (m) and xyzw quaternion of flat cell indices."""
        with _translate(PoseError):
            return self._core.cell_centres(np.asarray(cells, dtype=np.int64).ravel())

    # Statistics -------------------------------------------------------------------------
    def voxel_coverage(self, bins=None) -> np.ndarray:
        """Share of orientation bins reachable per voxel, shape (nx, ny, nz); ``bins``
        restricts it to a subset of bins (indices)."""
        cells = self.cells
        if bins is not None:
            cells = cells[..., np.asarray(bins, dtype=np.int64)]
        if cells.shape[-1] == 0:
            return np.zeros(cells.shape[:-1])
        return ((cells & SCORE_MAX) > 0).mean(axis=-1)

    def info(self) -> dict:
        """Header plus coverage statistics."""
        cells = self._core.cells
        reachable = (cells & SCORE_MAX) > 0
        centre = (cells & CENTRE_BIT) > 0
        coverage = self.voxel_coverage()
        h = self.header
        out = dict(h)
        out.update({
            "cells": int(cells.size),
            "voxels": int(np.prod(self.dims)),
            "reachable_cells": int(reachable.sum()),
            "reachable_share": float(reachable.mean()) if cells.size else 0.0,
            "centre_reachable_cells": int(centre.sum()),
            "centre_reachable_share": float(centre.mean()) if cells.size else 0.0,
            "voxels_with_any_reachable": int((coverage > 0).sum()),
            "voxel_coverage_mean": float(coverage.mean()),
            "voxel_coverage_by_layer": [float(v) for v in coverage.mean(axis=(0, 1))],
            "mean_score_of_reachable": float((cells[reachable] & SCORE_MAX).mean() / SCORE_MAX)
            if reachable.any() else 0.0,
            "bounds": self.bounds.tolist(),
            "topdown_coverage": float(self.voxel_coverage(topdown_bins(self.orientation_n))
                                      .mean()),
        })
        try:
            out["notes"] = json.loads(h.get("notes") or "{}")
        except json.JSONDecodeError:
            pass
        return out

    def __repr__(self) -> str:
        return (f"ReachMap(robot={self.robot!r}, task={self.task!r}, gripper={self.gripper!r}, "
                f"dims={self.dims}, resolution={self.resolution}, bins={self.bins})")


def load(path) -> ReachMap:
    """Reads a map file; a missing, truncated or corrupt file or another version raises
    :class:`ReachMapError`."""
    return ReachMap.load(path)


def orientation_bins(quat, *, n: int = 8) -> np.ndarray:
    """Orientation bin of xyzw quaternions (..., 4) in the grid with n steps per axis."""
    quat = np.asarray(quat, dtype=np.float64)
    if quat.ndim < 1 or quat.shape[-1] != 4:
        raise PoseError(f"quaternions must have shape (..., 4), got {quat.shape}")
    if not np.all(np.isfinite(quat)):
        raise PoseError("quaternions hold NaN or infinity")
    with _translate(PoseError):
        return _core.reach_orientation_bins(int(n), np.ascontiguousarray(
            quat.reshape(-1, 4))).reshape(quat.shape[:-1])


def orientation_grid(n: int = 8) -> dict:
    """The grid's bin centres (4 n^3, 4) xyzw, bin radii (rad) and neighbour lists."""
    with _translate(ReachError):
        return dict(_core.reach_orientation_grid(int(n)))


def topdown_bins(n: int = 8, *, max_tilt_deg: float = 30.0) -> np.ndarray:
    """Bins whose centre points the site's z axis (the Panda gripper's approach) within
    ``max_tilt_deg`` of straight down."""
    centres = orientation_grid(n)["centres"]
    x, y, z, w = centres.T
    approach_z = 1 - 2 * (x * x + y * y)  # R[2, 2]: world z of the site's z axis
    return np.flatnonzero(approach_z <= -np.cos(np.radians(max_tilt_deg)))


# --------------------------------------------------------------------------------------------
# Building

#: Default build parameters (docs/reach.md, "Building"; chosen to fit 120 s on 2 cores): the C++
#: core's (reach.hpp, BuildOptions), read from the binding.
BUILD_DEFAULTS = _core.ReachMapCore.build_defaults()


def build(robot: str | None = None, task: str | None = None, *, model: RobotModel | None = None,
          gripper: str | None = None, resolution: float = BUILD_DEFAULTS["resolution"],
          orientation_steps: int = BUILD_DEFAULTS["orientation_steps"],
          samples: int = BUILD_DEFAULTS["samples"], ik_rounds: int = BUILD_DEFAULTS["ik_rounds"],
          ik_seeds: int = BUILD_DEFAULTS["ik_seeds"],
          ik_iterations: int = BUILD_DEFAULTS["ik_iterations"], bounds=None, threads: int = 0,
          seed: int = 0, progress: bool = True, output=None,
          cache_dir: str | None = None, any_point: bool = True) -> ReachMap:
    """Builds the map of ``robot`` in the arena of ``task`` (or of ``model``, any
    :class:`RobotModel`) and writes it to ``output`` when given.

    ``bounds`` (2, 3) or 6 numbers [lo xyz, hi xyz] in metres default to the model's recorded
    workspace (the arena's table top up to 0.5 m above it). Deterministic for ``seed``,
    whatever ``threads`` (0: all cores).
    """
    if model is None:
        if robot is None or task is None:
            raise ReachModelError("build needs a robot and a task, or a model")
        model = RobotModel.from_robot(robot, task, gripper=gripper, cache_dir=cache_dir)
    if bounds is None:
        bounds = model.bounds
        if bounds is None:
            raise ReachModelError(f"{model.path} records no workspace bounds; pass bounds=")
    bounds = np.asarray(bounds, dtype=float).reshape(-1)
    if bounds.shape != (6,) or not np.all(np.isfinite(bounds)) or np.any(bounds[3:] <= bounds[:3]):
        raise ReachError(f"bounds must be 6 finite numbers lo xyz, hi xyz with lo < hi, got "
                         f"{bounds.tolist()}")
    if not (np.isfinite(resolution) and resolution > 0):
        raise ReachError(f"resolution must be a positive number of metres, got {resolution}")
    for name, value in (("samples", samples), ("ik_rounds", ik_rounds), ("ik_seeds", ik_seeds)):
        if int(value) < 0:
            raise ReachError(f"{name} must be >= 0, got {value}")
    if int(ik_iterations) < 1:
        raise ReachError(f"ik_iterations must be >= 1, got {ik_iterations}")
    if not 1 <= int(orientation_steps) <= 32:
        raise ReachError(f"orientation_steps must be in [1, 32], got {orientation_steps}")
    notes = json.dumps({"keypose": __version__, "model": os.path.basename(model.path),
                        "ik_seeds": int(ik_seeds), "ik_iterations": int(ik_iterations),
                        "cell_rule": "any point" if any_point else "centre"},
                       sort_keys=True)
    options = dict(resolution=float(resolution), bounds=[float(v) for v in bounds],
                   orientation_n=int(orientation_steps), fk_samples=int(samples),
                   ik_rounds=int(ik_rounds), ik_seeds=int(ik_seeds),
                   ik_iterations=int(ik_iterations), threads=int(threads), seed=int(seed),
                   any_point=bool(any_point), notes=notes)
    bar = _Progress(progress)
    try:
        with _translate(ReachError):
            core, phases = _core.reach_build(model._core, options, bar)
    finally:
        bar.close()
    result = ReachMap(core, phases=phases, model=model)
    if output is not None:
        result.save(output)
    return result


# --------------------------------------------------------------------------------------------
# Evaluation

ORIENTATION_SETS = ("uniform", "topdown")


def sample_poses(bounds, n: int, *, seed: int = 0,
                 orientations: str = "uniform") -> tuple[np.ndarray, np.ndarray]:
    """``n`` random site poses: positions uniform in ``bounds`` (2, 3); orientations uniform
    on SO(3) (``"uniform"``) or with the site's z axis within 60 degrees of straight down and
    any yaw (``"topdown"``, the grasps of Can and Square)."""
    rng = np.random.default_rng(seed)
    b = np.asarray(bounds, dtype=float).reshape(2, 3)
    pos = rng.uniform(b[0], b[1], size=(n, 3))
    if orientations == "uniform":
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    elif orientations == "topdown":
        # Approach direction uniform on the spherical cap around -z, then a uniform yaw about
        # the approach axis.
        cos_tilt = rng.uniform(np.cos(np.radians(60.0)), 1.0, size=n)
        azimuth = rng.uniform(-np.pi, np.pi, size=n)
        yaw = rng.uniform(-np.pi, np.pi, size=n)
        sin_tilt = np.sqrt(1 - cos_tilt ** 2)
        z_axis = np.stack([sin_tilt * np.cos(azimuth), sin_tilt * np.sin(azimuth), -cos_tilt], 1)
        helper = np.where(np.abs(z_axis[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        x0 = np.cross(helper, z_axis)
        x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
        y0 = np.cross(z_axis, x0)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        x_axis, y_axis = c * x0 + s * y0, -s * x0 + c * y0
        q = _matrix_to_quat_xyzw(np.stack([x_axis, y_axis, z_axis], axis=2))
    else:
        raise ReachError(f"orientations must be one of {', '.join(ORIENTATION_SETS)}, got "
                         f"{orientations!r}")
    return pos, q


def _matrix_to_quat_xyzw(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) to xyzw quaternions (w >= 0)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(r).as_quat()  # scipy: xyzw
    q[q[:, 3] < 0] *= -1
    return q


def confusion(truth: np.ndarray, predicted: np.ndarray) -> dict:
    """Accuracy, precision, recall, false-positive rate and the reachable share."""
    truth = np.asarray(truth, dtype=bool).ravel()
    predicted = np.asarray(predicted, dtype=bool).ravel()
    tp = int(np.sum(truth & predicted))
    fp = int(np.sum(~truth & predicted))
    tn = int(np.sum(~truth & ~predicted))
    fn = int(np.sum(truth & ~predicted))
    n = max(1, truth.size)
    return {
        "poses": int(truth.size), "tp": tp, "fp": fp, "tn": tn, "fn": fn,
        "accuracy": (tp + tn) / n,
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": tp / (tp + fn) if tp + fn else float("nan"),
        "false_positive_rate": fp / (fp + tn) if fp + tn else float("nan"),
        "reachable_share": (tp + fn) / n,
    }


def evaluate(reach_map: ReachMap, model: RobotModel | None = None, *, poses: int = 20000,
             seed: int = 0, orientations: str = "uniform", restarts: int = 64,
             progress: bool = True) -> dict:
    """Measures a map against the careful IK of :meth:`RobotModel.ground_truth` on ``poses``
    random poses in the map's box (:func:`sample_poses`), for each of :data:`QUERY_MODES`.
    ``model`` defaults to the composed model of the map's robot and task."""
    pos, quat = sample_poses(reach_map.bounds, poses, seed=seed, orientations=orientations)
    report = evaluate_poses(reach_map, pos, quat, model, restarts=restarts, seed=seed + 1,
                            progress=progress)
    report.update({"poses_from": orientations, "seed": seed})
    return report


def evaluate_poses(reach_map: ReachMap, pos, quat, model: RobotModel | None = None, *,
                   restarts: int = 64, seed: int = 1, progress: bool = True) -> dict:
    """:func:`confusion` of each of :data:`QUERY_MODES` against the careful IK on the given
    site poses (n, 3), (n, 4 xyzw), with each rule's wall time per pose (one thread; for speed
    comparisons use benchmarks/bench_reach.py, which measures CPU time side by side)."""
    if model is None:
        model = reach_map.model
    start = time.perf_counter()
    truth = model.ground_truth(pos, quat, restarts=restarts, seed=seed, progress=progress)
    truth_seconds = time.perf_counter() - start
    report = {"robot": reach_map.robot, "task": reach_map.task, "gripper": reach_map.gripper,
              "restarts": restarts, "ground_truth_seconds": truth_seconds}
    previous, reach_map.model = reach_map._model, model
    try:
        for name, options in QUERY_MODES.items():
            start = time.perf_counter()
            predicted, _ = reach_map.query(pos, quat, **options)
            report[name] = confusion(truth, predicted)
            report[name]["seconds_per_pose"] = (time.perf_counter() - start) / max(1, len(truth))
    finally:
        reach_map._model = previous
    return report


def evaluation_text(name: str, report: dict) -> str:
    """An :func:`evaluate_poses` report as text: the pose set, the ground truth, and a line per
    rule of :data:`QUERY_MODES`."""
    lines = [f"{report['robot']} / {report['task']}, {name}: {report['exact']['poses']} poses, ground "
             f"truth from {report['restarts']}-restart IK in {report['ground_truth_seconds']:.1f} s; "
             f"reachable share {100 * report['exact']['reachable_share']:.1f} %"]
    for rule in QUERY_MODES:
        c = report[rule]
        lines.append(f"  {rule:<13} accuracy {100 * c['accuracy']:6.2f} %  false positives "
                     f"{c['fp']:5d}  false negatives {c['fn']:5d}  false-positive rate "
                     f"{100 * c['false_positive_rate']:6.2f} %  recall {100 * c['recall']:6.2f} %")
    return "\n".join(lines)


def event_poses(demos) -> tuple[np.ndarray, np.ndarray]:
    """Site poses (robot0_eef_pos, robot0_eef_quat_site) at the ground-truth event frames
    (the ``gt_*`` attributes that scripted demos record) of every demo of a robomimic file."""
    from .robomimic import RobomimicDataset

    pos, quat = [], []
    with RobomimicDataset(demos) as ds:
        for name in ds.demo_names:
            p = ds.read_key(name, "obs/robot0_eef_pos", 3)
            q = ds.read_key(name, "obs/robot0_eef_quat_site", 4)
            frames = sorted({int(t) for k, v in ds.attrs(name).items() if k.startswith("gt_")
                             for t in np.atleast_1d(v) if 0 <= int(t) < len(p)})
            pos.append(p[frames])
            quat.append(q[frames])
    if not pos or not sum(len(p) for p in pos):
        raise ReachError(f"{demos}: no ground-truth event frames (gt_* attributes of scripted "
                         "demos)")
    return np.concatenate(pos), np.concatenate(quat)


def perturb_poses(pos, quat, copies: int, *, seed: int = 0, shift: float = 0.03,
                  yaw_deg: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """``copies`` perturbations of each pose: positions moved uniformly within +-``shift``
    metres per axis, orientations turned uniformly within +-``yaw_deg`` about the world z
    axis (for a top-down gripper, a turn about its approach): a proxy for the candidate
    keyposes that a predictor proposes around a real one."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    pos = np.repeat(np.asarray(pos, float), copies, axis=0)
    quat = np.repeat(np.asarray(quat, float), copies, axis=0)
    pos = pos + rng.uniform(-shift, shift, size=pos.shape)
    yaw = Rotation.from_euler("z", rng.uniform(-yaw_deg, yaw_deg, size=(len(quat), 1)), degrees=True)
    quat = (yaw * Rotation.from_quat(quat)).as_quat()  # scipy: xyzw
    return pos, quat


#: The query modes that evaluate() measures, by report key.
QUERY_MODES = {"exact": {"rule": "exact"}, "any": {"rule": "any"}, "centre": {"rule": "centre"},
               "interpolated": {"interpolate": True}}


# --------------------------------------------------------------------------------------------
# Plotting


def plot(reach_map: ReachMap, *, z: float | None = None, kind: str = "coverage", output=None,
         ax=None):
    """Draws one horizontal slice of the map over the table: per voxel, the share of
    orientation bins that are reachable (``kind="coverage"``) or of the top-down bins
    (``"topdown"``, site z axis within 30 degrees of down). ``z`` (m) picks the layer (default:
    the second above the table). Saves to ``output`` when given; returns the figure."""
    import matplotlib

    if ax is None and output is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if kind == "coverage":
        coverage = reach_map.voxel_coverage()
        label = "share of orientation bins reachable"
    elif kind == "topdown":
        coverage = reach_map.voxel_coverage(topdown_bins(reach_map.orientation_n))
        label = "share of top-down bins (tilt <= 30 deg) reachable"
    else:
        raise ReachError(f"kind must be 'coverage' or 'topdown', got {kind!r}")
    lo, hi = reach_map.bounds
    res = reach_map.resolution
    if z is None:
        layer = min(1, reach_map.dims[2] - 1)
    else:
        layer = int(np.floor((float(z) - lo[2]) / res))
        if not 0 <= layer < reach_map.dims[2]:
            raise ReachError(f"z = {z} m is outside the map ({lo[2]:.3f} to {hi[2]:.3f} m)")
    z_lo = lo[2] + layer * res
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 5.2))
    else:
        fig = ax.figure
    image = ax.imshow(coverage[:, :, layer].T, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]),
                      vmin=0, vmax=1, cmap="viridis", interpolation="nearest")
    fig.colorbar(image, ax=ax, label=label)
    ax.add_patch(plt.Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False,
                               edgecolor="white", linewidth=1.5, linestyle="--"))
    base = reach_map.base_pose
    ax.plot([base[0]], [base[1]], marker="^", color="red", markersize=10, linestyle="none",
            label="robot base")
    ax.set_xlim(min(lo[0], base[0]) - 0.05, hi[0] + 0.05)
    ax.set_ylim(lo[1] - 0.05, hi[1] + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{reach_map.robot} / {reach_map.task}: z = {z_lo:.2f} to {z_lo + res:.2f} m")
    ax.legend(loc="upper right", fontsize="small")
    if output is not None:
        import io

        from .outputs import write_bytes

        buffer = io.BytesIO()
        fig.savefig(buffer, format=os.path.splitext(os.fspath(output))[1][1:] or "png", dpi=120,
                    bbox_inches="tight")
        write_bytes(output, buffer.getvalue())
    return fig
