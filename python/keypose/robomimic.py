"""Reading robomimic HDF5 datasets (DESIGN §5) with the checks the labeller needs.

The file is opened read-only and never modified. Errors name the file, the demo and the key.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import h5py
import numpy as np

from .errors import DatasetError

#: The arrays the labeller reads: name -> (key in the demo group, columns or None for any,
#: required). ``gripper_command`` is the last column of ``actions``.
DEMO_ARRAYS = {
    "eef_pos": ("obs/robot0_eef_pos", 3, True),
    "eef_quat": ("obs/robot0_eef_quat", 4, True),
    "gripper_qpos": ("obs/robot0_gripper_qpos", 2, True),
    "actions": ("actions", None, False),
    "joint_pos": ("obs/robot0_joint_pos", None, False),
    "object": ("obs/object", None, False),
}
#: Where the object's world pose (position, then xyzw quaternion) and its position relative to
#: the hand sit in a 14-D ``object`` state, by layout: robosuite 1.5 writes ``[obj_to_eef_pos,
#: obj_to_eef_quat, obj_pos, obj_quat]``, the robosuite of robomimic's published datasets
#: ``[obj_pos, obj_quat, obj_to_eef_pos, obj_to_eef_quat]``.
OBJECT_LAYOUTS = {"robosuite 1.5": (slice(7, 14), slice(0, 3)), "robomimic v1.x": (slice(0, 7), slice(7, 10))}
#: The relative position's length must match the hand-object distance this well (m).
_LAYOUT_TOLERANCE = 1e-3

_DEMO_NAME = re.compile(r"^demo_(\d+)$")


def update_digest(digest, path: str | Path) -> None:
    """Feeds a file's bytes to a hashlib digest, a megabyte at a time."""
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    update_digest(digest, path)
    return digest.hexdigest()


class RobomimicDataset:
    """A robomimic dataset opened read-only; use as a context manager.

    >>> with RobomimicDataset("low_dim.hdf5") as ds:
    ...     demo = ds.read_demo(ds.demo_names[0])
    """

    #: The file declares no frame rate (robomimic's are 20 Hz, the presets' rate) and its keys
    #: are robomimic's own, so no column map (the LeRobot reader's attributes of the same name).
    fps = None
    column_map = None

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such file")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as error:
            raise DatasetError(f"{self.path}: not a readable HDF5 file ({error})") from None
        try:
            if "data" not in self._file or not isinstance(self._file["data"], h5py.Group):
                raise DatasetError(f"{self.path}: no 'data' group; not a robomimic dataset")
            self._data = self._file["data"]
            members = list(self._data)
        except DatasetError:
            self._file.close()
            raise
        except (RuntimeError, OSError, KeyError) as error:  # h5py's errors of a damaged file
            self._file.close()
            raise DatasetError(
                f"{self.path}: cannot read the 'data' group and its demos "
                f"({type(error).__name__}: {error}); the file is damaged"
            ) from None
        names = [name for name in members if _DEMO_NAME.match(name)]
        self.demo_names = sorted(names, key=lambda n: int(_DEMO_NAME.match(n).group(1)))
        #: Members of ``data`` that are not named demo_N (robomimic's convention): not demos.
        self.other_names = sorted(name for name in members if not _DEMO_NAME.match(name))

    def __enter__(self) -> "RobomimicDataset":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    @property
    def env_args(self) -> dict:
        raw = self._data.attrs.get("env_args")
        if raw is None:
            return {}
        try:
            return json.loads(raw)
        except (TypeError, json.JSONDecodeError):
            raise DatasetError(f"{self.path}: data attribute 'env_args' is not JSON") from None

    def mask(self, name: str) -> list[str]:
        """Demo names of a filter key such as ``train`` or ``valid`` (empty when absent)."""
        if "mask" not in self._file or name not in self._file["mask"]:
            return []
        return [n.decode() if isinstance(n, bytes) else str(n) for n in self._file["mask"][name][()]]

    def has_key(self, demo: str, key: str) -> bool:
        """Whether a demo holds ``key`` (e.g. ``obs/object``, ``actions_abs10``)."""
        return key in self._data[self.resolve(demo)]

    def read_key(self, demo: str, key: str, columns: int | None) -> np.ndarray:
        """(T, columns) float64 values of ``key`` of a demo (a 1-D array becomes one column when
        ``columns`` is None); an error names the file, the demo and the key."""
        group = self._data[demo]
        try:
            dataset = group[key]
        except KeyError:
            raise DatasetError(f"{self.path}: {demo}: missing '{key}'") from None
        if not isinstance(dataset, h5py.Dataset):
            raise DatasetError(f"{self.path}: {demo}: '{key}' is a group, not an array")
        if dataset.dtype.kind not in "biuf":
            raise DatasetError(f"{self.path}: {demo}: '{key}' holds {dataset.dtype} values, not real numbers")
        try:
            array = np.asarray(dataset[()], dtype=np.float64)
        except (OSError, TypeError, ValueError) as error:
            raise DatasetError(f"{self.path}: {demo}: cannot read '{key}' ({error})") from None
        if array.ndim == 1 and columns is None:
            array = array[:, None]
        if array.ndim != 2 or (columns is not None and array.shape[1] != columns):
            expected = f"(T, {columns})" if columns is not None else "(T, J)"
            raise DatasetError(f"{self.path}: {demo}: '{key}' has shape {array.shape}, expected {expected}")
        return array

    def read_demo(self, demo: str) -> dict:
        """The labeller's arrays of one demo: ``eef_pos``, ``eef_quat`` (xyzw),
        ``gripper_qpos``, ``gripper_command`` (last action column, or None without actions),
        ``joint_pos`` (or None), ``object_pos`` and ``object_quat`` (the object's world pose,
        xyzw, or None)."""
        try:
            arrays = self._read_unchecked(demo)
        except Exception:  # anything unusual: the checked path says what is wrong
            try:
                arrays = self._read_checked(demo)
            except DatasetError:
                raise
            except Exception as error:  # a corrupt file: h5py's own errors, named for the demo
                raise DatasetError(f"{self.path}: {demo}: unreadable ({type(error).__name__}: {error})") from None
        return labeller_arrays(arrays, f"{self.path}: {demo}")

    def _read_unchecked(self, demo: str) -> dict:
        """The fast path: h5py's low-level calls (a third of the high-level ones' cost), for
        demos whose arrays are plain 2-D numbers; raises on anything else."""
        group = h5py.h5g.open(self._data.id, demo.encode())
        arrays = {}
        for name, (key, columns, required) in DEMO_ARRAYS.items():
            if not required and not group.links.exists(key.encode()):
                arrays[name] = None
                continue
            dataset = h5py.h5d.open(group, key.encode())
            shape = dataset.shape
            if len(shape) != 2 or (columns is not None and shape[1] != columns):
                raise ValueError(f"{key} has shape {shape}")
            array = np.empty(shape, dtype=np.float64)
            dataset.read(h5py.h5s.ALL, h5py.h5s.ALL, array)
            arrays[name] = array
        return arrays

    def _read_checked(self, demo: str) -> dict:
        if demo not in self._data:
            raise DatasetError(f"{self.path}: no demo {demo!r}")
        group = self._data[demo]
        if not isinstance(group, h5py.Group):
            raise DatasetError(f"{self.path}: {demo} is a {type(group).__name__.lower()}, not a group of arrays")
        return {
            name: self.read_key(demo, key, columns) if required or key in group else None
            for name, (key, columns, required) in DEMO_ARRAYS.items()
        }

    def resolve(self, demo: str | int) -> str:
        """``3``, ``"3"`` or ``"demo_3"`` to the name of one of the demos; an error names the
        file and lists what it has."""
        text = str(demo)
        name = text if text.startswith("demo_") else f"demo_{text}"
        if name not in self.demo_names:
            names = self.demo_names
            shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
            raise DatasetError(f"{self.path}: no demo {name!r} (it has {len(names)}: {shown or 'none'})")
        return name

    def group(self, demo: str):
        """The h5py group of a demo (read-only; valid while the dataset is open)."""
        return self._data[self.resolve(demo)]

    def attrs(self, demo: str) -> dict:
        """The attributes of a demo group (ground truth of scripted demos among them)."""
        return dict(self._data[demo].attrs)


def object_pose(state: np.ndarray | None, eef_pos: np.ndarray) -> np.ndarray | None:
    """(T, 7) world pose of the object, ``[pos, quat xyzw]``, from a 14-D ``object`` state, or
    None when the state has another width (several objects) or neither layout of
    :data:`OBJECT_LAYOUTS` fits: the layout is the one whose relative position is as long as
    the hand-object distance (a rotation keeps lengths, so this holds whichever frame the
    relative position is in)."""
    if state is None or state.ndim != 2 or state.shape[1] != 14 or len(state) != len(eef_pos):
        return None
    fits = []
    for pose, relative in OBJECT_LAYOUTS.values():
        with np.errstate(over="ignore", invalid="ignore"):  # a damaged state just fits no layout
            gap = np.abs(
                np.linalg.norm(state[:, relative], axis=1) - np.linalg.norm(eef_pos - state[:, pose][:, :3], axis=1)
            )
        if len(gap) and np.nanmax(gap) < _LAYOUT_TOLERANCE:
            fits.append(pose)
    return state[:, fits[0]] if len(fits) == 1 else None


def labeller_arrays(arrays: dict, where: str) -> dict:
    """The read arrays as the labeller takes them, after the check that their lengths agree."""
    actions = arrays.pop("actions")
    if actions is not None and actions.shape[1] == 0:
        raise DatasetError(f"{where}: 'actions' has shape {actions.shape}: no gripper command column")
    arrays["gripper_command"] = np.ascontiguousarray(actions[:, -1]) if actions is not None else None
    pose = object_pose(arrays.pop("object"), arrays["eef_pos"])
    arrays["object_pos"] = None if pose is None else np.ascontiguousarray(pose[:, :3])
    arrays["object_quat"] = None if pose is None else np.ascontiguousarray(pose[:, 3:])
    lengths = {k: len(v) for k, v in arrays.items() if v is not None}
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{k} {n}" for k, n in lengths.items())
        raise DatasetError(f"{where}: arrays differ in length ({detail})")
    return arrays
