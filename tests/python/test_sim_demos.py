"""Scripted demonstrations in real robosuite: file format, ground truth, replay, reproducibility."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

pytest.importorskip("robosuite")

from keypose.errors import KeyposeError  # noqa: E402
from keypose.geometry import rotvec_to_mat  # noqa: E402
from keypose.sim import env as simenv  # noqa: E402
from keypose.sim.episode import Recorder  # noqa: E402
from keypose.sim.expert import ExpertConfig  # noqa: E402
from keypose.sim.generate import generate  # noqa: E402

OBS_DIMS = {
    "object": 14,
    "robot0_eef_pos": 3,
    "robot0_eef_quat": 4,
    "robot0_eef_quat_site": 4,
    "robot0_gripper_qpos": 2,
    "robot0_joint_pos": 7,
}


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """One Can demo and one Square demo, generated in this process."""
    root = tmp_path_factory.mktemp("demos")
    paths = {}
    for task in ("can", "square"):
        paths[task] = root / f"{task}.hdf5"
        report = generate(task, 1, seed=7, out=paths[task], workers=1, progress=False)
        assert report.demos == 1 and report.attempts >= 1
    return paths


@pytest.mark.parametrize("task", ["can", "square"])
def test_robomimic_layout(datasets, task):
    with h5py.File(datasets[task], "r") as f:
        data = f["data"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == simenv.task_spec(task).env_name and env_args["type"] == 1
        arm = env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"]
        assert arm["input_type"] == "absolute" and arm["input_ref_frame"] == "world"
        demo = data["demo_0"]
        n = int(demo.attrs["num_samples"])
        assert data.attrs["total"] == n > 50
        for key, dim in OBS_DIMS.items():
            assert demo["obs"][key].shape == (n, dim), key
            assert demo["next_obs"][key].shape == (n, dim), key
            np.testing.assert_array_equal(demo["next_obs"][key][:-1], demo["obs"][key][1:])
        assert demo["actions"].shape == (n, 7)
        assert demo["actions_abs10"].shape == (n, 10)
        assert demo["states"].shape[0] == n
        assert demo["rewards"].shape == (n,) and demo["rewards"][-1] == 1.0
        np.testing.assert_array_equal(demo["dones"][()], np.eye(n, dtype=int)[-1])
        assert "<mujoco" in demo.attrs["model_file"]
        assert set(demo["actions"][:, 6]) <= {-1.0, 1.0}
        assert list(f["mask/train"][()]) + list(f["mask/valid"][()]) == [b"demo_0"]
        generator = json.loads(data.attrs["keypose_generator"])
        assert generator["task"] == task and generator["seed"] == 7
        # Quaternions are unit xyzw; the object's relative part is filled in from frame 0 on.
        quat = demo["obs/robot0_eef_quat_site"][()]
        np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-5)
        assert np.abs(demo["obs/object"][0, :7]).sum() > 0


@pytest.mark.parametrize("task", ["can", "square"])
def test_actions_abs10_matches_actions(datasets, task):
    with h5py.File(datasets[task], "r") as f:
        demo = f["data/demo_0"]
        actions, abs10 = demo["actions"][()], demo["actions_abs10"][()]
    np.testing.assert_array_equal(abs10[:, :3], actions[:, :3])
    np.testing.assert_array_equal(abs10[:, 9], actions[:, 6])
    # The 6-D rotation, written out: the first two columns of the commanded rotation.
    commanded = rotvec_to_mat(actions[:, 3:6])
    np.testing.assert_allclose(
        abs10[:, 3:9], np.concatenate([commanded[:, :, 0], commanded[:, :, 1]], axis=1), atol=1e-9
    )
    # Commands track the grip site: a target is never far from where the site is.
    with h5py.File(datasets[task], "r") as f:
        site = f["data/demo_0/obs/robot0_eef_pos"][()]
    assert np.max(np.linalg.norm(actions[:, :3] - site, axis=1)) < 0.12


@pytest.mark.parametrize("task", ["can", "square"])
def test_ground_truth_order(datasets, task):
    with h5py.File(datasets[task], "r") as f:
        demo = f["data/demo_0"]
        gt = {e: demo.attrs[f"gt_{e}"] for e in ("grasp", "release", "detach", "interact", "land")}
        actions = demo["actions"][()]
        mode = demo.attrs.get("insertion_mode")
        n = int(demo.attrs["num_samples"])
    for event in ("grasp", "release", "detach", "land"):
        assert gt[event].dtype.kind == "i" and len(gt[event]) == 1, event
    grasp, release, detach, land = (int(gt[e][0]) for e in ("grasp", "release", "detach", "land"))
    assert 0 < grasp < detach < release <= land < n
    # Grasp and release are the frames where the gripper command switches.
    assert actions[grasp - 1, 6] < 0 < actions[grasp, 6]
    assert actions[release - 1, 6] > 0 > actions[release, 6]
    if task == "square":
        assert len(gt["interact"]) == 1 and detach < gt["interact"][0] < release
        assert mode in (0, 1, 2)
    else:
        assert len(gt["interact"]) == 0 and mode is None


@pytest.mark.parametrize("task", ["can", "square"])
def test_states_reproduce_observations(datasets, task):
    """Resetting the simulator to states[t] gives back obs[t]."""
    with h5py.File(datasets[task], "r") as f:
        demo = f["data/demo_0"]
        states = demo["states"][()]
        obs = {key: demo["obs"][key][()] for key in OBS_DIMS}
        env_args = json.loads(f["data"].attrs["env_args"])
        model_file = demo.attrs["model_file"]
    env = simenv.env_from_args(env_args)
    try:
        env.reset()
        simenv.load_model_xml(env, model_file)
        for t in np.linspace(0, len(states) - 1, 12).astype(int):
            simenv.set_state(env, states[t])
            again = simenv.observe(env)
            for key in OBS_DIMS:
                # robosuite computes quaternions in float32: agreement to its rounding.
                np.testing.assert_allclose(again[key], obs[key][t], atol=2e-6, err_msg=f"{key} at frame {t}")
        with pytest.raises(simenv.SimError, match="shape"):
            simenv.set_state(env, states[0][:-1])
    finally:
        env.close()


def test_attempts_are_reproducible():
    """An attempt depends on (seed, attempt) only, not on what the environment ran before."""
    recorder = Recorder("can")
    try:
        first = recorder.record(3, 0)
        recorder.record(3, 1)
        again = recorder.record(3, 0)
    finally:
        recorder.close()
    assert first.success == again.success
    np.testing.assert_array_equal(first.actions, again.actions)
    np.testing.assert_array_equal(first.states, again.states)
    for key in first.events:
        np.testing.assert_array_equal(first.events[key], again.events[key])


def test_retry_has_a_missed_grasp():
    recorder = Recorder("can", config=ExpertConfig(retry_prob=1.0))
    try:
        for attempt in range(4):
            episode = recorder.record(0, attempt)
            if episode.success:
                break
    finally:
        recorder.close()
    assert episode.success and episode.info["retry"]
    assert len(episode.events["missed_grasp"]) == 1 and len(episode.events["grasp"]) == 1
    assert episode.events["missed_grasp"][0] < episode.events["grasp"][0]
    closings = np.flatnonzero(np.diff(episode.actions[:, 6]) > 0) + 1
    assert len(closings) == 2  # two closing commands, one of them on air


def test_parallel_workers_write_the_same_file(tmp_path):
    """The command with two workers (and its default preset, ph) writes exactly what one worker
    writes."""
    serial = tmp_path / "serial.hdf5"
    parallel = tmp_path / "parallel.hdf5"
    generate("can", 2, seed=11, out=serial, workers=1, progress=False, config=ExpertConfig.preset("ph"))
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "keypose.cli",
            "demos",
            "--task",
            "can",
            "-n",
            "2",
            "--seed",
            "11",
            "--workers",
            "2",
            "--quiet",
            "-o",
            str(parallel),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "expert success rate" in result.stdout
    # robosuite's start-up warnings (macro file, robosuite_models, mink) stay out of the output,
    # the workers' included; `keypose --verbose` lets them through.
    assert "robosuite WARNING" not in result.stderr + result.stdout, result.stderr
    with h5py.File(serial, "r") as a, h5py.File(parallel, "r") as b:
        assert sorted(a["data"]) == sorted(b["data"]) == ["demo_0", "demo_1"]
        for name in a["data"]:
            for key in ("actions", "states", "obs/object", "obs/robot0_eef_pos"):
                np.testing.assert_array_equal(a["data"][name][key][()], b["data"][name][key][()])
            assert dict(a["data"][name].attrs)["attempt"] == dict(b["data"][name].attrs)["attempt"]
    # An existing output is never overwritten without --force.
    again = subprocess.run(
        [sys.executable, "-m", "keypose.cli", "demos", "--task", "can", "-n", "1", "-o", str(parallel)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 2 and "exists" in again.stderr


def test_writer_failure_leaves_nothing(tmp_path):
    """An error while writing removes the temporary file and keeps an existing output intact."""
    out = tmp_path / "out.hdf5"
    out.write_bytes(b"previous")
    with pytest.raises(KeyposeError):
        generate("can", 1, seed=0, out=out, workers=1, progress=False, config=ExpertConfig(max_steps=5), max_attempts=1)
    assert out.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.hdf5"]


@pytest.mark.parametrize("task", ["can", "square"])
def test_scripted_demos_load_in_the_labeller(datasets, task):
    """The labeller reads the files; its events line up with the ground truth within a few frames."""
    try:
        import keypose.labelling  # noqa: F401  (needs the compiled core)
        from keypose.sim.accuracy import label_accuracy
    except ImportError as error:
        pytest.skip(f"labeller not importable: {error}")
    report = label_accuracy(datasets[task], task, progress=False)
    assert report.demos == 1 and report.flagged == 0
    rows = report.to_dict()["events"]
    assert rows["grasp"]["n"] == 1 and rows["grasp"]["max"] <= 3
    assert rows["release"]["n"] == 1 and rows["release"]["max"] <= 5
    assert "detach" in rows and "land" in rows
    assert ("interact" in rows) == (task == "square")
    assert "| grasp | 1 |" in report.table()


def test_presets_and_their_checks():
    ph = ExpertConfig.preset("ph", retry_prob=0.5)
    assert ph.hesitation_prob == 0.0 and ph.grasp_side == "pose" and ph.retry_prob == 0.5
    assert ExpertConfig.preset("mh") == ExpertConfig()
    for bad in ({"grasp_side": "left"}, {"tempo": (0.9, 0.5)}, {"pause_scale": -1.0}, {"hesitation_prob": 1.5}):
        with pytest.raises(KeyposeError, match=next(iter(bad))):
            ExpertConfig(**bad)
    with pytest.raises(KeyposeError, match="preset"):
        ExpertConfig.preset("fast")


def test_ph_grasps_each_nut_pose_from_one_side():
    """With grasp_side "pose" every insertion mode reachable for a nut heading is planned from
    the same grasp heading, whatever the expert's random draws; with "mode" (the mh expert)
    some nut headings are grasped from opposite sides depending on the mode: the hidden 180
    degree grasp mode that a policy cannot see."""
    from keypose.sim.expert import SquareExpert
    from keypose.sim.modes import SQUARE_MODES
    from keypose.sim.scene import Scene

    recorder = Recorder("square")
    simenv.reset(recorder.env, 1)
    scene = Scene(recorder.env, "square")
    experts = {
        side: [SquareExpert(scene, np.random.default_rng(s), ExpertConfig(grasp_side=side)) for s in (0, 1)]
        for side in ("mode", "pose")
    }
    mixed = 0
    for yaw in np.radians(np.arange(-180.0, 180.0, 7.5)):
        sides = {}
        for side, pair in experts.items():
            plans = []
            for expert in pair:
                grasps = expert._grasp_headings(yaw)
                if side == "pose":
                    grasps = expert._side_from_pose(yaw, grasps)
                plans.append([expert._plan_turn(yaw, target, grasps) for _, target in SQUARE_MODES.values()])
            assert plans[0] == plans[1]  # a function of the nut pose alone
            sides[side] = {round(p[0], 9) for p in plans[0] if p is not None}
        assert len(sides["pose"]) == 1
        mixed += len(sides["mode"]) > 1
    assert mixed > 0
