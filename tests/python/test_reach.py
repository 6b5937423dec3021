"""Reachability maps: C++ kinematics against Python MuJoCo, queries against numpy, the file
format against an independent reader, composition against robosuite, and bad input."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

import keypose
import keypose.reach as reach
from keypose.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[2]
ARM = ROOT / "tests" / "cpp" / "data" / "reach_arm.xml"


# ---------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def arm():
    return reach.RobotModel(ARM)


@pytest.fixture(scope="module")
def small_map(arm, tmp_path_factory):
    m = reach.build(
        model=arm, resolution=0.1, orientation_steps=3, samples=100_000, ik_rounds=4, seed=3, threads=1, progress=False
    )
    path = tmp_path_factory.mktemp("maps") / "arm.kpreach"
    m.save(path)
    return m, path


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("reach_cache"))


@pytest.fixture(scope="module")
def panda_square(cache_dir):
    return reach.RobotModel.from_robot("Panda", "square", cache_dir=cache_dir)


def random_unit_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def mujoco_site_poses(path, site, joints, qs):
    """Site poses from Python MuJoCo (3.x) for configurations qs: the independent reference."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    adr = [model.jnt_qposadr[model.joint(j).id] for j in joints]
    sid = model.site(site).id
    pos, mats = [], []
    for q in qs:
        data.qpos[:] = model.qpos0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        pos.append(data.site_xpos[sid].copy())
        mats.append(data.site_xmat[sid].reshape(3, 3).copy())
    return np.array(pos), np.array(mats)


def quat_xyzw_to_matrix(q):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


# ---------------------------------------------------------------------------------------------
# Kinematics and collision


def test_fk_matches_python_mujoco_on_the_test_arm(arm):
    rng = np.random.default_rng(0)
    qs = rng.uniform(arm.lower, arm.upper, size=(200, arm.dof))
    pos, quat = arm.fk(qs)
    ref_pos, ref_mat = mujoco_site_poses(ARM, arm.info["site"], arm.joints, qs)
    np.testing.assert_allclose(pos, ref_pos, atol=1e-10)
    np.testing.assert_allclose(quat_xyzw_to_matrix(quat), ref_mat, atol=1e-10)
    assert np.all(quat[:, 3] >= 0)


def test_fk_batch_shapes(arm):
    q = np.zeros((2, 3, arm.dof))
    pos, quat = arm.fk(q)
    assert pos.shape == (2, 3, 3) and quat.shape == (2, 3, 4)
    pos1, quat1 = arm.fk(np.zeros(arm.dof))
    assert pos1.shape == (3,) and quat1.shape == (4,)
    np.testing.assert_allclose(pos1, pos[0, 0])


def test_fk_matches_python_mujoco_on_the_composed_panda(panda_square):
    rng = np.random.default_rng(1)
    m = panda_square
    qs = rng.uniform(m.lower, m.upper, size=(100, m.dof))
    pos, quat = m.fk(qs)
    ref_pos, ref_mat = mujoco_site_poses(m.path, m.info["site"], m.joints, qs)
    np.testing.assert_allclose(pos, ref_pos, atol=1e-10)
    np.testing.assert_allclose(quat_xyzw_to_matrix(quat), ref_mat, atol=1e-10)


def test_composed_model_reproduces_robosuite(panda_square):
    """The composed file puts the grip site where robosuite's own scene does."""
    import robosuite as suite

    env = suite.make(
        "NutAssemblySquare",
        robots="Panda",
        gripper_types="PandaGripper",
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
    )
    try:
        env.reset()
        sim = env.sim
        robot = env.robots[0]
        base = sim.data.get_body_xpos(robot.robot_model.root_body)
        np.testing.assert_allclose(panda_square.info["base_pose"][:3], base, atol=1e-12)
        rng = np.random.default_rng(2)
        site = panda_square.info["site"]
        for _ in range(10):
            q = rng.uniform(panda_square.lower, panda_square.upper)
            sim.data.qpos[robot._ref_joint_pos_indexes] = q
            sim.forward()
            pos, quat = panda_square.fk(q)
            np.testing.assert_allclose(pos, sim.data.get_site_xpos(site), atol=1e-9)
            np.testing.assert_allclose(quat_xyzw_to_matrix(quat), sim.data.get_site_xmat(site), atol=1e-9)
    finally:
        env.close()


def test_collision_matches_mujoco_reference(arm, panda_square):
    rng = np.random.default_rng(3)
    for model, minimum in ((panda_square, 0.995), (arm, 0.97)):
        qs = rng.uniform(model.lower, model.upper, size=(300, model.dof))
        fcl = model.in_collision(qs)
        ref = model.in_collision(qs, reference=True)
        deep = model.in_collision(qs, reference=True, depth=1e-3)
        assert 0.05 < fcl.mean() < 0.95
        assert np.mean(fcl == ref) >= minimum
        assert not np.any(deep & ~fcl)  # a penetration MuJoCo sees, FCL sees too
    assert not panda_square.in_collision(panda_square.home)


def test_ik_round_trip(panda_square):
    m = panda_square
    rng = np.random.default_rng(4)
    qs = rng.uniform(m.lower, m.upper, size=(40, m.dof))
    qs = qs[~m.in_collision(qs)][:20]
    pos, quat = m.fk(qs)
    ok, sol = m.ik(pos, quat, restarts=32, seed=1)
    assert ok.mean() >= 0.9
    got_pos, got_quat = m.fk(sol[ok])
    assert np.abs(got_pos - pos[ok]).max() <= 1e-3 + 1e-12
    assert m.ground_truth(pos[ok], quat[ok], restarts=16).mean() >= 0.9


def test_screens_pass_every_reachable_pose(panda_square):
    """The exact rule's screens never reject a pose some configuration reaches: the site poses
    of random configurations within the limits pass the reach screen, those of collision-free
    ones (MuJoCo's own collision test) the blocked screen as well; poses into the table or far
    away are screened."""
    m = panda_square
    rng = np.random.default_rng(12)
    qs = rng.uniform(m.lower, m.upper, size=(3000, m.dof))
    pos, quat = m.fk(qs)
    far, blocked = m.screen(pos, quat)
    assert far.shape == blocked.shape == (3000,)
    assert not far.any()
    free = ~m.in_collision(qs, reference=True)
    assert free.sum() > 300
    assert not blocked[free].any()
    assert blocked.sum() > 20  # some random configurations put the hand into the table or base
    lo, hi = m.anchor_range
    assert 0.0 < lo < hi < 1.2
    # The gripper pointing down, 5 cm into the table top (z = 0.8 in robosuite's arena); the
    # same pose 2 m from the base; one well inside the workspace above the table.
    down = np.array([1.0, 0.0, 0.0, 0.0])  # xyzw: 180 degrees about x, the site's z down
    base = np.asarray(m.info["base_pose"][:3])
    poses = np.array([base + [0.5, 0.0, 0.0], base + [2.0, 0.0, 0.3], base + [0.5, 0.0, 0.3]])
    poses[0, 2] = 0.75
    far, blocked = m.screen(poses, np.tile(down, (3, 1)))
    assert blocked[0] and not blocked[2]
    assert far[1] and not far[2]
    with pytest.raises(reach.PoseError):
        m.screen(poses[:1], np.zeros((1, 4)))
    with pytest.raises(reach.PoseError):
        m.screen(poses, np.tile(down, (2, 1)))


# ---------------------------------------------------------------------------------------------
# Orientation grid and queries


def numpy_bins(quat, n):
    """The documented bin formula in numpy (docs/reach.md, "Orientation bins")."""
    q = np.asarray(quat, dtype=float)
    k = np.argmax(np.abs(q), axis=1)
    out = k.copy()
    for j in range(3):
        other = np.array([[i for i in range(4) if i != kk][j] for kk in k])
        u = q[np.arange(len(q)), other] / q[np.arange(len(q)), k]
        c = np.floor((np.arctan(u) + np.pi / 4) / (np.pi / 2) * n).astype(int)
        out = out * n + np.clip(c, 0, n - 1)
    return out


def test_orientation_bins_match_numpy():
    rng = np.random.default_rng(5)
    q = random_unit_quats(rng, 20000)
    for n in (1, 3, 8):
        bins = reach.orientation_bins(q, n=n)
        np.testing.assert_array_equal(bins, numpy_bins(q, n))
        np.testing.assert_array_equal(reach.orientation_bins(-2 * q, n=n), bins)
    grid = reach.orientation_grid(8)
    assert grid["centres"].shape == (2048, 4)
    np.testing.assert_array_equal(reach.orientation_bins(grid["centres"]), np.arange(2048))
    assert np.degrees(grid["max_bin_radius"]) == pytest.approx(19.4, abs=0.1)


def numpy_query(m: reach.ReachMap, pos, quat):
    cells = m.cells
    idx = np.floor((pos - m.origin) / m.resolution).astype(int)
    inside = np.all((idx >= 0) & (idx < np.array(m.dims)), axis=1)
    values = np.zeros(len(pos), dtype=np.uint8)
    b = numpy_bins(quat, m.orientation_n)
    i = idx[inside]
    values[inside] = cells[i[:, 0], i[:, 1], i[:, 2], b[inside]]
    score = values & 0x7F
    return score > 0, score / 127.0, (values & 0x80) > 0


def test_query_matches_numpy_reference(small_map):
    m, _ = small_map
    rng = np.random.default_rng(6)
    lo, hi = m.bounds
    pos = rng.uniform(lo - 0.05, hi + 0.05, size=(20000, 3))
    quat = random_unit_quats(rng, 20000)
    ok, score = m.query(pos, quat, rule="any")
    ref_ok, ref_score, ref_centre = numpy_query(m, pos, quat)
    np.testing.assert_array_equal(ok, ref_ok)
    np.testing.assert_allclose(score, ref_score, atol=1e-7)
    centre, _ = m.query(pos, quat, rule="centre")
    np.testing.assert_array_equal(centre, ref_centre)
    assert np.all(ok[centre]) and centre.sum() < ok.sum()
    assert 0.05 < ok.mean() < 0.95
    # Batch shapes are inferred; a single pose gives 0-d results.
    ok2, score2 = m.query(pos.reshape(100, 200, 3), quat.reshape(100, 200, 4), rule="any")
    assert ok2.shape == (100, 200)
    np.testing.assert_array_equal(ok2.ravel(), ok)
    one, _ = m.query(pos[7], quat[7], rule="any")
    assert one.shape == () and bool(one) == bool(ok[7])
    # min_score and the interpolated query.
    strict, _ = m.query(pos, quat, rule="any", min_score=0.8)
    np.testing.assert_array_equal(strict, ref_score >= np.ceil(0.8 * 127 - 1e-9) / 127 - 1e-9)
    interp, value = m.query(pos, quat, interpolate=True)
    assert np.all((value >= 0) & (value <= 1))
    np.testing.assert_array_equal(interp, value >= 0.5)
    assert np.mean(interp == centre) > 0.7
    with pytest.raises(reach.PoseError, match="rule"):
        m.query(pos, quat, rule="maybe")


def test_exact_query_agrees_with_careful_ik(small_map, arm):
    """The exact rule (the default) against the ground truth (64 random IK restarts, no map) on
    poses near reachable ones: FK of random collision-free configurations moved by up to 15 cm
    and 60 degrees, where the lookups are wrong most often."""
    m, path = small_map
    rng = np.random.default_rng(12)
    q = rng.uniform(arm.lower, arm.upper, size=(30000, arm.dof))
    q = q[~arm.in_collision(q)]
    pos, quat = arm.fk(q)
    pos, quat = reach.perturb_poses(pos, quat, 1, seed=3, shift=0.15, yaw_deg=60.0)
    inside = m.cell_of(pos, quat) >= 0
    pos, quat = pos[inside][:300], quat[inside][:300]
    truth = arm.ground_truth(pos, quat, restarts=64, seed=5)
    exact, score = m.query(pos, quat)
    any_rule, any_score = m.query(pos, quat, rule="any")
    # The screens only skip IK that cannot succeed: the same answers without them.
    unscreened, _ = m.query(pos, quat, blocked_check=False, reach_check=False)
    np.testing.assert_array_equal(exact, unscreened)
    assert 0.2 < truth.mean() < 0.9
    assert np.mean(exact == truth) >= 0.97
    assert np.mean(exact == truth) > np.mean(any_rule == truth)
    np.testing.assert_array_equal(score, any_score)
    np.testing.assert_array_equal(m.query(pos, quat, threads=2)[0], exact)
    report = reach.evaluate_poses(m, pos, quat, arm, progress=False)
    assert report["exact"]["accuracy"] == pytest.approx(np.mean(exact == truth))
    # A loaded map of an arm robosuite does not know needs its model for the exact rule.
    loaded = reach.load(path)
    with pytest.raises(reach.ReachModelError, match="exact rule needs this map's robot model"):
        loaded.query(pos, quat)
    loaded.model = arm
    np.testing.assert_array_equal(loaded.query(pos, quat)[0], exact)
    with pytest.raises(reach.PoseError, match="min_score belongs"):
        loaded.query(pos, quat, min_score=0.5)


def test_perturbed_poses_stay_within_their_bounds():
    rng = np.random.default_rng(2)
    pos = rng.uniform(-1, 1, size=(50, 3))
    quat = random_unit_quats(rng, 50)
    p, q = reach.perturb_poses(pos, quat, 3, seed=1)
    assert p.shape == (150, 3) and q.shape == (150, 4)
    base_p, base_q = np.repeat(pos, 3, axis=0), np.repeat(quat, 3, axis=0)
    assert np.all(np.abs(p - base_p) <= 0.03 + 1e-12)
    # The turn is about the world z axis: the rotation q * base^-1 has no x or y component.
    from scipy.spatial.transform import Rotation

    turn = (Rotation.from_quat(q) * Rotation.from_quat(base_q).inv()).as_rotvec()
    np.testing.assert_allclose(turn[:, :2], 0, atol=1e-9)
    assert np.all(np.abs(np.degrees(turn[:, 2])) <= 20 + 1e-9)
    assert np.ptp(turn[:, 2]) > np.radians(30)


def numpy_interpolated(m: reach.ReachMap, pos, quat):
    """The 6-D multilinear interpolation of the centre bits (docs/reach.md, "Queries") in numpy:
    between the centres of the 8 voxels and the 8 bins around the pose on its cube face,
    clamped at the grid's border and at the face's edges."""
    centre = ((m.cells & 0x80) > 0).astype(float)
    dims = np.array(m.dims)
    x = (pos - m.origin) / m.resolution
    inside = np.all((x >= 0) & (x < dims), axis=1)

    def corners(c, count):
        c = np.clip(c - 0.5, 0, count - 1)
        lo = np.minimum(np.floor(c), np.maximum(0, count - 2)).astype(int)
        return lo, np.minimum(lo + 1, count - 1), c - lo

    v_lo, v_hi, v_w = corners(x, dims)
    n = m.orientation_n
    k = np.argmax(np.abs(quat), axis=1)
    rows = np.arange(len(quat))
    others = np.array([[a for a in range(4) if a != kk] for kk in k])
    t = np.arctan(quat[rows[:, None], others] / quat[rows, k][:, None])
    o_lo, o_hi, o_w = corners((t + np.pi / 4) / (np.pi / 2 / n), n)
    value = np.zeros(len(pos))
    for cp in range(8):
        up = np.array([(cp >> a) & 1 for a in range(3)], dtype=bool)
        wp = np.prod(np.where(up, v_w, 1 - v_w), axis=1)
        v = np.where(up, v_hi, v_lo)
        for co in range(8):
            uo = np.array([(co >> a) & 1 for a in range(3)], dtype=bool)
            w = wp * np.prod(np.where(uo, o_w, 1 - o_w), axis=1)
            b = np.where(uo, o_hi, o_lo)
            bins = ((k * n + b[:, 0]) * n + b[:, 1]) * n + b[:, 2]
            value += w * centre[v[:, 0], v[:, 1], v[:, 2], bins]
    return np.where(inside, value, 0.0)


def test_interpolated_query_matches_numpy_at_random_poses(small_map):
    m, _ = small_map
    rng = np.random.default_rng(8)
    lo, hi = m.bounds
    pos = rng.uniform(lo - 0.05, hi + 0.05, size=(5000, 3))
    quat = random_unit_quats(rng, 5000) * rng.uniform(0.2, 3.0, size=(5000, 1))  # any norm
    ok, value = m.query(pos, quat, interpolate=True, threshold=0.4)
    expected = numpy_interpolated(m, pos, quat)
    np.testing.assert_allclose(value, expected, atol=1e-6)
    np.testing.assert_array_equal(ok, expected >= 0.4)
    assert 0.05 < np.mean((expected > 0) & (expected < 1)) < 0.95  # between centres, not at them


def test_interpolated_query_at_cell_centres(small_map):
    m, _ = small_map
    rng = np.random.default_rng(7)
    cells = rng.integers(0, m.cells.size, size=3000)
    pos, quat = m.cell_centres(cells)
    ok, value = m.query(pos, quat, interpolate=True)
    expected = (m.cells.reshape(-1)[cells] & 0x80) > 0
    np.testing.assert_array_equal(ok, expected)
    np.testing.assert_allclose(value, expected.astype(float), atol=1e-6)
    np.testing.assert_array_equal(m.cell_of(pos, quat), cells)


def test_build_is_deterministic(arm):
    kwargs = dict(model=arm, resolution=0.1, orientation_steps=2, samples=20_000, ik_rounds=2, seed=9, progress=False)
    a = reach.build(threads=1, **kwargs)
    b = reach.build(threads=2, **kwargs)
    np.testing.assert_array_equal(a.cells, b.cells)
    assert a.phases and a.phases[0]["name"] == "sampling"
    # Bounds so large that the cell count would wrap a 64-bit integer: an error, not a crash.
    huge = [-(2.0**19), -(2.0**19), -(2.0**12), 2.0**19, 2.0**19, 2.0**12]
    with pytest.raises(reach.ReachError, match="cells is too many"):
        reach.build(model=arm, resolution=1.0, orientation_steps=8, bounds=huge, samples=10, progress=False)


# ---------------------------------------------------------------------------------------------
# File format


def read_map_independently(path):
    """A reader written from docs/reach.md, "File format", sharing no code with the core."""
    data = Path(path).read_bytes()
    assert data[:8] == b"KPREACHM"
    version, header_size, payload = struct.unpack_from("<IIQ", data, 8)
    assert version == 2
    (crc,) = struct.unpack_from("<I", data, len(data) - 4)
    assert crc == zlib.crc32(data[:-4])
    offset = 24

    def string():
        nonlocal offset
        (n,) = struct.unpack_from("<I", data, offset)
        offset += 4
        s = data[offset : offset + n].decode()
        offset += n
        return s

    def fields(fmt):
        nonlocal offset
        values = struct.unpack_from("<" + fmt, data, offset)
        offset += struct.calcsize("<" + fmt)
        return values

    h = {"robot": string(), "gripper": string(), "task": string(), "site": string()}
    (njoints,) = fields("I")
    h["joints"] = [string() for _ in range(njoints)]
    h["base_pose"] = fields("7d")
    h["origin"] = fields("3d")
    (h["resolution"],) = fields("d")
    h["dims"] = fields("3i")
    h["scheme"], h["orientation_n"] = fields("2i")
    (h["max_bin_radius"],) = fields("d")
    h["seed"], h["fk_samples"] = fields("2Q")
    (h["ik_rounds"],) = fields("i")
    (h["build_seconds"],) = fields("d")
    h["notes"] = string()
    assert offset == header_size
    n = h["orientation_n"]
    cells = np.frombuffer(data, dtype=np.uint8, count=payload, offset=header_size)
    # The seed section: dof, joint limits, then dof uint16 per reached cell in cell order.
    offset = header_size + payload
    (dof,) = fields("I")
    lower, upper = np.array(fields(f"{dof}d")), np.array(fields(f"{dof}d"))
    reached = int(np.count_nonzero(cells))
    seeds = np.frombuffer(data, dtype="<u2", count=reached * dof, offset=offset).reshape(reached, dof)
    assert offset + 2 * seeds.size + 4 == len(data)
    h["seeds"] = lower + (upper - lower) * seeds / 65535.0
    return h, cells.reshape(tuple(h["dims"]) + (4 * n**3,))


def test_file_format_matches_the_documentation(small_map):
    m, path = small_map
    h, cells = read_map_independently(path)
    assert h["robot"] == "TestArm" and h["joints"] == m.header["joints"]
    assert list(h["dims"]) == list(m.dims) and h["resolution"] == m.resolution
    assert h["scheme"] == 1 and h["orientation_n"] == 3
    np.testing.assert_array_equal(cells, m.cells)
    assert json.loads(h["notes"])["keypose"]
    # Each reached cell's seed configuration puts the site in (or, quantised, next to) it.
    reached = np.flatnonzero(m.cells.ravel())
    seed_pos, seed_quat = m.model.fk(h["seeds"])
    assert h["seeds"].shape == (len(reached), m.model.dof)
    assert np.mean(m.cell_of(seed_pos, seed_quat) == reached) > 0.95
    back = reach.load(path)
    np.testing.assert_array_equal(back.cells, m.cells)
    assert back.info()["reachable_cells"] == int(((m.cells & 0x7F) > 0).sum())
    with pytest.raises(ValueError):
        back.cells[0, 0, 0, 0] = 1  # the view is read-only


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda b: b[: len(b) // 2], "truncated"),
        (lambda b: b[:12], "truncated"),
        (lambda b: b[:100] + bytes([b[100] ^ 1]) + b[101:], "checksum"),
        (lambda b: b"XPREACHM" + b[8:], "wrong magic"),
        (lambda b: b[:8] + struct.pack("<I", 7) + b[12:], "format version 7"),
        (lambda b: b + b"\0", "unexpected bytes"),
    ],
)
def test_bad_map_files(small_map, tmp_path, damage, message):
    _, path = small_map
    bad = tmp_path / "bad.kpreach"
    bad.write_bytes(damage(Path(path).read_bytes()))
    with pytest.raises(reach.ReachMapError, match=message):
        reach.load(bad)


def test_a_directory_or_missing_file_is_not_a_map(tmp_path):
    with pytest.raises(reach.ReachMapError, match="is a directory"):
        reach.load(tmp_path)
    with pytest.raises(reach.ReachMapError, match="no such file"):
        reach.load(tmp_path / "missing.kpreach")


def test_save_is_atomic(small_map, tmp_path):
    m, _ = small_map
    out = tmp_path / "out.kpreach"
    m.save(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.kpreach"]
    m.save(tmp_path / "new_dir" / "x.kpreach")  # the folder is made, as for every output
    assert reach.load(tmp_path / "new_dir" / "x.kpreach").dims == m.dims
    with pytest.raises(keypose.KeyposeError, match="not a regular file"):
        m.save(tmp_path / "new_dir")
    assert reach.load(out).dims == m.dims


# ---------------------------------------------------------------------------------------------
# Bad input


def test_bad_models(tmp_path):
    with pytest.raises(reach.ReachModelError, match="no such file"):
        reach.RobotModel(tmp_path / "missing.xml")
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(reach.ReachModelError, match="MuJoCo cannot load it"):
        reach.RobotModel(broken)
    with pytest.raises(reach.ReachModelError, match="no site named"):
        reach.RobotModel(ARM, site="nope")
    with pytest.raises(reach.ReachModelError, match="unknown robot"):
        reach.model_path("Sawyer9", "square")
    with pytest.raises(reach.ReachModelError, match="unknown task"):
        reach.model_path("Panda", "tool_hang")
    from keypose.errors import KeyposeError

    assert issubclass(reach.ReachModelError, KeyposeError)
    assert issubclass(reach.ReachMapError, KeyposeError)


def test_bad_poses(small_map, arm):
    m, _ = small_map
    pos = np.zeros((4, 3)) + 0.9
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    bad = pos.copy()
    bad[2, 1] = np.nan
    with pytest.raises(reach.PoseError, match="pose 2 is not finite"):
        m.query(bad, quat)
    zero = quat.copy()
    zero[3] = 0
    with pytest.raises(reach.PoseError, match="pose 3 has a zero quaternion"):
        m.query(pos, zero)
    tiny = quat.copy()
    tiny[1] = [1e-300, 0.0, 0.0, 1e-310]  # finite, but no usable direction
    with pytest.raises(reach.PoseError, match="pose 1 has a zero quaternion"):
        m.query(pos, tiny)
    with pytest.raises(reach.PoseError, match="pose 3 has a zero quaternion"):
        arm.ik(pos, zero)
    with pytest.raises(reach.PoseError, match="rule and min_score"):
        m.query(pos, quat, interpolate=True, rule="centre")
    infinite = pos.copy()
    infinite[0, 0] = np.inf
    with pytest.raises(reach.PoseError, match="pose 0 is not finite"):
        m.query(infinite, quat)
    # Each axis is half-open: the lower face is inside the grid, the upper face outside.
    lo, hi = m.bounds
    faces = np.tile((lo + hi) / 2, (2, 1))
    faces[0, 2], faces[1, 2] = hi[2], lo[2]
    ok, score = m.query(faces, quat[:2])
    assert not ok[0] and score[0] == 0
    cells = m.cell_of(faces, quat[:2])
    assert cells[0] == -1 and cells[1] >= 0
    with pytest.raises(reach.PoseError, match=r"shape \(\.\.\., 4\)"):
        m.query(pos, quat[:, :3])
    with pytest.raises(reach.PoseError, match="different numbers of poses"):
        m.query(pos, quat[:3])
    with pytest.raises(reach.PoseError, match="NaN"):
        arm.fk(np.full(arm.dof, np.nan))
    with pytest.raises(reach.PoseError, match=r"\(\.\.\., 6\)"):
        arm.fk(np.zeros(5))
    with pytest.raises(reach.PoseError, match="pose 2"):
        arm.ground_truth(bad, quat)


# ---------------------------------------------------------------------------------------------
# Command line


def test_cli_build_info_plot(tmp_path, capsys):
    out = tmp_path / "arm.kpreach"
    assert (
        cli_main(
            [
                "reach",
                "build",
                "--mjcf",
                str(ARM),
                "-o",
                str(out),
                "--samples",
                "20000",
                "--ik-rounds",
                "2",
                "--orientation-steps",
                "2",
                "--resolution",
                "0.1",
                "--quiet",
            ]
        )
        == 0
    )
    assert out.exists()
    assert cli_main(["reach", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "robot TestArm" in text and "reachable:" in text
    assert cli_main(["reach", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["dims"] == [5, 6, 3]
    png = tmp_path / "slice.png"
    assert cli_main(["reach", "plot", str(out), "-o", str(png), "--z", "0.95"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cli_main(["reach", "plot", str(out), "-o", str(png), "--z", "5"]) == 2
    assert "outside the map" in capsys.readouterr().err
    report = tmp_path / "evaluate.json"
    assert (
        cli_main(
            ["reach", "evaluate", str(out), "--mjcf", str(ARM), "--poses", "300", "--quiet", "--json", str(report)]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "300 poses" in text and all(f"  {rule} " in text for rule in reach.QUERY_MODES)
    cells = json.loads(report.read_text())["random (uniform)"]
    assert cells["exact"]["poses"] == 300 and cells["exact"]["accuracy"] >= cells["any"]["accuracy"]
    assert cli_main(["reach", "evaluate", str(out), "--mjcf", str(ARM), "--poses", "0"]) == 2
    assert "--poses must be positive" in capsys.readouterr().err


def test_cli_errors(tmp_path, capsys):
    bad = tmp_path / "bad.kpreach"
    bad.write_bytes(b"nonsense")
    assert cli_main(["reach", "info", str(bad)]) == 2
    assert "truncated" in capsys.readouterr().err
    assert cli_main(["reach", "build", "--robot", "Nobody", "--task", "square", "-o", str(tmp_path / "x")]) == 2
    assert "unknown robot" in capsys.readouterr().err
