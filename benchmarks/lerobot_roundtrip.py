"""keypose against the lerobot package's own writer and loader (results in docs/formats.md).

    benchmarks/lerobot_env.sh /tmp/lerobot_env 0.4.4          # once: a CPU-only lerobot environment
    .venv/bin/python benchmarks/lerobot_roundtrip.py --lerobot-python /tmp/lerobot_env/bin/python

1. Scripted Can and Square demos in robosuite (cached in --work).
2. lerobot writes each task's demos as a LeRobot dataset (``LeRobotDataset.create``,
   ``add_frame``, ``save_episode``, ``finalize``), plus a copy with a video whose frames show
   their own episode and frame number.
3. keypose labels the LeRobot dataset and its robomimic twin; events, stages and keyposes must
   agree frame for frame.
4. keypose writes the labelled copy; lerobot loads it (``LeRobotDataset(root=copy)``) and every
   item's ``keypose.*`` values must equal the label file's.
5. keypose decodes the VLM's frames from lerobot's video; each must show the frame asked for.

Steps 2 and 4 run in lerobot's environment (this script's ``write`` and ``check`` commands),
which cannot be keypose's: lerobot pins torch < 2.11 and takes numpy 2 (benchmarks/lerobot_env.sh).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO_ID = "keypose/roundtrip"
TASK_TEXT = {"can": "pick the can and place it in its bin", "square": "put the square nut on its peg"}
ROUNDTRIP_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos", "object")
VIDEO_KEY = "observation.images.tag"
TAG_SIDE = 64


def frame_tag(episode: int, frames: np.ndarray) -> np.ndarray:
    """The 12-bit tag a frame of the video shows: episode (mod 8) and frame (< 512)."""
    return (episode % 8) * 512 + np.asarray(frames) % 512


def tag_frames(tags: np.ndarray) -> np.ndarray:
    """(N, 64, 64, 3) uint8 frames showing ``tags`` in binary: 12 black or white 16-pixel blocks
    in the lower three rows of a 4 x 4 grid (keypose stamps its image number top left)."""
    bits = (tags[:, None] >> np.arange(12)) & 1
    blocks = np.zeros((len(tags), 4, 4), np.uint8)
    blocks[:, 1:, :] = (255 * bits).reshape(len(tags), 3, 4)
    return np.repeat(np.repeat(blocks, 16, axis=1), 16, axis=2)[..., None].repeat(3, axis=3)


def read_tag(pixels: np.ndarray) -> int:
    grey = np.asarray(pixels, np.float64).mean(axis=2).reshape(4, 16, 4, 16).mean(axis=(1, 3))
    return int(((grey[1:, :].reshape(-1) > 128).astype(int) << np.arange(12)).sum())


# --------------------------------------------------------------------------- lerobot's side


def write(robomimic: Path, root: Path, task: str, video: bool, vcodec: str) -> None:
    """lerobot's own writer: the demos of a robomimic file as a LeRobot dataset."""
    import h5py
    from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION, LeRobotDataset

    with h5py.File(robomimic, "r") as f:
        names = sorted(f["data"], key=lambda n: int(n.split("_")[1]))
        demos = []
        for name in names:
            g = f["data"][name]
            demo = {f"observation.{k}": g["obs"][k][()].astype(np.float32) for k in ROUNDTRIP_KEYS}
            demo["action"] = g["actions"][()].astype(np.float32)
            demo["action_abs10"] = g["actions_abs10"][()].astype(np.float32)
            demos.append(demo)
    features = {k: {"dtype": "float32", "shape": (v.shape[1],), "names": None} for k, v in demos[0].items()}
    if video:
        features[VIDEO_KEY] = {
            "dtype": "video",
            "shape": (TAG_SIDE, TAG_SIDE, 3),
            "names": ["height", "width", "channels"],
        }
    extra = {"vcodec": vcodec} if video and CODEBASE_VERSION == "v3.0" else {}
    dataset = LeRobotDataset.create(
        repo_id=REPO_ID, fps=20, root=root, features=features, robot_type="panda", use_videos=video, **extra
    )
    for episode, demo in enumerate(demos):
        length = len(demo["action"])
        images = tag_frames(frame_tag(episode, np.arange(length))) if video else None
        for t in range(length):
            frame = {k: v[t] for k, v in demo.items()}
            if video:
                frame[VIDEO_KEY] = images[t]
            if CODEBASE_VERSION == "v3.0":
                dataset.add_frame({**frame, "task": TASK_TEXT[task]})
            else:
                dataset.add_frame(frame, task=TASK_TEXT[task])
        dataset.save_episode()
    if hasattr(dataset, "finalize"):
        dataset.finalize()
    print(json.dumps({"codebase_version": CODEBASE_VERSION, "episodes": len(demos)}))


def check(copy: Path, expected: Path) -> None:
    """lerobot's own loader on keypose's labelled copy: every item's keypose.* values."""
    import torch  # noqa: F401  (the loader returns tensors)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    want = np.load(expected)
    dataset = LeRobotDataset(REPO_ID, root=copy)
    features = sorted(k for k in dataset.meta.features if k.startswith("keypose."))
    mismatches = {k: 0 for k in features}
    for i in range(len(dataset)):
        item = dataset[i]
        for key in features:
            got = np.asarray(item[key]).reshape(-1).astype(np.float64)
            ref = np.asarray(want[key][i]).reshape(-1).astype(np.float64)
            if not np.allclose(got, ref, atol=0, equal_nan=True):
                mismatches[key] += 1
    stats = dataset.meta.stats or {}
    print(
        json.dumps(
            {
                "items": len(dataset),
                "features": features,
                "mismatches": mismatches,
                "stats": sorted(k for k in stats if k.startswith("keypose.")),
            }
        )
    )


def backends(root: Path, task: str) -> None:
    """keypose installed beside lerobot (numpy 2): the frames as LeRobotDataset loads them equal
    those pyarrow reads, and ``keypose.label`` (which takes LeRobotDataset here) labels them."""
    import keypose
    from keypose.lerobot import LeRobotFolder

    with LeRobotFolder(root, backend="lerobot") as a, LeRobotFolder(root, backend="pyarrow") as b:
        same = sum(
            all(
                np.array_equal(x, y) if x is not None else y is None
                for x, y in zip(a.read_demo(n).values(), b.read_demo(n).values())
            )
            for n in a.demo_names
        )
        total = len(a.demo_names)
    result = keypose.label(root, task=task, progress=False)
    print(
        json.dumps(
            {
                "numpy": np.__version__,
                "episodes": total,
                "same_arrays": same,
                "labelled_ok": len(result) - len(result.flagged),
            }
        )
    )


# --------------------------------------------------------------------------- keypose's side


def _run_lerobot(python: str, *args) -> dict:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_CACHE": str(Path(args[-1]).parent / ".hf_cache")}
    env.pop("PYTHONPATH", None)
    done = subprocess.run([python, __file__, *map(str, args)], capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise SystemExit(f"lerobot's side failed ({' '.join(map(str, args[:1]))}):\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _compare(ours, theirs) -> dict:
    """Per-demo agreement of a LeRobot dataset's labels with its robomimic twin's."""
    out = {"demos": len(theirs.demos), "status": 0, "events": 0, "stage": 0, "keyposes": 0, "max_keypose_gap": 0.0}
    for a, b in zip(ours.demos, theirs.demos):
        out["status"] += (a.status, a.problems) == (b.status, b.problems)
        out["events"] += [(e.primitive, e.frame) for e in a.events] == [(e.primitive, e.frame) for e in b.events]
        if a.ok and b.ok:
            out["stage"] += np.array_equal(a["stage"], b["stage"])
            gap = float(np.abs(a["next_keypose"] - b["next_keypose"]).max())
            out["keyposes"] += gap < 2e-6
            out["max_keypose_gap"] = max(out["max_keypose_gap"], gap)
    return out


def _expected(copy: Path) -> dict[str, np.ndarray]:
    """The label file's per-frame values in the dataset's row order (episodes, then frames)."""
    from keypose.labelfile import read_labels
    from keypose.lerobot.labelled_copy import LABEL_FILE
    from keypose.workflow import PRIMITIVES

    labels = read_labels(copy / LABEL_FILE)
    rows = {"keypose.next": [], "keypose.prev": [], "keypose.stage": [], "keypose.event": []}
    for name in sorted(labels["demos"], key=lambda n: int(n.split("_")[1])):
        demo = labels["demos"][name]
        event = np.full(demo["num_frames"], -1, np.int64)
        for e in demo["events"]:
            event[e["frame"]] = PRIMITIVES.index(e["primitive"])
        rows["keypose.next"].append(demo["next_keypose"].astype(np.float32))
        rows["keypose.prev"].append(demo["prev_keypose"].astype(np.float32))
        rows["keypose.stage"].append(demo["stage"].astype(np.int64))
        rows["keypose.event"].append(event)
    return {k: np.concatenate(v) for k, v in rows.items()}


def drive(args) -> None:
    from keypose.labelling import label
    from keypose.lerobot import LeRobotFolder
    from keypose.lerobot.labelled_copy import write_labelled_copy
    from keypose.sim.generate import generate
    from keypose.vlm.frames import demo_images

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    report = {"lerobot_python": args.lerobot_python}
    for task in args.tasks:
        robomimic = work / f"{task}_{args.demos}.hdf5"
        if not robomimic.exists():
            generate(task, args.demos, seed=args.seed, out=robomimic, workers=1, progress=True)
        row = {}
        for video in (False, True):
            root = work / f"{task}_lerobot{'_video' if video else ''}"
            shutil.rmtree(root, ignore_errors=True)
            start = time.perf_counter()
            row["writer"] = _run_lerobot(args.lerobot_python, "write", robomimic, task, int(video), args.vcodec, root)
            row["write_s" + ("_video" if video else "")] = round(time.perf_counter() - start, 1)
        root = work / f"{task}_lerobot"
        start = time.perf_counter()
        ours = label(root, task=task, progress=False)
        row["label_s"] = round(time.perf_counter() - start, 2)
        row["agreement"] = _compare(ours, label(robomimic, task=task, progress=False))
        copy = work / f"{task}_labelled"
        write_labelled_copy(ours, copy)
        expected = work / f"{task}_expected.npz"
        np.savez(expected, **_expected(copy))
        row["loader"] = _run_lerobot(args.lerobot_python, "check", copy, expected)
        if args.keypose_beside_lerobot:
            row["beside_lerobot"] = _run_lerobot(args.lerobot_python, "backends", root, task, expected)
        # step 5: the VLM's frames from lerobot's video
        video_root = work / f"{task}_lerobot_video"
        with LeRobotFolder(video_root) as ds:
            episode = ds.demo_names[-1]
            index = ds.episode_index(episode)
        shown = demo_images(video_root, episode, fps=2.0, size=TAG_SIDE, progress=False)
        tags = [read_tag(np.asarray(image.convert("RGB"))) for image in shown.images]
        row["video_frames"] = {
            "episode": episode,
            "frames": len(tags),
            "right": int((np.array(tags) == frame_tag(index, shown.sampled.frames)).sum()),
        }
        report[task] = row
        print(json.dumps({task: row}, indent=1), flush=True)
    (work / "report.json").write_text(json.dumps(report, indent=1))


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "write":
        robomimic, task, video, vcodec, root = sys.argv[2:7]
        return write(Path(robomimic), Path(root), task, bool(int(video)), vcodec)
    if len(sys.argv) > 1 and sys.argv[1] == "check":
        return check(Path(sys.argv[2]), Path(sys.argv[3]))
    if len(sys.argv) > 1 and sys.argv[1] == "backends":
        return backends(Path(sys.argv[2]), sys.argv[3])
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lerobot-python", required=True, help="python of an environment with lerobot")
    p.add_argument("--tasks", nargs="+", default=["can", "square"], choices=["can", "square"])
    p.add_argument("--demos", type=int, default=6, help="scripted demos per task")
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--vcodec", default="h264", help="lerobot's video codec (v3.0 writer)")
    p.add_argument("--work", default="runs/lerobot_roundtrip")
    p.add_argument(
        "--keypose-beside-lerobot",
        action="store_true",
        help="keypose is installed in lerobot's environment too (make wheel; pip install "
        "--no-deps dist/keypose-*.whl): compare its two readers there",
    )
    drive(p.parse_args())


if __name__ == "__main__":
    main()
