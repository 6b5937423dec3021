"""The filter of propose-filter-generate (docs/transfer.md): candidates clustered into at most
three orientation modes, each candidate's reachability looked up in the target robot's map,
and per state the most confident reachable member of the best mode chosen, or the most
confident candidate overall when none is reachable (a fallback). The procedure is defined in
``cpp/include/keypose/select.hpp``; the work is C++ (batched, OpenMP)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .frames import keyposes_to_site_poses

ANGLE_THRESHOLD_DEG = 20.0
DISTANCE_THRESHOLD_M = 0.05
MAX_MODES = 3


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


def select_candidates(keyposes, confidence, reachable, *, max_modes: int = MAX_MODES,
                      angle_threshold_deg: float = ANGLE_THRESHOLD_DEG,
                      distance_threshold: float = DISTANCE_THRESHOLD_M, threads: int = 0) -> FilterResult:
    """Clustering and choice given each candidate's reachability: keyposes (B, N, 11) or
    (N, 11), confidence (B, N), reachable (B, N) bool."""
    from .. import _core

    k = np.asarray(keyposes, np.float64)
    single = k.ndim == 2
    if single:
        k, confidence, reachable = k[None], np.asarray(confidence)[None], np.asarray(reachable)[None]
    if k.ndim != 3 or k.shape[-1] != 11:
        raise ValueError(f"keyposes must have shape (B, N, 11) or (N, 11), got {np.shape(keyposes)}")
    r = np.asarray(reachable, bool)
    out = _core.filter_candidates(np.ascontiguousarray(k[..., :3]), np.ascontiguousarray(k[..., 3:9]),
                                  np.asarray(confidence, np.float64), r.astype(np.uint8), int(max_modes),
                                  math.radians(angle_threshold_deg), float(distance_threshold), int(threads))
    return FilterResult(out["chosen"], out["fallback"], out["mode"], out["n_modes"], out["score"], r)


def filter_candidates(keyposes, confidence, reach_map, *, gripper: str = "PandaGripper", rule: str = "any",
                      interpolate: bool = False, **options) -> FilterResult:
    """The whole filter: keyposes (B, N, 11) in the hand frame (as labelled and predicted) are
    converted to grip-site poses, looked up in ``reach_map`` (a :class:`keypose.reach.ReachMap`
    of the target robot; ``rule`` / ``interpolate`` as in its ``query``), then clustered and
    chosen by :func:`select_candidates`."""
    pos, quat = keyposes_to_site_poses(keyposes, gripper)
    reachable, _ = reach_map.query(pos, quat, rule=rule, interpolate=interpolate)
    return select_candidates(keyposes, confidence, reachable.astype(bool), **options)
