"""LeRobot datasets (the v2.x and v3.0 layouts), read with pyarrow, and labels written back the
LeRobot way (docs/formats.md, "LeRobot datasets").

A LeRobot dataset is a folder: ``meta/info.json`` (frame rate, features, path templates), episode
metadata (``meta/episodes.jsonl`` in v2.x, ``meta/episodes/*/*.parquet`` in v3.0) and parquet data
files with one row per frame (``episode_index``, ``frame_index`` and a column per feature). Which
columns hold the end-effector pose and the gripper is said by a :class:`ColumnMap`.

The folder is opened read-only and never modified; errors name the folder, the episode and the
column.

The package: :mod:`.columns` (column maps), :mod:`.reader` (the dataset), :mod:`.labelled_copy`
(labels written back; imported by its users, so that reading a dataset never pulls in the
labeller).
"""

from .columns import COLUMN_MAP_PRESETS, ROTATIONS, Column, ColumnMap
from .reader import BACKENDS, CODEBASE_VERSIONS, LeRobotFolder, decode_video_frames, folder_sha256, is_lerobot_dataset

__all__ = [
    "BACKENDS",
    "CODEBASE_VERSIONS",
    "COLUMN_MAP_PRESETS",
    "ROTATIONS",
    "Column",
    "ColumnMap",
    "LeRobotFolder",
    "decode_video_frames",
    "folder_sha256",
    "is_lerobot_dataset",
]
