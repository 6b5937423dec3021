"""Test data: robomimic demos written as LeRobot datasets with pyarrow, following LeRobot's
published layouts (v2.1: one parquet file per episode, ``meta/episodes.jsonl``; v3.0: many
episodes per file, ``meta/episodes/chunk-000/file-000.parquet``). Written from the format's
description, not with keypose's reader: the ``lerobot`` package's own writer is exercised by
``benchmarks/lerobot_roundtrip.py``.

Features: a float32 vector per robomimic observation key (``observation.robot0_eef_pos`` ...),
``action`` (robosuite's 7-D action) and ``action_abs10`` when the demo has it, plus LeRobot's
``timestamp``, ``frame_index``, ``episode_index``, ``index`` and ``task_index``.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "robot0_joint_pos", "object")
TASK = "pick the object and place it"


def read_robomimic(path: Path) -> list[dict[str, np.ndarray]]:
    """Per demo (in demo_N order): feature name -> (T, n) float32."""
    episodes = []
    with h5py.File(path, "r") as f:
        names = sorted(f["data"], key=lambda n: int(n.split("_")[1]))
        for name in names:
            g = f["data"][name]
            episode = {f"observation.{k}": g["obs"][k][()].astype(np.float32) for k in OBS_KEYS}
            episode["action"] = g["actions"][()].astype(np.float32)
            if "actions_abs10" in g:
                episode["action_abs10"] = g["actions_abs10"][()].astype(np.float32)
            episodes.append(episode)
    return episodes


def _table(episode: dict, episode_index: int, first_index: int, fps: float, fixed: bool) -> pa.Table:
    length = len(episode["action"])
    columns = {}
    for name, values in episode.items():
        flat = pa.array(values.reshape(-1))
        columns[name] = (
            pa.FixedSizeListArray.from_arrays(flat, values.shape[1])
            if fixed
            else pa.ListArray.from_arrays(
                pa.array(np.arange(0, values.size + 1, values.shape[1], dtype=np.int32)), flat
            )
        )
    columns["timestamp"] = pa.array(np.arange(length, dtype=np.float32) / np.float32(fps))
    columns["frame_index"] = pa.array(np.arange(length, dtype=np.int64))
    columns["episode_index"] = pa.array(np.full(length, episode_index, np.int64))
    columns["index"] = pa.array(np.arange(first_index, first_index + length, dtype=np.int64))
    columns["task_index"] = pa.array(np.zeros(length, np.int64))
    return pa.table(columns)


def _info(episodes: list[dict], version: str, fps: float) -> dict:
    features = {
        name: {"dtype": "float32", "shape": [values.shape[1]], "names": None} for name, values in episodes[0].items()
    }
    for name, dtype in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ):
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    info = {
        "codebase_version": version,
        "robot_type": "panda",
        "total_episodes": len(episodes),
        "total_frames": sum(len(e["action"]) for e in episodes),
        "total_tasks": 1,
        "chunks_size": 1000,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "features": features,
    }
    if version == "v2.1":
        info.update(
            total_chunks=1,
            total_videos=0,
            data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            video_path=None,
        )
    else:
        info.update(
            data_files_size_in_mb=100,
            video_files_size_in_mb=500,
            data_path="data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            video_path=None,
        )
    return info


def write_lerobot(
    robomimic: Path,
    root: Path,
    version: str = "v3.0",
    fps: float = 20.0,
    fixed_size_lists: bool = True,
    episodes_per_file: int = 2,
) -> Path:
    """Writes the demos of a robomimic file as a LeRobot dataset at ``root``."""
    episodes = read_robomimic(robomimic)
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(_info(episodes, version, fps), indent=4))
    first = np.cumsum([0] + [len(e["action"]) for e in episodes])
    tables = [_table(e, i, int(first[i]), fps, fixed_size_lists) for i, e in enumerate(episodes)]
    if version == "v2.1":
        for i, table in enumerate(tables):
            path = root / "data" / "chunk-000" / f"episode_{i:06d}.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
        lines = [
            json.dumps({"episode_index": i, "tasks": [TASK], "length": len(e["action"])})
            for i, e in enumerate(episodes)
        ]
        (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
        (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": TASK}) + "\n")
        return root
    rows = {
        "episode_index": [],
        "tasks": [],
        "length": [],
        "data/chunk_index": [],
        "data/file_index": [],
        "dataset_from_index": [],
        "dataset_to_index": [],
    }
    for file_index, start in enumerate(range(0, len(tables), episodes_per_file)):
        path = root / "data" / "chunk-000" / f"file-{file_index:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(tables[start : start + episodes_per_file]), path)
        for i in range(start, min(start + episodes_per_file, len(tables))):
            rows["episode_index"].append(i)
            rows["tasks"].append([TASK])
            rows["length"].append(len(episodes[i]["action"]))
            rows["data/chunk_index"].append(0)
            rows["data/file_index"].append(file_index)
            rows["dataset_from_index"].append(int(first[i]))
            rows["dataset_to_index"].append(int(first[i + 1]))
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    path.parent.mkdir(parents=True)
    pq.write_table(pa.table(rows), path)
    pq.write_table(pa.table({"task_index": [0], "task": [TASK]}), root / "meta" / "tasks.parquet")
    return root
