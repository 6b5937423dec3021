"""Raw robosuite recordings of real people (tests/fixtures/robosuite_human): converted by
`keypose convert robosuite`, then labelled. The expected frames are those the fixture's README
measured from the replayed contacts (frames of the full recordings)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import h5py
import numpy as np
import pytest

import keypose
import oracle
from keypose import cli
from keypose.errors import DatasetError
from keypose.sim.convert import convert_robosuite, parse_segment
from keypose.workflow import shipped_workflow

HUMAN = Path(__file__).resolve().parents[1] / "fixtures" / "robosuite_human"
#: Per recording: replay environment, the square nut's or the can's segment start, and the
#: README's frames of that object (close command, lift-off, open command, landing).
RECORDINGS = {
    "nut": (
        "nut-assembly-panda.hdf5",
        "NutAssemblySquare",
        "square",
        450,
        {"grasp": 692, "detach": 734, "release": 1019, "land": 1026},
    ),
    "can": (
        "pick-place-panda.hdf5",
        "PickPlaceCan",
        "can",
        1100,
        {"grasp": 1283, "detach": 1299, "release": 1463, "land": 1472},
    ),
}
#: The issue's tolerances (frames): grasp, release and land within 1, detach within 2.
TOLERANCE = {"grasp": 1, "detach": 2, "release": 1, "land": 1}


def recording(name: str) -> Path:
    path = HUMAN / RECORDINGS[name][0]
    assert path.is_file(), f"the human recording {path} is missing (tests/fixtures is part of the repository)"
    return path


@pytest.fixture(scope="module")
def converted(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("human")
    out = {}
    for name, (_, env, _, start, _) in RECORDINGS.items():
        raw = recording(name)
        digest = hashlib.sha256(raw.read_bytes()).hexdigest()
        out[name, "full"] = convert_robosuite(raw, folder / f"{name}_full.hdf5", env_name=env, progress=False)
        out[name, "segment"] = convert_robosuite(
            raw, folder / f"{name}_segment.hdf5", env_name=env, segment=(start, None), progress=False
        )
        assert hashlib.sha256(raw.read_bytes()).hexdigest() == digest  # the input is untouched
    return out


def test_converted_file_is_a_robomimic_dataset(converted):
    path = converted["can", "segment"]
    with h5py.File(path, "r") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        assert env_args["env_name"] == "PickPlaceCan"
        assert env_args["converted_from"]["env"] == "PickPlace"
        assert env_args["converted_from"]["segment"] == [1100, None]
        demo = f["data/demo_0"]
        n = demo.attrs["num_samples"]
        assert n == 1482 - 1100
        for key in (
            "robot0_eef_pos",
            "robot0_eef_quat",
            "robot0_eef_quat_site",
            "robot0_gripper_qpos",
            "robot0_joint_pos",
            "object",
        ):
            assert demo[f"obs/{key}"].shape[0] == n, key
        assert demo["obs/object"].shape == (n, 14)
        with h5py.File(recording("can"), "r") as raw:
            np.testing.assert_array_equal(demo["actions"][()], raw["data/demo_1/actions"][1100:])
        absolute = demo["actions_abs10"][()]
        # The absolute action of a step is the grip-site pose of the next recorded frame.
        np.testing.assert_allclose(absolute[:-1, :3], demo["obs/robot0_eef_pos"][1:])
        np.testing.assert_array_equal(absolute[:, 9], demo["actions"][:, -1])


@pytest.mark.parametrize("name", list(RECORDINGS))
def test_single_object_segments_label_on_the_contacts(converted, name):
    _, _, task, start, truth = RECORDINGS[name]
    labels = keypose.label(converted[name, "segment"], task=task, progress=False).demos[0]
    assert labels.ok, labels.problems
    frames = {e.primitive: e.frame + start for e in labels.events}
    for primitive, frame in truth.items():
        assert abs(frames[primitive] - frame) <= TOLERANCE[primitive], (primitive, frames[primitive], frame)
    if name == "nut":
        # Within 10 frames of the first nut-peg contact (863) or of the peg entering the hole
        # (933), through a slow, tilted alignment.
        assert min(abs(frames["interact"] - 863), abs(frames["interact"] - 933)) <= 10, frames


def test_slow_alignment_interact_without_object_state(converted):
    """Without the object's state the hand rule puts the nut's interact at the final descent
    (996); the slow-alignment option moves it to the start of the person's slow alignment,
    within 10 frames of the first nut-peg contact (863)."""
    start = RECORDINGS["nut"][3]
    frames = {}
    for option in (False, True):
        config = keypose.preset("square", object_events=False, interact_at_slow_alignment=option)
        labels = keypose.label(converted["nut", "segment"], config=config, progress=False).demos[0]
        frames[option] = {e.primitive: e.frame + start for e in labels.events}["interact"]
    assert abs(frames[True] - 863) <= 10, frames
    assert frames[False] - 863 > 100, frames
    # The test suite's independent labeller (tests/python/oracle.py) agrees on this demo, the
    # one here with a slow alignment.
    with h5py.File(converted["nut", "segment"], "r") as f:
        d = f["data/demo_0"]
        demo = {
            "eef_pos": d["obs/robot0_eef_pos"][()],
            "eef_quat": d["obs/robot0_eef_quat"][()],
            "gripper_qpos": d["obs/robot0_gripper_qpos"][()],
            "gripper_command": d["actions"][:, -1],
        }
    config = keypose.preset("square", interact_at_slow_alignment=True)
    workflow = shipped_workflow("square")
    labels = keypose.label_arrays([demo], config=config, workflow=workflow).demos[0]
    events = [(e.primitive, e.subtask, e.frame) for e in workflow.events]
    ref = oracle.oracle_label_demo(demo, config.to_dict(), events, workflow.reference_length)
    got = [int(f) for f in labels.arrays["event_frames"]]
    assert got == [int(f) for f in ref["event_frames"]]
    assert got[2] + start == frames[True]  # grasp, detach, interact: the slow-alignment frame


@pytest.mark.parametrize("name", list(RECORDINGS))
def test_full_recordings_are_flagged_and_auto_mode_finds_each_cycle(converted, name):
    _, _, task, _, _ = RECORDINGS[name]
    labels = keypose.label(converted[name, "full"], task=task, progress=False).demos[0]
    assert not labels.ok
    assert any(p.startswith("more objects handled than the workflow describes") for p in labels.problems)
    auto = keypose.label(converted[name, "full"], task=task, workflow="auto", progress=False).demos[0]
    kinds = [e.primitive for e in auto.events]
    # Four objects picked and placed; two nuts (the re-grip between them is a correction).
    cycles = {"can": 4, "nut": 2}[name]
    assert kinds == ["grasp", "release"] * cycles, kinds


def test_replay_in_a_model_of_another_layout_is_a_clear_error(tmp_path):
    out = tmp_path / "wrong.hdf5"
    with pytest.raises(DatasetError, match=r"needs \(45,\).*pick an environment with its layout"):
        convert_robosuite(recording("can"), out, env_name="NutAssemblySquare", progress=False)
    assert not out.exists() and not list(tmp_path.iterdir())  # no file, no temporary left


def test_cli_convert_and_segment_syntax(tmp_path, capsys):
    out = tmp_path / "nut.hdf5"
    assert (
        cli.main(
            [
                "convert",
                "robosuite",
                str(recording("nut")),
                "--env",
                "NutAssemblySquare",
                "--segment",
                "1000:1036",
                "-o",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    with h5py.File(out, "r") as f:
        assert f["data/demo_0"].attrs["num_samples"] == 36
    assert parse_segment(":20") == (0, 20) and parse_segment("5:") == (5, None)
    for bad in ("5", "7:3", "a:b", "-1:4"):
        with pytest.raises(DatasetError, match="START:END"):
            parse_segment(bad)


def test_a_recorded_model_with_another_joint_layout_is_refused(tmp_path):
    """A recording that carries its model_file: replayed when its joint types come in the
    replay model's order (renamed joints are listed), refused naming the joint when not."""
    import re

    from keypose.sim import env as simenv
    from keypose.sim.convert import recorded_joints

    env = simenv._make(
        "PickPlaceCan",
        {
            "robots": ["Panda"],
            "has_renderer": False,
            "has_offscreen_renderer": False,
            "use_camera_obs": False,
            "ignore_done": True,
            "hard_reset": False,
        },
        seed=0,
    )
    xml = env.sim.model.get_xml()
    assert len(recorded_joints(xml, "x")) == env.sim.model.njnt

    def with_model(model_xml: str, name: str) -> Path:
        raw = tmp_path / name
        raw.write_bytes(recording("can").read_bytes())
        with h5py.File(raw, "r+") as f:
            for demo in f["data"]:
                f["data"][demo].attrs["model_file"] = model_xml
        return raw

    first_joint = re.search(r'<joint name="([^"]+)"', xml).group(1)
    renamed = xml.replace(f'name="{first_joint}"', 'name="an_old_name"', 1)
    out = convert_robosuite(
        with_model(renamed, "renamed.hdf5"),
        tmp_path / "ok.hdf5",
        env_name="PickPlaceCan",
        segment=(1100, 1110),
        progress=False,
    )
    with h5py.File(out, "r") as f:
        notes = json.loads(f["data/demo_0"].attrs["renamed_joints"])
    assert notes == [f"joint 0: recorded 'an_old_name', replayed '{first_joint}'"]

    slid = xml.replace(f'name="{first_joint}"', f'name="{first_joint}" type="slide"', 1)
    with pytest.raises(
        DatasetError, match=f"joint 0 is '{first_joint}' \\(slide\\) there and '{first_joint}' \\(hinge\\) here"
    ):
        convert_robosuite(
            with_model(slid, "slid.hdf5"),
            tmp_path / "bad.hdf5",
            env_name="PickPlaceCan",
            segment=(1100, 1110),
            progress=False,
        )
    assert not (tmp_path / "bad.hdf5").exists()
