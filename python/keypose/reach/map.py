"""Reachability maps: the voxel x orientation grid, its file and its queries (docs/reach.md,
sections 3-7)."""

from __future__ import annotations

import json
import os

import numpy as np

from .. import _core
from .mjcf import ReachError, ReachModelError
from .model import EXACT_DEFAULTS, PoseError, RobotModel, _poses, _translate

#: Suffix of map files (any name works).
MAP_SUFFIX = ".kpreach"


#: Rules of :meth:`ReachMap.query`: "exact" (the default) asks IK for poses in reached cells;
#: "any" and "centre" are one lookup each.
CELL_RULES = ("exact", "any", "centre")
#: Largest cell score value (bits 0-6 of a cell); bit 7 marks a reachable centre.
SCORE_MAX = 127
CENTRE_BIT = 0x80


class ReachMapError(ReachError):
    """A map file is missing, truncated, corrupt or of another format version."""


# --------------------------------------------------------------------------------------------
# Maps


class ReachMap:
    """A reachability map (load with :func:`load`, make with :func:`build`)."""

    def __init__(self, core, path: str | None = None, phases: list | None = None, model: RobotModel | None = None):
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
                raise ReachModelError(
                    f"the exact rule needs this map's robot model: {e}; pass "
                    "rule='any' or set map.model = RobotModel(...)"
                ) from e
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
        from ..outputs import atomic_output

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
    def query(
        self,
        pos,
        quat,
        *,
        rule: str = "exact",
        interpolate: bool = False,
        threshold: float = 0.5,
        min_score: float | None = None,
        threads: int = 1,
        seeds: int = EXACT_DEFAULTS["seeds"],
        max_iterations: int = EXACT_DEFAULTS["max_iterations"],
        stall_ratio: float = EXACT_DEFAULTS["stall_ratio"],
        colliding_seeds: int = EXACT_DEFAULTS["colliding_seeds"],
        blocked_check: bool = EXACT_DEFAULTS["blocked_check"],
        reach_check: bool = EXACT_DEFAULTS["reach_check"],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Reachability of site poses: ``(reachable, score)`` of the batch shape of
        ``pos`` (..., 3) and ``quat`` (..., 4, xyzw, any non-zero norm).

        ``rule="exact"`` (default): reachable when damped-least-squares IK from the stored
        configurations of the pose's cell and of its reached neighbours (up to ``seeds``,
        ``max_iterations`` each, each stopping early once its error stalls by less than
        ``stall_ratio``; the pose is given up after ``colliding_seeds`` seeds that reach it in
        collision, 0: never) puts the site exactly there (1 mm, 0.01 rad), collision-free, on
        :attr:`model` (docs/reach.md, "Exact queries"; ``threads`` OpenMP threads). Two
        screens answer "no" without IK: ``blocked_check``, the gripper alone, placed at the
        pose, already penetrates the table or a bin deeper than the tolerances allow;
        ``reach_check``, the wrist would sit beyond the arm's stretch or nearer the shoulder
        than it folds.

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
            raise PoseError(
                "rule and min_score choose the lookup's cell test; interpolate=True "
                "uses the interpolated centre bits and threshold instead"
            )
        if rule == "exact" and not interpolate:
            if min_score is not None:
                raise PoseError("min_score belongs to the lookup rules ('any', 'centre')")
            model = self.model
            with _translate(PoseError):
                self._core.query_exact(
                    model._core,
                    p,
                    w,
                    reachable,
                    score,
                    int(seeds),
                    int(max_iterations),
                    float(stall_ratio),
                    int(colliding_seeds),
                    bool(blocked_check),
                    bool(reach_check),
                    int(threads),
                )
            return reachable.view(bool).reshape(batch), score.reshape(batch)
        min_value = 1
        if min_score is not None:
            if not 0.0 <= float(min_score) <= 1.0:
                raise PoseError(f"min_score must be in [0, 1], got {min_score}")
            min_value = max(1, int(np.ceil(float(min_score) * SCORE_MAX - 1e-9)))
        with _translate(PoseError):
            self._core.query(
                p, w, reachable, score, min_value, "any" if interpolate else rule, bool(interpolate), float(threshold)
            )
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
        out.update(
            {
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
                if reachable.any()
                else 0.0,
                "bounds": self.bounds.tolist(),
                "topdown_coverage": float(self.voxel_coverage(topdown_bins(self.orientation_n)).mean()),
            }
        )
        try:
            out["notes"] = json.loads(h.get("notes") or "{}")
        except json.JSONDecodeError:
            pass
        return out

    def __repr__(self) -> str:
        return (
            f"ReachMap(robot={self.robot!r}, task={self.task!r}, gripper={self.gripper!r}, "
            f"dims={self.dims}, resolution={self.resolution}, bins={self.bins})"
        )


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
        return _core.reach_orientation_bins(int(n), np.ascontiguousarray(quat.reshape(-1, 4))).reshape(quat.shape[:-1])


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
