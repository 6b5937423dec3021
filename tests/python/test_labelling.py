"""The Python API, the label file and the `keypose label` command on real HDF5 files, and the
errors bad input gets."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

import keypose
from keypose import cli
from keypose.config import AUTHORS_REFERENCE
from keypose.robomimic import file_sha256
from keypose.sim.synthetic import make_synthetic_demo, write_synthetic_dataset
from keypose.workflow import shipped_workflow


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("data") / "synthetic.hdf5", n_demos=12, seed=3)


def copy_dataset(source: Path, target: Path) -> Path:
    target.write_bytes(source.read_bytes())
    return target


def test_version_is_the_one_in_version_py():
    text = (Path(keypose.__file__).parent / "_version.py").read_text()
    assert re.search(r'__version__ = "([^"]+)"', text).group(1) == keypose.__version__
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0


def command_switches(actions: np.ndarray) -> tuple[list[int], list[int]]:
    """Frames where the gripper command (last action column) turns closed, and turns open."""
    closed = actions[:, -1] > 0
    change = np.flatnonzero(closed[1:] != closed[:-1]) + 1
    return [int(t) for t in change if closed[t]], [int(t) for t in change if not closed[t]]


def test_label_finds_the_ground_truth_grasp_and_release(dataset):
    result = keypose.label(dataset, task="square", progress=False)
    authors = keypose.label(
        dataset, task="square", progress=False, config=keypose.preset("square", **AUTHORS_REFERENCE)
    )
    assert len(result) == 12
    with h5py.File(dataset, "r") as f:
        for demo, reference in zip(result, authors):
            group = f["data"][demo.name]
            truth = group.attrs
            frames = {e.primitive: e.frame for e in demo.events if e.matched}
            # The default time-aware alignment finds the real grasp, re-grasps included, and
            # the command snap puts grasp and release on the frame the command switched.
            assert frames["grasp"] == int(truth["gt_grasp"][0]), demo.name
            assert frames["release"] == int(truth["gt_release"][0]), demo.name
            closes, opens = command_switches(group["actions"][()])
            assert frames["grasp"] in closes and frames["release"] in opens, demo.name
            # The authors' labeller puts both on the last frame before the fingers move, which
            # on these demos is the frame the command switched; a missed grasp (closing on
            # nothing, reopened at once with the arm still) is dropped by its correction rule.
            reference_frames = {e.primitive: e.frame for e in reference.events if e.matched}
            assert reference_frames["grasp"] == frames["grasp"], demo.name
            assert reference_frames["release"] == frames["release"], demo.name
            if len(truth["gt_missed_grasp"]):
                assert demo.ok and any("closed on nothing" in n for n in demo.notes)


def test_label_file_round_trip_and_input_untouched(dataset, tmp_path):
    before = file_sha256(dataset)
    result = keypose.label(dataset, task="square", progress=False)
    out = keypose.write_labels(result, tmp_path / "labels.hdf5")
    assert file_sha256(dataset) == before
    stored = keypose.read_labels(out)
    assert stored["attrs"]["source_sha256"] == before
    assert stored["config"]["window"] == 41
    assert stored["config"]["velocity_interval"] == pytest.approx(0.04)
    assert stored["workflow"]["meta"]["task"] == "square"
    assert list(stored["demos"]) == [d.name for d in result]
    for demo in result:
        s = stored["demos"][demo.name]
        assert s["status"] == demo.status
        np.testing.assert_array_equal(s["keyposes"], demo.keyposes)
        np.testing.assert_array_equal(s["next_keypose"], demo["next_keypose"])
        assert [e["frame"] for e in s["events"]] == [e.frame for e in demo.events]
        assert [e["edge"] for e in s["events"]] == [e.edge for e in demo.events]
    low, high = result.normaliser()
    np.testing.assert_array_equal(stored["normaliser"]["low"], low)
    # No temporary file is left behind.
    assert [p.name for p in tmp_path.iterdir()] == ["labels.hdf5"]


def test_writer_refuses_to_overwrite_the_input(dataset, tmp_path):
    copy = copy_dataset(dataset, tmp_path / "copy.hdf5")
    result = keypose.label(copy, progress=False)
    with pytest.raises(keypose.DatasetError, match="over the input"):
        keypose.write_labels(result, copy)


def test_cli_label_prints_summary_and_writes_file(dataset, tmp_path, capsys):
    out = tmp_path / "cli.hdf5"
    status = cli.main(["label", str(dataset), "--task", "square", "-o", str(out), "--quiet", "--set", "window=51"])
    assert status == 0
    printed = capsys.readouterr().out
    assert "labelled 12 demos" in printed
    assert re.search(r"grasp\s+\d+\s+12", printed)
    assert keypose.read_labels(out)["config"]["window"] == 51


def test_cli_reference_mode_uses_the_authors_rules(dataset, tmp_path, capsys):
    out = tmp_path / "reference.hdf5"
    assert cli.main(["label", str(dataset), "--reference", "-o", str(out), "--quiet"]) == 0
    stored = keypose.read_labels(out)
    assert stored["config"]["rules"] == "authors"
    # Only grasps and releases are keyposes in the authors' labeller; the file says which.
    demo = next(iter(stored["demos"].values()))
    kinds = [demo["events"][i]["primitive"] for i in demo["keypose_events"]]
    assert kinds == ["grasp", "release"]


def test_cli_auto_mode(dataset, tmp_path, capsys):
    out = tmp_path / "auto.hdf5"
    assert cli.main(["label", str(dataset), "--workflow", "auto", "-o", str(out), "--quiet"]) == 0
    stored = keypose.read_labels(out)
    assert stored["workflow"] is None
    primitives = {e["primitive"] for d in stored["demos"].values() for e in d["events"]}
    assert primitives == {"grasp", "release"}


def test_cli_exits_non_zero_when_no_demo_is_labelled(dataset, tmp_path, capsys):
    import h5py

    broken = copy_dataset(dataset, tmp_path / "no_eef.hdf5")
    with h5py.File(broken, "r+") as f:
        for demo in f["data"].values():
            del demo["obs/robot0_eef_pos"]
    out = tmp_path / "labels.hdf5"
    assert cli.main(["label", str(broken), "-o", str(out), "--quiet"]) == 1
    captured = capsys.readouterr()
    assert "0 ok, 12 flagged" in captured.out and "robot0_eef_pos" in captured.out
    assert "no demo" in captured.err and "could be labelled" in captured.err
    assert out.is_file()  # written, with each demo's reason
    with pytest.raises(SystemExit):
        cli.main(["label", "--help"])
    assert "exit status: 0 when at least one demo was labelled; 1 when none" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--set", "windw=3"], "unknown parameter"),
        (["--set", "window=-1"], "window must be >= 1"),
        (["--workflow", "/nonexistent/wf.json"], "cannot read workflow file"),
    ],
)
def test_cli_errors_are_one_line(dataset, tmp_path, capsys, args, message):
    status = cli.main(["label", str(dataset), "-o", str(tmp_path / "x.hdf5"), "--quiet", *args])
    assert status == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "x.hdf5").exists()


def test_corrupt_and_truncated_files_are_clear_errors(dataset, tmp_path):
    garbage = tmp_path / "garbage.hdf5"
    garbage.write_bytes(b"not an hdf5 file at all")
    with pytest.raises(keypose.DatasetError, match="not a readable HDF5 file"):
        keypose.label(garbage, progress=False)
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(dataset.read_bytes()[: dataset.stat().st_size // 3])
    with pytest.raises(keypose.DatasetError):
        keypose.label(truncated, progress=False)
    with pytest.raises(keypose.DatasetError, match="no such file"):
        keypose.label(tmp_path / "missing.hdf5", progress=False)
    empty = tmp_path / "empty.hdf5"
    with h5py.File(empty, "w") as f:
        f.create_group("data")
    with pytest.raises(keypose.DatasetError, match="no demo_N groups"):
        keypose.label(empty, progress=False)


def test_bad_demos_are_flagged_and_the_rest_labelled(dataset, tmp_path):
    broken = copy_dataset(dataset, tmp_path / "broken.hdf5")
    with h5py.File(broken, "a") as f:
        del f["data/demo_1/obs/robot0_eef_quat"]
        pos = f["data/demo_2/obs/robot0_eef_pos"]
        del f["data/demo_2/obs/robot0_eef_pos"]
        f["data/demo_2/obs/robot0_eef_pos"] = np.zeros((10, 2))
        values = f["data/demo_3/obs/robot0_eef_pos"][()]
        values[17, 1] = np.nan
        f["data/demo_3/obs/robot0_eef_pos"][...] = values
        del pos
    result = keypose.label(broken, progress=False)
    problems = {d.name: d.problems for d in result.flagged}
    assert "missing 'obs/robot0_eef_quat'" in problems["demo_1"][0]
    assert "has shape (10, 2), expected (T, 3)" in problems["demo_2"][0]
    assert problems["demo_3"] == ["non-finite eef_pos at frame 17"]
    assert result["demo_0"].ok and result["demo_4"].ok
    summary = result.summary()
    assert "flagged demo_3: non-finite eef_pos at frame 17" in summary


def test_edge_case_demos_never_crash():
    rng = np.random.default_rng(0)
    base = make_synthetic_demo(rng)
    cases = {
        "empty": {k: v[:0] for k, v in base.items() if k in ("eef_pos", "eef_quat", "gripper_qpos")},
        "one frame": {k: base[k][:1] for k in ("eef_pos", "eef_quat", "gripper_qpos")},
        "inf": {
            **{k: base[k] for k in ("eef_pos", "eef_quat")},
            "gripper_qpos": np.where(np.arange(len(base["eef_pos"]))[:, None] == 5, np.inf, base["gripper_qpos"]),
        },
        "zero quaternion": {
            **{k: base[k] for k in ("eef_pos", "gripper_qpos")},
            "eef_quat": np.zeros_like(base["eef_quat"]),
        },
        "length mismatch": {
            "eef_pos": base["eef_pos"],
            "eef_quat": base["eef_quat"][:-3],
            "gripper_qpos": base["gripper_qpos"],
        },
    }
    result = keypose.label_arrays(list(cases.values()), names=list(cases))
    reasons = {d.name: d.problems[0] for d in result}
    assert reasons["empty"] == "empty demo (0 frames)"
    assert reasons["inf"] == "non-finite gripper_qpos at frame 5"
    assert reasons["zero quaternion"] == "zero eef_quat at frame 0"
    assert "eef_quat has" in reasons["length mismatch"]
    # One frame is labelled, but nothing can happen in it.
    assert "no closing interval fits it" in reasons["one frame"]


def test_wrong_shapes_name_the_demo_and_key():
    rng = np.random.default_rng(1)
    demo = make_synthetic_demo(rng)
    bad = {**demo, "gripper_qpos": demo["gripper_qpos"][:, :1]}
    with pytest.raises(ValueError, match=r"demos\[1\]: gripper_qpos must have shape \(T, 2\)"):
        keypose.label_arrays([demo, bad])
    with pytest.raises(KeyError, match="missing 'eef_pos'"):
        keypose.label_arrays([{"eef_quat": demo["eef_quat"]}])


def test_more_workflow_events_than_gripper_intervals_are_reported():
    rng = np.random.default_rng(2)
    demo = make_synthetic_demo(rng, kind="pick_place")
    document = json.loads(keypose.shipped_workflow("square").to_json())
    document["subtask3"] = {
        "interaction": {"connections": [[["robot", "nut"], "grasp", 280], [["robot", "nut"], "release", 290]]}
    }
    workflow = keypose.Workflow.from_document(document)
    ordinal = keypose.preset("square", matching="ordinal")
    for config, wording in ((None, "fits it"), (ordinal, "left")):
        labels = keypose.label_arrays([demo], workflow=workflow, config=config).demos[0]
        assert not labels.ok
        assert f"grasp #2: no closing interval {wording}" in labels.problems
        assert f"release #2: no opening interval {wording}" in labels.problems
        unmatched = [e for e in labels.events if not e.matched]
        assert [e.primitive for e in unmatched] == ["grasp", "release"]


@pytest.mark.parametrize(
    "document, message",
    [
        ({}, "no subtasks"),
        ([], "expected a JSON object"),
        ({"subtask1": {"interaction": {"connections": [[["robot", "can"], "lift", 3]]}}}, "unknown primitive 'lift'"),
        (
            {"subtask1": {"interaction": {"connections": [[["robot"], "grasp", 3]]}}},
            "the edge must be two entity names",
        ),
        ({"subtask1": {"interaction": {"connections": [[["a", "b"], "grasp", -4]]}}}, "non-negative integer"),
        (
            {"subtask1": {"interaction": {"connections": [[["a", "b"], "grasp", 9], [["a", "b"], "release", 4]]}}},
            "events out of order",
        ),
        ({"subtask2": {}}, "numbered 1..1"),
        ({"subtask1": {"approach": {}}}, "unknown phase"),
        (
            {
                "meta": {"reference_length": 10},
                "subtask1": {"interaction": {"connections": [[["a", "b"], "grasp", 12]]}},
            },
            "outside the reference demo",
        ),
        ({"subtask1": {"interaction": {"connections": []}}}, "workflow has no events"),
    ],
)
def test_workflow_validation(document, message):
    with pytest.raises(keypose.WorkflowError, match=re.escape(message)):
        keypose.Workflow.from_document(document)


def test_workflow_aliases_and_order():
    workflow = keypose.Workflow.from_document(
        {
            "subtask1": {
                "interaction": {"connections": [[["robot", "hook"], "grasp", 2], [["hook", "rack"], "attach_hang", 5]]},
                "result": {"connections": [[["hook", "rack"], "attach_drop", 6]]},
            }
        }
    )
    assert [e.primitive for e in workflow.events] == ["grasp", "interact", "land"]
    assert workflow.core_events() == [(0, 0, 2, True), (3, 0, 5, True), (4, 0, 6, False)]


def test_shipped_workflows_parse():
    for task in ("can", "square"):
        workflow = keypose.shipped_workflow(task)
        assert workflow.task == task and workflow.reference_length > 0
    with pytest.raises(keypose.WorkflowError, match="no shipped workflow"):
        keypose.shipped_workflow("tool_hang")


def test_presets_reproduce_the_authors_parameters():
    can = keypose.preset("can")
    assert (can.window, can.theta, can.velocity_interval) == (61, (0.03, 0.07, 0.04), 0.04)
    square = keypose.preset("square")
    assert (square.window, square.theta) == (41, (0.035, 0.015, 0.03))
    assert keypose.preset("tool_hang").window == 81
    assert keypose.preset("custom").velocity_interval == 0.05
    with pytest.raises(keypose.ConfigError, match="unknown task preset"):
        keypose.preset("lift")


@pytest.mark.parametrize(
    "override, message",
    [
        ({"onset_window": 0}, "onset_window must be >= 1 frame, got 0"),
        ({"frame_interval": 0.0}, "frame_interval must be > 0 s, got 0.0"),
        ({"onset_speed": -0.01}, "onset_speed must be >= 0, got -0.01"),
    ],
)
def test_onset_parameters_are_validated(override, message):
    with pytest.raises(keypose.ConfigError, match=re.escape(message)):
        keypose.preset("square", **override)


def test_r6d_matches_an_independent_numpy_formula():
    rng = np.random.default_rng(5)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    # Columns 0 and 1 of the rotation matrix of a unit quaternion, written out.
    col0 = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=1)
    col1 = np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], axis=1)
    np.testing.assert_allclose(keypose.quat_to_r6d(q), np.concatenate([col0, col1], axis=1), atol=1e-12)
    back = keypose.r6d_to_quat(keypose.quat_to_r6d(q))
    np.testing.assert_allclose(back, q * np.sign(q[:, 3:4]), atol=1e-10)
    assert keypose.quat_to_r6d(q.reshape(5, 10, 4)).shape == (5, 10, 6)


def test_outputs_leave_no_partial_file_on_failure(tmp_path, monkeypatch):
    rng = np.random.default_rng(7)
    result = keypose.label_arrays([make_synthetic_demo(rng)])
    target = tmp_path / "labels.hdf5"
    target.write_bytes(b"previous content")

    def explode(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr("keypose.labelfile._write", explode)
    with pytest.raises(RuntimeError, match="disk full"):
        keypose.write_labels(result, target)
    assert target.read_bytes() == b"previous content"
    assert sorted(os.listdir(tmp_path)) == ["labels.hdf5"]


def test_detach_at_onset_follows_the_lift_the_authors_rule_is_early():
    rng = np.random.default_rng(23)
    workflow = shipped_workflow("can")
    authors = keypose.preset("can", detach_at_onset=False)
    onset_errors, authors_errors = [], []
    for kind in ("pick_place", "hesitant", "correction") * 4:
        demo = make_synthetic_demo(rng, kind=kind)
        lift = int(demo["gt_detach"][0])
        for config, errors in ((keypose.preset("can"), onset_errors), (authors, authors_errors)):
            labels = keypose.label_arrays([demo], workflow=workflow, config=config).demos[0]
            errors.append(next(e.frame for e in labels.events if e.primitive == "detach") - lift)
    # The min-jerk lift passes 0.015 m/s within a few frames of its start.
    assert all(0 <= e <= 3 for e in onset_errors), onset_errors
    assert np.mean(np.abs(authors_errors)) > np.mean(np.abs(onset_errors)) + 2, authors_errors


def gripper_demo(width: np.ndarray, command: np.ndarray) -> dict:
    n = len(width)
    return {
        "eef_pos": np.linspace([0.0, 0.0, 0.9], [0.1, 0.0, 1.0], n),
        "eef_quat": np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        "gripper_qpos": np.stack([width / 2, -width / 2], axis=1),
        "gripper_command": command,
    }


def test_flag_reasons_are_true():
    n = 220
    # Starts holding a can (0.044 m wide, command closed) and releases it at frame 150.
    width = np.where(np.arange(n) < 151, 0.044, 0.08)
    width[151:161] = np.linspace(0.044, 0.08, 10)
    release_only = gripper_demo(width, np.where(np.arange(n) < 150, 1.0, -1.0))
    closed = gripper_demo(np.full(n, 0.044), np.ones(n))
    # Closes and reopens within 11 frames with the arm still: a correction.
    width = np.full(n, 0.08)
    width[101:116] = np.concatenate([np.linspace(0.074, 0.05, 5), np.full(5, 0.05), np.linspace(0.056, 0.08, 5)])
    corrected = gripper_demo(width, np.where((np.arange(n) >= 100) & (np.arange(n) < 110), 1.0, -1.0))
    corrected["eef_pos"] = np.tile([0.0, 0.0, 0.9], (n, 1))
    result = keypose.label_arrays(
        [release_only, closed, corrected], workflow="auto", names=["release_only", "closed", "corrected"]
    )
    assert [(e.primitive, e.frame) for e in result["release_only"].events] == [("release", 150)]
    assert result["release_only"].ok
    assert result["closed"].problems == ["gripper never opens or closes (constant, closed)"]
    assert result["corrected"].problems == [
        "no gripper interval kept: the fingers move, but the labeller dropped 1 close-open pair taken for a correction"
    ]


def test_label_files_of_format_1_are_read(dataset, tmp_path):
    """Version 1 kept one group per demo; a file in that layout, made here from what the
    current writer stores, reads back the same."""
    current = tmp_path / "labels.hdf5"
    keypose.write_labels(keypose.label(dataset, task="square", progress=False), current)
    stored = keypose.read_labels(current)
    old = tmp_path / "labels_v1.hdf5"
    with h5py.File(current, "r") as src, h5py.File(old, "w") as f:
        for key, value in src.attrs.items():
            f.attrs[key] = value
        f.attrs["format_version"] = 1
        src.copy("normaliser", f)
        data = f.create_group("data")
        for name, demo in stored["demos"].items():
            g = data.create_group(name)
            for key in ("status", "problems", "notes", "num_frames"):
                g.attrs[key] = json.dumps(demo[key]) if key in ("problems", "notes") else demo[key]
            events = demo["events"]
            g["event_type"] = [e["primitive"] for e in events]
            g["event_edge"] = [list(e["edge"]) for e in events]
            g["event_frame"] = [e["frame"] for e in events]
            g["event_source_frame"] = [e["source_frame"] for e in events]
            g["event_matched"] = [e["matched"] for e in events]
            for key, value in demo.items():
                if isinstance(value, np.ndarray) and key != "keypose_events":
                    g[key] = value
    legacy = keypose.read_labels(old)
    assert legacy["demos"].keys() == stored["demos"].keys()
    for name, demo in stored["demos"].items():
        assert legacy["demos"][name]["events"] == demo["events"]
        for key, value in demo.items():
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(legacy["demos"][name][key], value, err_msg=key)


@pytest.mark.parametrize(
    "override, message",
    [
        ("window=1.5", "window must be a whole number, got 1.5"),
        ("window=abc", "window must be a whole number, got 'abc'"),
        ("window=2**40", "window must be a whole number, got '2**40'"),
        ("window=1099511627776", "window must be below 2**31 in size"),
        ("window=true", "window must be a whole number, got True"),
        ("window=40", "window must be odd"),
        ('theta="x"', "theta must be 3 finite numbers"),
        ("theta=3", "theta must be 3 finite numbers"),
        ("theta=[[0.1],0.1,0.1]", "theta must be 3 finite numbers"),
        ("theta=[1e999,0.1,0.1]", "theta must be 3 finite numbers"),
        ("min_segment=100000000000000000000", "min_segment must be below 2**31 in size"),
        ("merge_hiccups=yes", "merge_hiccups must be true or false, got 'yes'"),
        ("polyorder=7", "polyorder must be below the window, got 7 for window 5"),
    ],
)
def test_bad_overrides_are_clear_errors(dataset, tmp_path, capsys, override, message):
    out = tmp_path / "never.hdf5"
    extra = ["--set", "window=5"] if override.startswith("polyorder") else []
    assert cli.main(["label", str(dataset), "-o", str(out), "--quiet", *extra, "--set", override]) == 2
    error = capsys.readouterr().err
    assert message in error and "Traceback" not in error, error
    assert not out.exists()


def test_odd_members_of_data_are_flagged_not_skipped(dataset, tmp_path):
    copy = copy_dataset(dataset, tmp_path / "odd.hdf5")
    with h5py.File(copy, "a") as f:
        del f["data/demo_1"]
        f["data/demo_1"] = np.zeros(3)  # a demo stored as a dataset
        f.copy("data/demo_0", "data/demo_x")  # a group that is not named demo_N
    result = keypose.label(copy, progress=False)
    problems = {d.name: d.problems for d in result.flagged}
    assert problems == {
        "demo_1": ["demo_1 is a dataset, not a group of arrays"],
        "demo_x": ["data/demo_x is not named demo_N, so it is not read as a demo (rename it to label it)"],
    }
    assert len(result) == 13


@pytest.mark.parametrize(
    "content, message",
    [
        (
            b'{"subtask1": {"interaction": {"connections": [[["a", "b"], "grasp", ' + b"9" * 5000 + b"]]}}}",
            "unreadable JSON",
        ),
        (b"[" * 10000 + b"]" * 10000, "JSON nested too deeply"),
        (b'{"subtask1": \xff}', "not UTF-8 text (byte 13)"),
    ],
)
def test_unreadable_workflow_files_are_clear_errors(tmp_path, content, message):
    path = tmp_path / "workflow.json"
    path.write_bytes(content)
    with pytest.raises(keypose.WorkflowError, match=re.escape(message)):
        keypose.Workflow.load(path)


def test_values_no_robot_produces_flag_the_demo(tmp_path):
    demo = make_synthetic_demo(np.random.default_rng(1), kind="pick_place")
    base = {k: demo[k] for k in ("eef_pos", "eef_quat", "gripper_qpos", "gripper_command")}
    far = {**base, "eef_pos": base["eef_pos"].copy()}
    far["eef_pos"][5] = 1e300
    long = {**base, "eef_quat": base["eef_quat"].copy()}
    long["eef_quat"][7] *= 1e300
    result = keypose.label_arrays([far, long, base], workflow="auto")
    assert [d.problems for d in result] == [
        ["eef_pos at frame 5 is beyond 1 km: not a position in metres"],
        ["eef_quat at frame 7 has norm inf: not a rotation quaternion"],
        [],
    ]
    with pytest.raises(keypose.KeyposeError, match="'eef_pos' holds complex numbers"):
        keypose.label_arrays([{**base, "eef_pos": base["eef_pos"] + 0.5j}])


def test_damaged_label_files_are_clear_errors(dataset, tmp_path):
    good = tmp_path / "labels.hdf5"
    keypose.write_labels(keypose.label(dataset, progress=False), good)
    for part in ("demos/status", "arrays/keyposes_shape", "demos"):
        damaged = copy_dataset(good, tmp_path / f"damaged_{part.replace('/', '_')}.hdf5")
        with h5py.File(damaged, "a") as f:
            del f[part]
        with pytest.raises(keypose.DatasetError, match="an incomplete or damaged label file"):
            keypose.read_labels(damaged)


def test_the_python_configuration_is_the_cores():
    """Every field of LabelConfig is a field of the C++ configuration, with its default, and
    the enum choices and primitive names come from the core."""
    import dataclasses

    from keypose import _core
    from keypose.config import MATCHING_MODES, RULES, LabelConfig
    from keypose.workflow import PRIMITIVES

    defaults = _core.label_config_defaults()
    fields = {f.name for f in dataclasses.fields(LabelConfig)} - {"preset"}
    assert fields == set(defaults)
    config = LabelConfig().to_dict()
    for name, value in defaults.items():
        assert config[name] == (list(value) if isinstance(value, tuple) else value), name
    assert RULES == ("keypose", "authors") and MATCHING_MODES == ("ordinal", "aligned")
    assert PRIMITIVES == ("grasp", "release", "detach", "interact", "land")
    # the binding refuses a dict with a field too many or too few
    with pytest.raises(KeyError, match="unknown parameter 'colour'"):
        _core.label_demos([], None, 0, {**config, "colour": 1}, 1)
    del config["window"]
    with pytest.raises(KeyError, match="missing 'window'"):
        _core.label_demos([], None, 0, config, 1)


def test_vector_layouts_are_the_cores():
    """keypose.layout against the labeller's own output: a labelled keypose holds the hand's
    position, the 6-D rotation of its quaternion and the finger joints at the layout's slices,
    and the observation slices follow the keys' widths."""
    from keypose import _core, layout
    from keypose.geometry import quat_to_r6d

    assert layout.KEYPOSE_DIM == _core.KEYPOSE_DIM == 11
    assert (layout.POS, layout.R6D, layout.FINGERS) == (slice(0, 3), slice(3, 9), slice(9, 11))
    assert layout.OBS_DIM == 23 and layout.EEF_QUAT == slice(17, 21) and layout.OBJECT_Z == 9
    starts = [s.start for s in layout.OBS_SLICES.values()]
    assert starts == [0, 14, 17, 21] and layout.OBS_SLICES["robot0_gripper_qpos"].stop == layout.OBS_DIM
    demo = make_synthetic_demo(np.random.default_rng(4), kind="pick_place")
    labels = keypose.label_arrays([demo], progress=False).demos[0]
    frame = labels.events[0].frame
    kp = labels.keyposes[0]
    np.testing.assert_allclose(kp[layout.POS], demo["eef_pos"][frame])
    np.testing.assert_allclose(kp[layout.R6D], quat_to_r6d(demo["eef_quat"][frame]), atol=1e-12)
    np.testing.assert_allclose(kp[layout.FINGERS], demo["gripper_qpos"][frame])
