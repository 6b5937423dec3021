"""Opening a demonstration dataset of either format: a robomimic HDF5 file or a LeRobot folder.

Both readers give the same interface (``demo_names``, ``read_demo``, ``read_key``, ``has_key``,
``mask``, ``attrs``, ``resolve``) and are opened read-only.
"""

from __future__ import annotations

from pathlib import Path

from .lerobot import ColumnMap, LeRobotFolder, folder_sha256, is_lerobot_dataset
from .robomimic import RobomimicDataset, file_sha256


def open_dataset(path: str | Path, column_map: ColumnMap | dict | str | Path | None = None):
    """A :class:`RobomimicDataset` for a file, a :class:`LeRobotFolder` for a LeRobot folder
    (``column_map`` says which columns hold what; the default is the preset its features fit)."""
    if is_lerobot_dataset(path):
        return LeRobotFolder(path, column_map)
    return RobomimicDataset(path)


def dataset_sha256(path: str | Path) -> str:
    """The SHA-256 a label file records of its source: of the file, or of a LeRobot folder's
    metadata and data files (:func:`keypose.lerobot.folder_sha256`)."""
    return folder_sha256(path) if is_lerobot_dataset(path) else file_sha256(path)
