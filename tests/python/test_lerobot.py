"""LeRobot datasets: scripted robosuite demos written in both layouts label exactly as their
robomimic twin; column maps (axis-angle, wxyz, a 1-D gripper); the frame rate; labels written
back as a labelled copy that the policy's dataset reads; video frames for the VLM; bad input.

The LeRobot folders are written by tests/python/lerobot_layout.py (pyarrow, following the
published layouts); benchmarks/lerobot_roundtrip.py does the same with the lerobot package's
own writer and loader.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("robosuite")

from keypose.cli import main  # noqa: E402
from keypose.config import preset  # noqa: E402
from keypose.errors import DatasetError  # noqa: E402
from keypose.labelfile import read_labels  # noqa: E402
from keypose.labelling import label  # noqa: E402
from keypose.lerobot import ColumnMap, LeRobotFolder, folder_sha256  # noqa: E402
from keypose.lerobot.labelled_copy import LABEL_FILE, write_labelled_copy  # noqa: E402
from keypose.sim.generate import generate  # noqa: E402
from keypose.workflow import PRIMITIVES  # noqa: E402
from lerobot_layout import read_robomimic, write_lerobot  # noqa: E402


@pytest.fixture(scope="module")
def robomimic(tmp_path_factory) -> Path:
    """Three scripted Square demos in real robosuite."""
    path = tmp_path_factory.mktemp("demos") / "square.hdf5"
    generate("square", 3, seed=11, out=path, workers=1, progress=False)
    return path


@pytest.fixture(scope="module")
def twin(robomimic):
    """The robomimic file's labels."""
    return label(robomimic, task="square", progress=False)


def assert_same_labels(ours, theirs, keypose_tolerance=2e-6):
    """Labels of a LeRobot episode equal those of its robomimic demo, frame for frame (the
    LeRobot copy holds float32 values, hence the tolerance on keypose values)."""
    assert len(ours.demos) == len(theirs.demos)
    for a, b in zip(ours.demos, theirs.demos):
        assert a.name == b.name.replace("demo_", "episode_")
        assert (a.status, a.problems) == (b.status, b.problems)
        assert [(e.primitive, e.frame, e.matched) for e in a.events] == [
            (e.primitive, e.frame, e.matched) for e in b.events
        ]
        for key in ("stage", "keypose_events", "gripper_intervals", "phases"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{a.name}: {key}")
        for key in ("keyposes", "next_keypose", "prev_keypose"):
            np.testing.assert_allclose(a[key], b[key], atol=keypose_tolerance, err_msg=f"{a.name}: {key}")


@pytest.mark.parametrize("version,fixed", [("v2.1", False), ("v3.0", True), ("v3.0", False)])
def test_a_lerobot_twin_labels_like_its_robomimic_file(robomimic, twin, tmp_path, version, fixed):
    root = write_lerobot(robomimic, tmp_path / "ds", version=version, fixed_size_lists=fixed, episodes_per_file=2)
    before = folder_sha256(root)
    ours = label(root, task="square", progress=False)
    assert ours.column_map["eef_pos"] == "observation.robot0_eef_pos"  # the preset its features fit
    assert ours.config == twin.config  # 20 Hz: the preset as it is
    assert_same_labels(ours, twin)
    assert folder_sha256(root) == before


def test_the_frame_rate_follows_the_metadata(robomimic, tmp_path):
    root = write_lerobot(robomimic, tmp_path / "ds", fps=10)
    result = label(root, task="square", progress=False)
    assert result.config.frame_interval == pytest.approx(0.1)
    # the presets' 0.04 s at 20 Hz keeps its ratio to the frame interval
    assert result.config.velocity_interval == pytest.approx(0.08)
    assert result.config.window == preset("square").window
    out = tmp_path / "labels.hdf5"
    assert main(["label", str(root), "-o", str(out), "--quiet"]) == 0
    assert json.loads(read_labels(out)["attrs"]["config"])["velocity_interval"] == pytest.approx(0.08)


def _rewrite_state(root: Path, make_state, rename=None) -> None:
    """Replaces the per-key features by one ``observation.state`` column made by make_state."""
    info = json.loads((root / "meta" / "info.json").read_text())
    for file in sorted((root / "data").glob("**/*.parquet")):
        table = pq.read_table(file)
        columns = {
            n: np.stack(table.column(n).to_numpy(zero_copy_only=False))
            for n in ("observation.robot0_eef_pos", "observation.robot0_eef_quat", "observation.robot0_gripper_qpos")
        }
        state = make_state(columns).astype(np.float32)
        keep = [n for n in table.schema.names if not n.startswith("observation.")]
        table = table.select(keep).append_column(
            "observation.state", pa.FixedSizeListArray.from_arrays(pa.array(state.reshape(-1)), state.shape[1])
        )
        if rename:
            table = table.rename_columns([rename.get(n, n) for n in table.schema.names])
        pq.write_table(table, file)
        width = state.shape[1]
    info["features"] = {n: f for n, f in info["features"].items() if not n.startswith("observation.")}
    info["features"]["observation.state"] = {"dtype": "float32", "shape": [width], "names": None}
    if rename:
        info["features"] = {rename.get(n, n): f for n, f in info["features"].items()}
    (root / "meta" / "info.json").write_text(json.dumps(info))


def test_libero_layout_axis_angle_state(robomimic, twin, tmp_path):
    from scipy.spatial.transform import Rotation

    root = write_lerobot(robomimic, tmp_path / "ds")
    _rewrite_state(
        root,
        lambda c: np.concatenate(
            [
                c["observation.robot0_eef_pos"],
                Rotation.from_quat(c["observation.robot0_eef_quat"]).as_rotvec(),
                c["observation.robot0_gripper_qpos"],
            ],
            axis=1,
        ),
    )
    ours = label(root, task="square", progress=False, column_map="libero")
    # no object state in this layout: the object-aware rules fall back, so compare with the same
    # dataset labelled without its object
    plain = label(
        root,
        task="square",
        progress=False,
        column_map=ColumnMap(
            eef_pos="observation.state[0:3]",
            eef_rot="observation.state[3:6]",
            rotation="axis_angle",
            gripper="observation.state[6:8]",
            gripper_command="action[6]",
        ),
    )
    assert_same_labels(ours, plain, keypose_tolerance=0)
    # the orientation survived the axis-angle round trip: same keyposes as the robomimic file
    # wherever the two agree on the frames
    for a, b in zip(ours.demos, twin.demos):
        if list(a["keypose_events"]) == list(b["keypose_events"]) and [e.frame for e in a.events] == [
            e.frame for e in b.events
        ]:
            np.testing.assert_allclose(a.keyposes[:, 3:9], b.keyposes[:, 3:9], atol=1e-5)


def test_cli_map_entries_wxyz_and_a_one_column_gripper(robomimic, tmp_path):
    root = write_lerobot(robomimic, tmp_path / "ds")
    _rewrite_state(
        root,
        lambda c: np.concatenate(
            [
                c["observation.robot0_eef_quat"][:, [3, 0, 1, 2]],
                c["observation.robot0_eef_pos"],
                # a 1-D gripper signal in millimetres of closure from 80 mm: width = 0.08 - 0.001 * value
                (0.08 - (c["observation.robot0_gripper_qpos"] @ [1.0, -1.0]))[:, None] * 1000.0,
            ],
            axis=1,
        ),
    )
    out = tmp_path / "labels.hdf5"
    args = [
        "label",
        str(root),
        "-o",
        str(out),
        "--quiet",
        "--map",
        "eef_pos=observation.state[4:7]",
        "--map",
        "eef_rot=observation.state[0:4]",
        "--map",
        "rotation=quat_wxyz",
        "--map",
        "gripper=observation.state[7]",
        "--map",
        "gripper_scale=-0.001",
        "--map",
        "gripper_offset=0.08",
        "--map",
        "gripper_command=action[-1]",
    ]
    assert main(args) == 0
    direct = label(robomimic, task="square", progress=False, config=preset("square").replace(object_events=False))
    labels = read_labels(out)
    for demo in direct.demos:
        theirs = labels["demos"][demo.name.replace("demo_", "episode_")]
        assert [e["frame"] for e in theirs["events"]] == [e.frame for e in demo.events], demo.name
        np.testing.assert_allclose(theirs["keyposes"][:, :9], demo.keyposes[:, :9], atol=2e-6)
    assert json.loads(labels["attrs"]["column_map"])["rotation"] == "quat_wxyz"


def test_labelled_copy_holds_per_frame_labels_and_trains(robomimic, twin, tmp_path, capsys, monkeypatch):
    from keypose.policy.dataset import load_policy_dataset

    root = write_lerobot(robomimic, tmp_path / "ds", version="v2.1")
    before = folder_sha256(root)
    copy = tmp_path / "labelled"
    assert main(["label", str(root), "-o", str(copy), "--quiet"]) == 0
    assert folder_sha256(root) == before
    info = json.loads((copy / "meta" / "info.json").read_text())
    assert info["features"]["keypose.next"]["shape"] == [11]
    labels = read_labels(copy / LABEL_FILE)
    for file in sorted((copy / "data").glob("**/*.parquet")):
        table = pq.read_table(file)
        episode = f"episode_{table.column('episode_index')[0].as_py()}"
        demo = labels["demos"][episode]
        np.testing.assert_allclose(
            np.stack(table.column("keypose.next").to_numpy(zero_copy_only=False)), demo["next_keypose"], atol=1e-6
        )
        np.testing.assert_array_equal(table.column("keypose.stage").to_numpy(), demo["stage"])
        events = table.column("keypose.event").to_numpy()
        assert [(int(f), PRIMITIVES[events[f]]) for f in np.flatnonzero(events >= 0)] == [
            (e["frame"], e["primitive"]) for e in demo["events"]
        ]
        source = pq.read_table(root / file.relative_to(copy))
        assert table.select(source.schema.names).equals(source)  # the original columns untouched
    # the policy's dataset reads the copy as it reads the robomimic file and its label file
    ours = load_policy_dataset(copy)
    twin_labels = tmp_path / "twin.hdf5"
    assert main(["label", str(robomimic), "-o", str(twin_labels), "--quiet"]) == 0
    theirs = load_policy_dataset(twin_labels, robomimic)
    assert [n.replace("episode_", "demo_") for n in ours.train] == theirs.train
    for name in ours.train:
        np.testing.assert_allclose(ours.actions[name], theirs.actions[name.replace("episode_", "demo_")], atol=1e-6)
    # and `keypose train policy` trains on it
    from keypose.policy import config

    monkeypatch.setitem(
        config.PRESETS,
        "cpu",
        {
            "model": {"n_layer": 1, "n_head": 2, "n_emb": 16, "p_drop_attn": 0.0},
            "train": {"epochs": 1, "lr": 1e-3, "warmup_steps": 2, "checkpoint_every": 1},
        },
    )
    assert (
        main(
            [
                "train",
                "policy",
                str(copy),
                "--kind",
                "kp",
                "-o",
                str(tmp_path / "kp.ckpt"),
                "--quiet",
                "--device",
                "cpu",
                "--batch-size",
                "64",
            ]
        )
        == 0
    )
    assert "trained kp policy: epoch 1/1" in capsys.readouterr().out
    # labelling again replaces the copy; a folder that is not one is never replaced
    assert main(["label", str(root), "-o", str(copy), "--quiet"]) == 0
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert main(["label", str(root), "-o", str(other), "--quiet"]) == 2
    assert "refusing to replace" in capsys.readouterr().err
    assert (other / "keep.txt").read_text() == "mine"
    with pytest.raises(DatasetError, match="outside the dataset"):
        write_labelled_copy(label(root, task="square", progress=False), root / "inside")


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "damage,message",
    [
        (lambda r: (r / "meta" / "info.json").write_text("{"), "meta/info.json: not readable JSON"),
        (lambda r: _edit_info(r, codebase_version="v1.6"), "codebase_version 'v1.6'"),
        (lambda r: _edit_info(r, fps=0), "fps must be positive"),
        (lambda r: _edit_info(r, features={}), "No preset fits"),
        (lambda r: (r / "meta" / "episodes.jsonl").write_text('{"episode_index": 0}\n'), "episodes.jsonl: line 1"),
    ],
)
def test_bad_folders_name_what_and_where(robomimic, tmp_path, damage, message):
    root = write_lerobot(robomimic, tmp_path / "ds", version="v2.1")
    damage(root)
    with pytest.raises(DatasetError, match=message) as error:
        label(root, task="square", progress=False)
    assert str(root) in str(error.value)


@pytest.mark.parametrize(
    "damage,message",
    [
        (
            lambda r: _lengthen_first_episode(r, 1000),
            r"the data files hold \d+ frames \(frame_index 0..\d+\), the episode metadata says 1\d\d\d frames",
        ),
        (
            lambda r: (r / "data" / "chunk-000" / "episode_000001.parquet").write_bytes(b"PAR1 damaged"),
            "no readable data file holds its frames .*episode_000001.parquet: not a readable parquet file",
        ),
    ],
)
def test_a_damaged_episode_is_flagged_and_the_others_labelled(robomimic, twin, tmp_path, damage, message):
    root = write_lerobot(robomimic, tmp_path / "ds", version="v2.1")
    damage(root)
    result = label(root, task="square", progress=False)
    flagged = [d.name for d in result.demos if not d.ok]
    assert len(flagged) == 1, [d.problems for d in result.demos]
    import re

    assert re.search(message, result[flagged[0]].problems[0]), result[flagged[0]].problems
    for ours, theirs in zip(result.demos, twin.demos):
        if ours.ok:
            assert [e.frame for e in ours.events] == [e.frame for e in theirs.events]


def _lengthen_first_episode(root: Path, extra: int) -> None:
    path = root / "meta" / "episodes.jsonl"
    entries = [json.loads(line) for line in path.read_text().splitlines()]
    entries[0]["length"] += extra
    path.write_text("\n".join(json.dumps(e) for e in entries) + "\n")


def _edit_info(root: Path, **changes) -> None:
    info = json.loads((root / "meta" / "info.json").read_text())
    info.update(changes)
    (root / "meta" / "info.json").write_text(json.dumps(info))


@pytest.mark.parametrize(
    "spec,message",
    [
        ({"eef_pos": "observation.robot0_eef_pos"}, "missing eef_rot, gripper"),
        ({**ColumnMap(eef_pos="a", eef_rot="b", gripper="c").to_dict(), "colour": "red"}, "unknown entry colour"),
        (ColumnMap(eef_pos="observation.nope", eef_rot="b", gripper="c"), "no feature 'observation.nope'"),
        (
            ColumnMap(
                eef_pos="observation.robot0_eef_pos[0:2]",
                eef_rot="observation.robot0_eef_quat",
                gripper="observation.robot0_gripper_qpos",
            ),
            "eef_pos = observation.robot0_eef_pos\\[0:2\\] has 2 entries",
        ),
        (
            ColumnMap(
                eef_pos="observation.robot0_eef_pos",
                eef_rot="observation.robot0_eef_quat",
                rotation="axis_angle",
                gripper="observation.robot0_gripper_qpos",
            ),
            "expected 3 \\(axis_angle\\)",
        ),
        (
            ColumnMap(
                eef_pos="observation.robot0_eef_pos",
                eef_rot="observation.robot0_eef_quat",
                gripper="observation.robot0_gripper_qpos",
                gripper_command="action[9]",
            ),
            "index 9 is outside 'action'",
        ),
        ({"eef_pos": "x[", "eef_rot": "b", "gripper": "c"}, "not a column"),
        ({"eef_pos": "a", "eef_rot": "b", "gripper": "c", "rotation": "euler"}, "rotation must be one of"),
    ],
)
def test_bad_column_maps_are_refused_clearly(robomimic, tmp_path, spec, message):
    root = write_lerobot(robomimic, tmp_path / "ds")
    with pytest.raises(DatasetError, match=message):
        LeRobotFolder(root, spec)


def test_the_reader_backend_is_checked(robomimic, tmp_path):
    import importlib.util

    root = write_lerobot(robomimic, tmp_path / "ds")
    with pytest.raises(DatasetError, match="backend must be one of auto, pyarrow, lerobot"):
        LeRobotFolder(root, backend="pandas")
    if importlib.util.find_spec("lerobot") is None:
        assert LeRobotFolder(root).backend == "pyarrow"
        with pytest.raises(DatasetError, match="needs the lerobot package"):
            LeRobotFolder(root, backend="lerobot")


def test_null_values_and_ragged_lists_are_named(robomimic, tmp_path):
    root = write_lerobot(robomimic, tmp_path / "ds", version="v2.1", fixed_size_lists=False)
    file = sorted((root / "data").glob("**/*.parquet"))[1]
    table = pq.read_table(file)
    values = table.column("observation.robot0_eef_pos").to_pylist()
    values[5] = values[5][:2]
    table = table.set_column(
        table.schema.get_field_index("observation.robot0_eef_pos"),
        "observation.robot0_eef_pos",
        pa.array(values, pa.list_(pa.float32())),
    )
    pq.write_table(table, file)
    with pytest.raises(
        DatasetError, match=r"episode_000001.parquet: observation.robot0_eef_pos: rows hold lists of different lengths"
    ):
        LeRobotFolder(root).read_demo("episode_1")


# ---------------------------------------------------------------- camera frames


def _encode(path: Path, frames: np.ndarray, fps: int) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=fps)
        stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        stream.options = {"qscale": "2"}
        for image in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _tagged_movie(tags: np.ndarray) -> np.ndarray:
    """64 x 64 frames showing ``tags[k]`` in binary: 12 black or white 16-pixel blocks in the
    lower three rows of a 4 x 4 grid (the top row is left for the stamped image number)."""
    bits = (tags[:, None] >> np.arange(12)) & 1
    blocks = np.zeros((len(tags), 4, 4), np.uint8)
    blocks[:, 1:, :] = (255 * bits).reshape(len(tags), 3, 4)
    return np.repeat(np.repeat(blocks, 16, axis=1), 16, axis=2)[..., None].repeat(3, axis=3)


def _read_tag(image) -> int:
    pixels = np.asarray(image.convert("L"), np.float64).reshape(4, 16, 4, 16).mean(axis=(1, 3))
    bits = (pixels[1:, :].reshape(-1) > 128).astype(int)
    return int((bits << np.arange(12)).sum())


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_vlm_frames_are_decoded_from_the_episode_video(robomimic, tmp_path, version):
    pytest.importorskip("av")
    from keypose.vlm.frames import demo_images

    root = write_lerobot(robomimic, tmp_path / "ds", version=version, episodes_per_file=3)
    lengths = [len(e["action"]) for e in read_robomimic(robomimic)]
    tags = [1000 * e + np.arange(n) for e, n in enumerate(lengths)]  # episode and frame
    key = "observation.images.agentview"
    info = json.loads((root / "meta" / "info.json").read_text())
    info["features"][key] = {"dtype": "video", "shape": [64, 64, 3], "names": ["height", "width", "channels"]}
    if version == "v2.1":
        info["video_path"] = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        for episode, tag in enumerate(tags):
            _encode(root / f"videos/chunk-000/{key}/episode_{episode:06d}.mp4", _tagged_movie(tag), 20)
    else:
        # every episode in one video file, one after the other
        info["video_path"] = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
        _encode(root / f"videos/{key}/chunk-000/file-000.mp4", _tagged_movie(np.concatenate(tags)), 20)
        meta = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        table = pq.read_table(meta)
        starts = np.cumsum([0] + lengths)[:-1] / 20.0
        for column, values in (
            ("chunk_index", np.zeros(len(lengths), np.int64)),
            ("file_index", np.zeros(len(lengths), np.int64)),
            ("from_timestamp", starts),
        ):
            table = table.append_column(f"videos/{key}/{column}", pa.array(values))
        pq.write_table(table, meta)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    shown = demo_images(root, "episode_1", fps=2.0, size=64, progress=False)
    assert shown.source == f"dataset camera {key}"
    assert shown.source_fps == 20.0
    assert shown.sampled.frames[:3] == (0, 10, 20)
    assert [_read_tag(image) for image in shown.images] == [1000 + t for t in shown.sampled.frames]


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_every_damaged_file_is_an_error_naming_it_or_a_flagged_episode(robomimic, tmp_path, version):
    """Each file of a LeRobot folder emptied, truncated to half, or with bytes flipped in its
    middle: labelling ends in a DatasetError naming the folder, or labels with the damaged
    episodes flagged; nothing else escapes and the folder is not written to."""
    pristine = write_lerobot(robomimic, tmp_path / "pristine", version=version, episodes_per_file=2)
    files = sorted(p.relative_to(pristine) for p in pristine.rglob("*") if p.is_file())
    assert len(files) >= 4
    for relative in files:
        for damage in ("empty", "half", "flip"):
            root = tmp_path / f"{relative.name}_{damage}"
            shutil.copytree(pristine, root)
            data = (root / relative).read_bytes()
            if damage == "empty":
                data = b""
            elif damage == "half":
                data = data[: len(data) // 2]
            else:
                middle = len(data) // 2
                data = data[:middle] + bytes(b ^ 0xFF for b in data[middle : middle + 64]) + data[middle + 64 :]
            (root / relative).write_bytes(data)
            before = folder_sha256(root)
            try:
                result = label(root, task="square", progress=False)
            except DatasetError as error:
                assert str(root) in str(error), (relative, damage, str(error))
            else:
                assert all(d.ok or d.problems for d in result.demos)
            assert folder_sha256(root) == before, (relative, damage)
            shutil.rmtree(root)
