"""Each stage of the C++ segmentation alone against the oracle's stage on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

import oracle
from keypose import _core


def random_labels(rng: np.random.Generator, n: int) -> np.ndarray:
    """Runs of random labels with random lengths, per axis."""
    labels = np.zeros((n, 3), dtype=np.int8)
    for axis in range(3):
        t = 0
        while t < n:
            length = int(rng.integers(1, 60))
            labels[t : t + length, axis] = rng.integers(-1, 2)
            t += length
    return labels


@pytest.mark.parametrize("width", [0, 1, 2, 5, 20, 30, 40])
def test_moving_average(width):
    rng = np.random.default_rng(width)
    for n in (1, 19, 20, 21, 300):
        v = rng.normal(size=(n, 3))
        np.testing.assert_allclose(
            _core.moving_average_same(v, width),
            oracle.averaged_velocity(v, 2 * width + width % 2),
            rtol=1e-12,
            atol=1e-14,
        )


def test_axis_labels():
    rng = np.random.default_rng(0)
    a = rng.normal(scale=0.05, size=(500, 3))
    theta = (0.03, 0.01, 0.05)
    np.testing.assert_array_equal(_core.label_axes(a, theta), oracle.axis_labels(a, theta))


def test_boundaries_signatures_and_phases():
    rng = np.random.default_rng(1)
    for trial in range(50):
        n = int(rng.integers(1, 500))
        labels = random_labels(rng, n)
        per_axis = [oracle.axis_boundaries(labels[:, axis], 20) for axis in range(3)]
        expected = oracle.merge_boundaries(per_axis, n, 10)
        boundaries = _core.merge_boundaries(labels, 20, 10)
        np.testing.assert_array_equal(boundaries, expected, err_msg=f"trial {trial}")

        bounds, signatures = _core.segment_signatures(labels, list(boundaries), 0.6)
        segments = oracle.segments_from_boundaries(labels, expected, 0.6)
        np.testing.assert_array_equal(bounds, [[s, e] for s, e, _ in segments])
        np.testing.assert_array_equal(signatures, [sig for _, _, sig in segments])

        phase_bounds, phase_signatures = _core.combine_phases(bounds, signatures)
        phases = oracle.group_phases(segments)
        np.testing.assert_array_equal(phase_bounds, [[s, e] for s, e, _ in phases])
        np.testing.assert_array_equal(phase_signatures, [sig for _, _, sig in phases])


def test_stage_bindings_name_bad_shapes():
    with pytest.raises(ValueError, match=r"labels must have shape \(T, 3\)"):
        _core.merge_boundaries(np.zeros((5, 2), dtype=np.int8), 20, 10)
    with pytest.raises(ValueError, match=r"v must have shape \(T, 3\)"):
        _core.moving_average_same(np.zeros(5), 4)
    with pytest.raises(ValueError, match="fewer than the window"):
        _core.savgol_filter(np.zeros(4), 5, 2)
    with pytest.raises(ValueError, match="window must be odd"):
        _core.savgol_filter(np.zeros(10), 4, 2)
