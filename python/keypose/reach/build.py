"""Building a map from a robot model (docs/reach.md, section 5)."""

from __future__ import annotations

import json
import os

import numpy as np

from .. import _core
from .._version import __version__
from .map import ReachMap
from .mjcf import ReachError, ReachModelError
from .model import RobotModel, _Progress, _translate

# --------------------------------------------------------------------------------------------
# Building

#: Default build parameters (docs/reach.md, "Building"; chosen to fit 120 s on 2 cores): the C++
#: core's (reach.hpp, BuildOptions), read from the binding.
BUILD_DEFAULTS = _core.ReachMapCore.build_defaults()


def build(
    robot: str | None = None,
    task: str | None = None,
    *,
    model: RobotModel | None = None,
    gripper: str | None = None,
    resolution: float = BUILD_DEFAULTS["resolution"],
    orientation_steps: int = BUILD_DEFAULTS["orientation_steps"],
    samples: int = BUILD_DEFAULTS["samples"],
    ik_rounds: int = BUILD_DEFAULTS["ik_rounds"],
    ik_seeds: int = BUILD_DEFAULTS["ik_seeds"],
    ik_iterations: int = BUILD_DEFAULTS["ik_iterations"],
    bounds=None,
    threads: int = 0,
    seed: int = 0,
    progress: bool = True,
    output=None,
    cache_dir: str | None = None,
    any_point: bool = True,
) -> ReachMap:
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
        raise ReachError(f"bounds must be 6 finite numbers lo xyz, hi xyz with lo < hi, got {bounds.tolist()}")
    if not (np.isfinite(resolution) and resolution > 0):
        raise ReachError(f"resolution must be a positive number of metres, got {resolution}")
    for name, value in (("samples", samples), ("ik_rounds", ik_rounds), ("ik_seeds", ik_seeds)):
        if int(value) < 0:
            raise ReachError(f"{name} must be >= 0, got {value}")
    if int(ik_iterations) < 1:
        raise ReachError(f"ik_iterations must be >= 1, got {ik_iterations}")
    if not 1 <= int(orientation_steps) <= 32:
        raise ReachError(f"orientation_steps must be in [1, 32], got {orientation_steps}")
    notes = json.dumps(
        {
            "keypose": __version__,
            "model": os.path.basename(model.path),
            "ik_seeds": int(ik_seeds),
            "ik_iterations": int(ik_iterations),
            "cell_rule": "any point" if any_point else "centre",
        },
        sort_keys=True,
    )
    options = dict(
        resolution=float(resolution),
        bounds=[float(v) for v in bounds],
        orientation_n=int(orientation_steps),
        fk_samples=int(samples),
        ik_rounds=int(ik_rounds),
        ik_seeds=int(ik_seeds),
        ik_iterations=int(ik_iterations),
        threads=int(threads),
        seed=int(seed),
        any_point=bool(any_point),
        notes=notes,
    )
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
