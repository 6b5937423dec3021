"""The propose-filter-generate filter: the C++ clustering and choice against a numpy reference
written from the procedure's definition (cpp/include/keypose/select.hpp), hand cases, bad input,
the hand-to-site frame conversion against the simulator's own site quaternions, and labelled
Panda keyposes reachable in the Panda map."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import keypose
from keypose import reach
from keypose.robomimic import RobomimicDataset
from keypose.sim.generate import generate
from keypose.transfer import filter_candidates, keyposes_to_site_poses, select_candidates

ANGLE = math.radians(20.0)
DIST = 0.05


def gram_schmidt(r6d):
    a, b = np.asarray(r6d[:3], float), np.asarray(r6d[3:], float)
    x = a / np.linalg.norm(a)
    y = b - x.dot(b) * x
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def reference_filter(kp, conf, reachable, max_modes=3):
    """One state, straight from the definition."""
    n = len(conf)
    order = sorted(range(n), key=lambda i: (-conf[i], i))
    reps, mode = [], [None] * n
    for c in order:
        dists = []
        for m, r in enumerate(reps):
            dp = np.linalg.norm(kp[c, :3] - kp[r, :3])
            rel = gram_schmidt(kp[c, 3:9]).T @ gram_schmidt(kp[r, 3:9])
            da = math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1) / 2)))
            dists.append((dp / DIST + da / ANGLE, dp <= DIST and da <= ANGLE, m))
        inside = [d for d in dists if d[1]]
        if inside:
            mode[c] = min(inside)[2]
        elif len(reps) < max_modes:
            mode[c] = len(reps)
            reps.append(c)
        else:
            mode[c] = min(dists)[2]
    scores = []
    for m in range(len(reps)):
        members = [c for c in order if mode[c] == m and reachable[c]]
        scores.append(len(members) * math.exp(conf[members[0]]) if members else 0.0)
    if max(scores) == 0.0:
        return order[0], True, mode, scores
    best = max(range(len(reps)), key=lambda m: (scores[m], -m))
    chosen = next(c for c in order if mode[c] == best and reachable[c])
    return chosen, False, mode, scores


def random_batch(rng, b, n):
    """Candidates around a few centres: positions within cm, orientations within degrees."""
    kp = np.zeros((b, n, 11))
    for i in range(b):
        centres = rng.integers(1, 6)
        which = rng.integers(0, centres, n)
        pos_c = rng.uniform(-0.3, 0.3, (centres, 3))
        rot_c = Rotation.random(centres, random_state=int(rng.integers(1 << 30)))
        jitter = Rotation.from_rotvec(rng.normal(0, math.radians(rng.uniform(2, 15)), (n, 3)))
        r = (rot_c[which] * jitter).as_matrix()
        kp[i, :, :3] = pos_c[which] + rng.normal(0, rng.uniform(0.005, 0.04), (n, 3))
        kp[i, :, 3:9] = np.concatenate([r[:, :, 0], r[:, :, 1]], axis=1) * rng.uniform(0.5, 2.0, (n, 1))
        kp[i, :, 9:] = 0.02
    conf = -np.abs(rng.normal(0, 0.5, (b, n)))
    conf[:, :3] = np.round(conf[:, :3], 1)  # some ties
    reachable = rng.random((b, n)) < rng.uniform(0, 1, (b, 1))
    reachable[0] = False
    reachable[1] = True
    return kp, conf, reachable


def test_cpp_filter_matches_the_reference():
    rng = np.random.default_rng(0)
    kp, conf, reachable = random_batch(rng, 300, 24)
    out = select_candidates(kp, conf, reachable, threads=2)
    fallbacks = 0
    for i in range(len(kp)):
        chosen, fallback, mode, scores = reference_filter(kp[i], conf[i], reachable[i])
        assert out.chosen[i] == chosen and bool(out.fallback[i]) == fallback, i
        np.testing.assert_array_equal(out.mode[i], mode)
        assert out.n_modes[i] == len(scores)
        np.testing.assert_allclose(out.score[i, : len(scores)], scores, rtol=1e-12)
        fallbacks += fallback
    assert 0 < fallbacks < len(kp) and set(out.n_modes) == {1, 2, 3}
    assert out.fallback[0] and not out.fallback[1]


def test_hand_cases():
    def pose(x, yaw_deg):
        r = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
        return np.r_[x, 0.0, 0.0, r[:, 0], r[:, 1], 0.02, 0.02]

    # Two close candidates (one mode, both reachable) beat a more confident lone one.
    kp = np.stack([pose(0.0, 0), pose(0.01, 5), pose(0.5, 90)])
    r = select_candidates(kp, [-0.2, -0.3, -0.1], [True, True, True])
    assert r.n_modes[0] == 2 and r.mode[0].tolist() == [1, 1, 0] and r.chosen[0] == 0 and not r.fallback[0]
    # Unreachable everywhere: the most confident candidate, flagged.
    r = select_candidates(kp, [-0.2, -0.3, -0.1], [False, False, False])
    assert r.chosen[0] == 2 and r.fallback[0]
    # 25 degrees apart is another mode; a fourth far cluster joins the nearest of three.
    kp = np.stack([pose(0.0, 0), pose(0.0, 25), pose(0.0, 50), pose(0.0, 80)])
    r = select_candidates(kp, [-0.1, -0.2, -0.3, -0.4], [True] * 4)
    assert r.n_modes[0] == 3 and r.mode[0].tolist() == [0, 1, 2, 2]
    # One candidate, unbatched input.
    r = select_candidates(pose(0.1, 0)[None], [0.0], [True])
    assert r.chosen.tolist() == [0]


def test_bad_input():
    kp = np.zeros((2, 4, 11))
    kp[..., 3] = kp[..., 7] = 1.0
    with pytest.raises(ValueError, match="confidence must have shape"):
        select_candidates(kp, np.zeros((2, 3)), np.ones((2, 4), bool))
    bad = kp.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="state 1, candidate 2 holds a non-finite value"):
        select_candidates(bad, np.zeros((2, 4)), np.ones((2, 4), bool))
    bad = kp.copy()
    bad[0, 3, 3:9] = [1, 0, 0, 2, 0, 0]
    with pytest.raises(ValueError, match="state 0, candidate 3 has a degenerate 6-D rotation"):
        select_candidates(bad, np.zeros((2, 4)), np.ones((2, 4), bool))
    with pytest.raises(ValueError, match="thresholds"):
        select_candidates(kp, np.zeros((2, 4)), np.ones((2, 4), bool), angle_threshold_deg=0)


@pytest.fixture(scope="module")
def square_demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("filter")
    path = root / "square.hdf5"
    generate("square", 1, seed=11, out=path, workers=1, progress=False)
    labels = keypose.label(path, task="square", progress=False)
    return path, labels


def test_hand_to_site_conversion_matches_the_simulator(square_demo):
    path, labels = square_demo
    with RobomimicDataset(path) as ds:
        for demo in labels:
            name = demo.name
            frames = [e.frame for e in demo.events]
            site_quat = ds.read_key(name, "obs/robot0_eef_quat_site", 4)[frames]
            pos, quat = keyposes_to_site_poses(demo.keyposes)
            dot = np.abs((quat * site_quat).sum(axis=1)) / np.linalg.norm(site_quat, axis=1)
            assert np.all(dot > 1 - 1e-9), name  # the same rotation (q ~ -q)
            np.testing.assert_allclose(pos, ds.read_key(name, "obs/robot0_eef_pos", 3)[frames], atol=1e-12)


def test_labelled_panda_keyposes_are_reachable_in_the_panda_map(square_demo, tmp_path_factory):
    _, labels = square_demo
    panda = reach.build(
        "Panda",
        "square",
        samples=1_000_000,
        ik_rounds=10,
        progress=False,
        cache_dir=str(tmp_path_factory.mktemp("reach_cache")),
    )
    keyposes = np.concatenate([demo.keyposes for demo in labels])
    confidence = np.zeros((1, len(keyposes)))
    result = filter_candidates(keyposes[None], confidence, panda)
    assert result.reachable.all() and not result.fallback[0]


class TiltMap:
    """A stand-in for a map with one rule: poses whose gripper axis is tilted at least 20 degrees
    from the original's are reachable (the search logic is under test, not a map)."""

    def __init__(self, axis):
        self.axis = axis

    def query(self, pos, quat, rule="any"):
        z = Rotation.from_quat(quat).as_matrix()[:, :, 2]
        tilt = np.degrees(np.arccos(np.clip(z @ self.axis, -1, 1)))
        return (tilt >= 20 - 1e-6).astype(np.uint8), np.zeros(len(quat), np.float32)


def test_projection_finds_the_nearest_reachable_tilt():
    from keypose.geometry import hand_to_site_rotation
    from keypose.transfer.filter import project_to_reachable

    hand = Rotation.from_euler("xyz", [180, 0, 30], degrees=True).as_matrix()
    keypose = np.r_[0.1, 0.2, 0.9, hand[:, 0], hand[:, 1], 0.03, 0.03]
    site = hand @ hand_to_site_rotation()
    projected, found = project_to_reachable(keypose, TiltMap(site[:, 2]))
    assert found
    np.testing.assert_allclose(projected[:3], keypose[:3])  # no shift needed
    np.testing.assert_allclose(projected[9:], keypose[9:])  # the gripper is kept
    new_site = gram_schmidt(projected[3:9]) @ hand_to_site_rotation()
    tilt = np.degrees(np.arccos(np.clip(new_site[:, 2] @ site[:, 2], -1, 1)))
    assert tilt == pytest.approx(20.0, abs=1e-6)  # the smallest reachable tilt
    nothing = TiltMap(site[:, 2])
    nothing.query = lambda pos, quat, rule="any": (np.zeros(len(quat), np.uint8), np.zeros(len(quat), np.float32))
    unreachable, found = project_to_reachable(keypose, nothing)
    assert not found and np.array_equal(unreachable, keypose)
