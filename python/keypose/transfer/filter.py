"""The filter of propose-filter-generate (docs/transfer.md): candidates clustered into at most
three orientation modes, each candidate's reachability looked up in the target robot's map,
and per state the most confident reachable member of the best mode chosen, or the most
confident candidate overall when none is reachable (a fallback). The procedure is defined in
``cpp/include/keypose/select.hpp``; the work is C++ (batched, OpenMP)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import _core
from ..geometry import keyposes_to_site_poses
from ..layout import KEYPOSE_DIM, POS, R6D

#: The filter's defaults, from the core (keypose::select::FilterOptions): at most 3 modes, a new
#: mode beyond 20 degrees or 5 cm.
MAX_MODES = int(_core.FILTER_DEFAULTS["max_modes"])
ANGLE_THRESHOLD_DEG = math.degrees(_core.FILTER_DEFAULTS["angle_threshold"])
DISTANCE_THRESHOLD_M = float(_core.FILTER_DEFAULTS["distance_threshold"])


@dataclass
class FilterResult:
    """Per state: ``chosen`` (B,) candidate index, ``fallback`` (B,) bool, ``n_modes`` (B,);
    per candidate: ``mode`` (B, N), ``reachable`` (B, N) bool; ``score`` (B, 3) per mode."""

    chosen: np.ndarray
    fallback: np.ndarray
    mode: np.ndarray
    n_modes: np.ndarray
    score: np.ndarray
    reachable: np.ndarray

    def keyposes(self, candidates: np.ndarray) -> np.ndarray:
        """(B, 11) the chosen keyposes of candidates (B, N, 11)."""
        return np.asarray(candidates)[np.arange(len(self.chosen)), self.chosen]

    @property
    def acceptance(self) -> float:
        """Share of candidates the map calls reachable."""
        return float(self.reachable.mean())

    @property
    def fallback_rate(self) -> float:
        return float(self.fallback.mean())


def select_candidates(
    keyposes,
    confidence,
    reachable,
    *,
    max_modes: int = MAX_MODES,
    angle_threshold_deg: float = ANGLE_THRESHOLD_DEG,
    distance_threshold: float = DISTANCE_THRESHOLD_M,
    threads: int = 0,
) -> FilterResult:
    """Clustering and choice given each candidate's reachability: keyposes (B, N, 11) or
    (N, 11), confidence (B, N), reachable (B, N) bool."""

    k = np.asarray(keyposes, np.float64)
    single = k.ndim == 2
    if single:
        k, confidence, reachable = k[None], np.asarray(confidence)[None], np.asarray(reachable)[None]
    if k.ndim != 3 or k.shape[-1] != KEYPOSE_DIM:
        raise ValueError(f"keyposes must have shape (B, N, 11) or (N, 11), got {np.shape(keyposes)}")
    r = np.asarray(reachable, bool)
    out = _core.filter_candidates(
        np.ascontiguousarray(k[..., POS]),
        np.ascontiguousarray(k[..., R6D]),
        np.asarray(confidence, np.float64),
        r.astype(np.uint8),
        int(max_modes),
        math.radians(angle_threshold_deg),
        float(distance_threshold),
        int(threads),
    )
    return FilterResult(out["chosen"], out["fallback"], out["mode"], out["n_modes"], out["score"], r)


def filter_candidates(
    keyposes,
    confidence,
    reach_map,
    *,
    gripper: str = "PandaGripper",
    rule: str = "exact",
    interpolate: bool = False,
    **options,
) -> FilterResult:
    """The whole filter: keyposes (B, N, 11) in the hand frame (as labelled and predicted) are
    converted to grip-site poses, looked up in ``reach_map`` (a :class:`keypose.reach.ReachMap`
    of the target robot; ``rule`` / ``interpolate`` as in its ``query``), then clustered and
    chosen by :func:`select_candidates`."""
    pos, quat = keyposes_to_site_poses(keyposes, gripper)
    reachable, _ = reach_map.query(pos, quat, rule=rule, interpolate=interpolate)
    return select_candidates(keyposes, confidence, reachable.astype(bool), **options)


def projection_offsets(max_tilt_deg: float = 40.0, max_shift: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The trial offsets of :func:`project_to_reachable`: rotations (M, 3, 3) applied on the
    world side (tilts of 10 .. max_tilt degrees about 8 horizontal axes, yaw turns of 15 and 30
    degrees, and their combinations with no turn) and position shifts (M, 3) of 0, 2.5 and 5 cm
    along the world axes; the identity comes first."""
    from scipy.spatial.transform import Rotation

    rotations = [np.eye(3)]
    for tilt in np.arange(10.0, max_tilt_deg + 1e-9, 10.0):
        for a in np.radians(np.arange(0, 360, 45)):
            axis = np.array([np.cos(a), np.sin(a), 0.0])
            rotations.append(Rotation.from_rotvec(axis * np.radians(tilt)).as_matrix())
    for yaw in (15.0, -15.0, 30.0, -30.0):
        rotations.append(Rotation.from_euler("z", yaw, degrees=True).as_matrix())
    shifts = [np.zeros(3)]
    for d in (max_shift / 2, max_shift):
        for axis in np.eye(3):
            shifts += [d * axis, -d * axis]
    rot = np.asarray(rotations)
    sh = np.asarray(shifts)
    # Every rotation with every shift.
    return np.repeat(rot, len(sh), axis=0), np.tile(sh, (len(rot), 1))


def project_to_reachable(
    keypose: np.ndarray, reach_map, *, gripper: str = "PandaGripper", rule: str = "exact"
) -> tuple[np.ndarray, bool]:
    """The reachable pose nearest a keypose (11-D, hand frame) among tilted, turned and shifted
    versions of it (:func:`projection_offsets`), by the filter's pose distance |dp| / 5 cm +
    angle / 20 degrees; returns (keypose, found). The gripper opening is kept. When no trial pose
    is reachable the keypose comes back unchanged with found False."""
    from ..geometry import hand_to_site_rotation, r6d_to_matrix, r6d_to_quat

    k = np.asarray(keypose, np.float64)
    offset = hand_to_site_rotation(gripper)
    r_site = r6d_to_matrix(k[R6D]) @ offset
    rot, shift = projection_offsets()
    trial_r = rot @ r_site
    trial_p = k[POS] + shift
    reachable, _ = reach_map.query(
        trial_p, r6d_to_quat(np.concatenate([trial_r[:, :, 0], trial_r[:, :, 1]], axis=1)), rule=rule
    )
    if not reachable.any():
        return k.copy(), False
    angles = np.arccos(np.clip((np.trace(rot, axis1=1, axis2=2) - 1) / 2, -1, 1))
    cost = np.linalg.norm(shift, axis=1) / DISTANCE_THRESHOLD_M + angles / math.radians(ANGLE_THRESHOLD_DEG)
    cost[~reachable.astype(bool)] = np.inf
    best = int(np.argmin(cost))
    r_hand = trial_r[best] @ offset.T
    out = k.copy()
    out[POS] = trial_p[best]
    out[R6D] = np.concatenate([r_hand[:, 0], r_hand[:, 1]])
    return out, True
