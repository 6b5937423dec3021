"""The min-max normaliser of observations, actions and keyposes (stored in checkpoints and weight
files; the C++ engine applies the same statistics with ``keypose::MinMax``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _core


@dataclass
class MinMax:
    """Per-dimension min-max normaliser to [-1, 1]; channels with a range below min_range keep
    scale 1 about their centre (the label file's convention). The scale is the C++ core's
    (``keypose::MinMax``, which the engine applies to the same statistics)."""

    low: np.ndarray
    high: np.ndarray
    min_range: float = 1e-6

    @property
    def scale(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre, half range) per channel."""
        return _core.minmax_scale(self.low, self.high, self.min_range)

    @property
    def centre(self) -> np.ndarray:
        return self.scale[0]

    @property
    def half_range(self) -> np.ndarray:
        return self.scale[1]

    def normalise(self, x: np.ndarray) -> np.ndarray:
        centre, half = self.scale
        return (np.asarray(x, np.float64) - centre) / half

    def denormalise(self, x: np.ndarray) -> np.ndarray:
        centre, half = self.scale
        return np.asarray(x, np.float64) * half + centre

    def to_dict(self) -> dict:
        return {
            "low": [float(v) for v in self.low],
            "high": [float(v) for v in self.high],
            "min_range": float(self.min_range),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "MinMax":
        return cls(np.asarray(d["low"], np.float64), np.asarray(d["high"], np.float64), float(d.get("min_range", 1e-6)))

    @classmethod
    def fit(cls, x: np.ndarray, min_range: float) -> "MinMax":
        return cls(x.min(axis=0).astype(np.float64), x.max(axis=0).astype(np.float64), min_range)
