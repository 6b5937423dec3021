"""Pieces of the demonstration generator that need no simulator."""

from __future__ import annotations

import numpy as np
import pytest

from keypose.errors import KeyposeError
from keypose.geometry import mat_to_quat, wrap_angle
from keypose.geometry import quat_to_matrix as quat_to_mat
from keypose.sim.expert import ExpertConfig, Tremor, crawl, minimum_jerk
from keypose.sim.groundtruth import ground_truth
from keypose.sim.render import sample_frames
from keypose.sim.writer import split_names


def _gt(task, grip, held, support, goal, peg=None):
    n = len(grip)
    peg = np.zeros(n, bool) if peg is None else peg
    return ground_truth(task, np.asarray(grip, float), held, support, goal, peg)


def test_ground_truth_pick_and_place():
    n = 60
    grip = -np.ones(n)
    grip[10:40] = 1
    held = np.zeros(n, bool)
    held[13:41] = True
    support = np.ones(n, bool)
    support[20:] = False
    support[22] = True  # a brief touch after lift-off: detach waits for a clean run
    goal = np.zeros(n, bool)
    goal[44:] = True
    events = _gt("can", grip, held, support, goal)
    assert events["grasp"].tolist() == [10]
    assert events["release"].tolist() == [40]
    assert events["detach"].tolist() == [23]
    assert events["land"].tolist() == [44]
    assert events["interact"].tolist() == [] and events["missed_grasp"].tolist() == []


def test_ground_truth_missed_grasp_and_peg():
    n = 80
    grip = -np.ones(n)
    grip[5:15] = 1  # closes on air
    grip[30:60] = 1
    held = np.zeros(n, bool)
    held[33:60] = True
    support = np.ones(n, bool)
    support[38:62] = False
    peg = np.zeros(n, bool)
    peg[50:] = True
    goal = np.zeros(n, bool)
    goal[64:] = True
    events = _gt("square", grip, held, support, goal, peg)
    assert events["missed_grasp"].tolist() == [5]
    assert events["grasp"].tolist() == [30] and events["release"].tolist() == [60]
    assert events["detach"].tolist() == [38] and events["interact"].tolist() == [50]
    assert events["land"].tolist() == [64]
    # A demo that ends while holding has no release and no land.
    events = _gt("square", grip[:55], held[:55], support[:55], goal[:55], peg[:55])
    assert events["grasp"].tolist() == [30] and events["release"].tolist() == []
    assert events["land"].tolist() == []


def test_profiles():
    u = np.linspace(0, 1, 201)
    for profile, peak in ((minimum_jerk, 1.875), (crawl, 1.25)):
        s = np.array([profile(x) for x in u])
        assert s[0] == 0 and abs(s[-1] - 1) < 1e-12 and np.all(np.diff(s) >= -1e-12)
        assert abs(np.max(np.diff(s)) * 200 - peak) < 0.02
    assert abs(crawl(0.5) - 0.5) < 1e-12


def test_tremor_is_small_and_slow():
    tremor = Tremor(np.random.default_rng(0), rms=6e-4, rot_rms=0.003)
    t = np.arange(0, 60, 0.05)
    shake = np.array([tremor(x)[0] for x in t])
    np.testing.assert_allclose(np.sqrt((shake**2).mean(axis=0)), 6e-4, rtol=0.25)
    spectrum = np.abs(np.fft.rfft(shake[:, 0]))
    freq = np.fft.rfftfreq(len(t), 0.05)
    assert freq[np.argmax(spectrum)] <= 2.0


def test_sample_frames():
    assert sample_frames(100, 10) == list(range(0, 100, 2)) + [99]
    assert sample_frames(101, 10) == list(range(0, 101, 2))
    assert sample_frames(10, 20) == list(range(10))
    assert sample_frames(50, 6)[:4] == [0, 3, 7, 10]  # 20/6 frames apart, rounded
    with pytest.raises(KeyposeError):
        sample_frames(0, 10)
    with pytest.raises(KeyposeError):
        sample_frames(10, 0)


def test_split_and_config():
    names = [f"demo_{i}" for i in range(200)]
    train, valid = split_names(names, 0.1, seed=0)
    assert len(valid) == 20 and sorted(train + valid, key=lambda n: int(n[5:])) == names
    assert split_names(names, 0.1, seed=0) == (train, valid)
    with pytest.raises(KeyposeError):
        split_names(names, 1.0, seed=0)
    assert ExpertConfig(mode_probs=(2, 1, 1)).mode_probs == (0.5, 0.25, 0.25)
    with pytest.raises(KeyposeError):
        ExpertConfig(mode_probs=(1, -1, 1))
    with pytest.raises(KeyposeError):
        ExpertConfig(retry_prob=2.0)


def test_rotation_helpers():
    rng = np.random.default_rng(1)
    quat = rng.normal(size=(20, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    mats = quat_to_mat(quat)  # xyzw
    w, x, y, z = quat[:, 3], quat[:, 0], quat[:, 1], quat[:, 2]
    first_column = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], 1)
    np.testing.assert_allclose(mats[:, :, 0], first_column, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(mat_to_quat(mats) * quat, axis=1)), 1.0, atol=1e-12)
    assert wrap_angle(np.pi) == np.pi and wrap_angle(-np.pi) == np.pi
    assert abs(wrap_angle(3 * np.pi / 2) + np.pi / 2) < 1e-12
