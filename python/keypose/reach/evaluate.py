"""Accuracy of a map against the ground-truth IK, on random, keypose and perturbed poses
(docs/reach.md, section 8)."""

from __future__ import annotations

import time

import numpy as np

from ..geometry import mat_to_quat
from .map import ReachMap
from .mjcf import ReachError
from .model import RobotModel

# --------------------------------------------------------------------------------------------
# Evaluation

ORIENTATION_SETS = ("uniform", "topdown")


def sample_poses(bounds, n: int, *, seed: int = 0, orientations: str = "uniform") -> tuple[np.ndarray, np.ndarray]:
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
        sin_tilt = np.sqrt(1 - cos_tilt**2)
        z_axis = np.stack([sin_tilt * np.cos(azimuth), sin_tilt * np.sin(azimuth), -cos_tilt], 1)
        helper = np.where(np.abs(z_axis[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        x0 = np.cross(helper, z_axis)
        x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
        y0 = np.cross(z_axis, x0)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        x_axis, y_axis = c * x0 + s * y0, -s * x0 + c * y0
        q = mat_to_quat(np.stack([x_axis, y_axis, z_axis], axis=2), positive_w=True)
    else:
        raise ReachError(f"orientations must be one of {', '.join(ORIENTATION_SETS)}, got {orientations!r}")
    return pos, q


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
        "poses": int(truth.size),
        "tp": tp,
        "fp": fp,
        "tn": tn,
        "fn": fn,
        "accuracy": (tp + tn) / n,
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": tp / (tp + fn) if tp + fn else float("nan"),
        "false_positive_rate": fp / (fp + tn) if fp + tn else float("nan"),
        "reachable_share": (tp + fn) / n,
    }


def evaluate(
    reach_map: ReachMap,
    model: RobotModel | None = None,
    *,
    poses: int = 20000,
    seed: int = 0,
    orientations: str = "uniform",
    restarts: int = 64,
    progress: bool = True,
) -> dict:
    """Measures a map against the careful IK of :meth:`RobotModel.ground_truth` on ``poses``
    random poses in the map's box (:func:`sample_poses`), for each of :data:`QUERY_MODES`.
    ``model`` defaults to the composed model of the map's robot and task."""
    pos, quat = sample_poses(reach_map.bounds, poses, seed=seed, orientations=orientations)
    report = evaluate_poses(reach_map, pos, quat, model, restarts=restarts, seed=seed + 1, progress=progress)
    report.update({"poses_from": orientations, "seed": seed})
    return report


def evaluate_poses(
    reach_map: ReachMap,
    pos,
    quat,
    model: RobotModel | None = None,
    *,
    restarts: int = 64,
    seed: int = 1,
    progress: bool = True,
) -> dict:
    """:func:`confusion` of each of :data:`QUERY_MODES` against the careful IK on the given
    site poses (n, 3), (n, 4 xyzw), with each rule's wall time per pose (one thread; for speed
    comparisons use benchmarks/bench_reach.py, which measures CPU time side by side)."""
    if model is None:
        model = reach_map.model
    start = time.perf_counter()
    truth = model.ground_truth(pos, quat, restarts=restarts, seed=seed, progress=progress)
    truth_seconds = time.perf_counter() - start
    report = {
        "robot": reach_map.robot,
        "task": reach_map.task,
        "gripper": reach_map.gripper,
        "restarts": restarts,
        "ground_truth_seconds": truth_seconds,
    }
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
    lines = [
        f"{report['robot']} / {report['task']}, {name}: {report['exact']['poses']} poses, ground "
        f"truth from {report['restarts']}-restart IK in {report['ground_truth_seconds']:.1f} s; "
        f"reachable share {100 * report['exact']['reachable_share']:.1f} %"
    ]
    for rule in QUERY_MODES:
        c = report[rule]
        lines.append(
            f"  {rule:<13} accuracy {100 * c['accuracy']:6.2f} %  false positives "
            f"{c['fp']:5d}  false negatives {c['fn']:5d}  false-positive rate "
            f"{100 * c['false_positive_rate']:6.2f} %  recall {100 * c['recall']:6.2f} %"
        )
    return "\n".join(lines)


def event_poses(demos) -> tuple[np.ndarray, np.ndarray]:
    """Site poses (robot0_eef_pos, robot0_eef_quat_site) at the ground-truth event frames
    (the ``gt_*`` attributes that scripted demos record) of every demo of a robomimic file."""
    from ..robomimic import RobomimicDataset

    pos, quat = [], []
    with RobomimicDataset(demos) as ds:
        for name in ds.demo_names:
            p = ds.read_key(name, "obs/robot0_eef_pos", 3)
            q = ds.read_key(name, "obs/robot0_eef_quat_site", 4)
            frames = sorted(
                {
                    int(t)
                    for k, v in ds.attrs(name).items()
                    if k.startswith("gt_")
                    for t in np.atleast_1d(v)
                    if 0 <= int(t) < len(p)
                }
            )
            pos.append(p[frames])
            quat.append(q[frames])
    if not pos or not sum(len(p) for p in pos):
        raise ReachError(f"{demos}: no ground-truth event frames (gt_* attributes of scripted demos)")
    return np.concatenate(pos), np.concatenate(quat)


def perturb_poses(
    pos, quat, copies: int, *, seed: int = 0, shift: float = 0.03, yaw_deg: float = 20.0
) -> tuple[np.ndarray, np.ndarray]:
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
QUERY_MODES = {
    "exact": {"rule": "exact"},
    "any": {"rule": "any"},
    "centre": {"rule": "centre"},
    "interpolated": {"interpolate": True},
}
