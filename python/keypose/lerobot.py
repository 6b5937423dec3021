"""LeRobot datasets (the v2.x and v3.0 layouts), read with pyarrow, and labels written back the
LeRobot way (docs/formats.md, "LeRobot datasets").

A LeRobot dataset is a folder: ``meta/info.json`` (frame rate, features, path templates), episode
metadata (``meta/episodes.jsonl`` in v2.x, ``meta/episodes/*/*.parquet`` in v3.0) and parquet data
files with one row per frame (``episode_index``, ``frame_index`` and a column per feature). Which
columns hold the end-effector pose and the gripper is said by a :class:`ColumnMap`.

The folder is opened read-only and never modified; errors name the folder, the episode and the
column.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import DatasetError
from .layout import KEYPOSE_DIM
from .robomimic import labeller_arrays, update_digest

#: The codebase versions whose layout this reader knows.
CODEBASE_VERSIONS = ("v2.0", "v2.1", "v3.0")
#: Readers of the frames: lerobot's ``LeRobotDataset`` where installed ("auto"), or pyarrow.
BACKENDS = ("auto", "pyarrow", "lerobot")
#: Rotation conventions of the end-effector orientation column.
ROTATIONS = ("quat_xyzw", "quat_wxyz", "axis_angle")
_EPISODE_NAME = re.compile(r"^episode_(\d+)$")
_COLUMN = re.compile(r"^\s*([^\[\]]+?)\s*(?:\[\s*(-?\d*)\s*(?::\s*(-?\d*)\s*)?\])?\s*$")
_NUMERIC = (
    "float16",
    "float32",
    "float64",
    "int8",
    "int16",
    "int32",
    "int64",
    "uint8",
    "uint16",
    "uint32",
    "uint64",
    "bool",
)


def _require_pyarrow():
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet as pq
    except ImportError:
        raise DatasetError("reading LeRobot datasets needs pyarrow: pip install 'keypose[lerobot]'") from None
    return pq


def is_lerobot_dataset(path: str | Path) -> bool:
    """True for a folder with ``meta/info.json`` (a LeRobot dataset's root)."""
    path = Path(path)
    return path.is_dir() and (path / "meta" / "info.json").is_file()


# --------------------------------------------------------------------------- column maps


@dataclass(frozen=True)
class Column:
    """A feature, or a range of its entries: ``observation.state``, ``action[-1]``,
    ``observation.state[3:7]`` (Python's slice rules)."""

    feature: str
    start: int | None = None
    stop: int | None = None
    single: bool = False  # ``name[i]``: one entry

    @classmethod
    def parse(cls, text: str, where: str) -> "Column":
        match = _COLUMN.match(str(text))
        if not match:
            raise DatasetError(
                f"{where}: {text!r} is not a column; write FEATURE, FEATURE[i] "
                "or FEATURE[a:b], e.g. observation.state[0:3]"
            )
        feature, start, stop = match.groups()
        bracket = "[" in str(text)
        if bracket and stop is None and start in (None, ""):
            raise DatasetError(f"{where}: {text!r} has an empty index")
        single = bracket and stop is None and ":" not in str(text)
        to_int = lambda v: int(v) if v not in (None, "") else None  # noqa: E731
        return cls(feature, to_int(start), to_int(stop), single)

    def indices(self, width: int, where: str) -> np.ndarray:
        """The entries of a feature ``width`` wide that this column takes."""
        if self.single:
            if not -width <= self.start < width:
                raise DatasetError(
                    f"{where}: index {self.start} is outside {self.feature!r}, which has {width} entries"
                )
            return np.array([self.start % width])
        taken = np.arange(width)[self.start : self.stop]
        if not len(taken):
            raise DatasetError(f"{where}: {self} selects no entry of {self.feature!r} ({width} entries)")
        return taken

    def __str__(self) -> str:
        if self.single:
            return f"{self.feature}[{self.start}]"
        if self.start is None and self.stop is None:
            return self.feature
        return f"{self.feature}[{'' if self.start is None else self.start}:{'' if self.stop is None else self.stop}]"


@dataclass(frozen=True)
class ColumnMap:
    """Which columns of a LeRobot dataset hold what the labeller and the trainers read.

    ``eef_pos`` (3 entries, m, world frame), ``eef_rot`` (the orientation in the convention
    ``rotation``: ``quat_xyzw``, ``quat_wxyz`` or ``axis_angle``), ``gripper`` (2 entries: the
    finger joints, or 1 entry mapped to the opening width in metres as
    ``gripper_scale * value + gripper_offset``). Optional: ``gripper_command`` (1 entry; closed
    where it is above ``command_threshold``, or below it with ``command_closed="below"``),
    ``joint_pos``, ``object`` (robosuite's 14-D object state), ``actions`` (7-D absolute
    ``[pos, axis-angle, gripper]``) and ``actions_abs10`` (10-D ``[pos, r6d, gripper]``) for
    policy training.
    """

    eef_pos: str
    eef_rot: str
    gripper: str
    rotation: str = "quat_xyzw"
    gripper_scale: float = 1.0
    gripper_offset: float = 0.0
    gripper_command: str | None = None
    command_threshold: float = 0.0
    command_closed: str = "above"
    joint_pos: str | None = None
    object: str | None = None
    actions: str | None = None
    actions_abs10: str | None = None

    COLUMNS = ("eef_pos", "eef_rot", "gripper", "gripper_command", "joint_pos", "object", "actions", "actions_abs10")

    def __post_init__(self) -> None:
        where = "column map"
        for name in self.COLUMNS:
            value = getattr(self, name)
            if value is not None:
                Column.parse(value, f"{where}: {name}")
        if self.rotation not in ROTATIONS:
            raise DatasetError(f"{where}: rotation must be one of {', '.join(ROTATIONS)}, got {self.rotation!r}")
        if self.command_closed not in ("above", "below"):
            raise DatasetError(f"{where}: command_closed must be 'above' or 'below', got {self.command_closed!r}")
        for name in ("gripper_scale", "gripper_offset", "command_threshold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise DatasetError(f"{where}: {name} must be a finite number, got {value!r}")
        if self.gripper_scale == 0:
            raise DatasetError(f"{where}: gripper_scale must not be 0")

    def column(self, name: str) -> Column | None:
        value = getattr(self, name)
        return None if value is None else Column.parse(value, f"column map: {name}")

    def features(self) -> list[str]:
        """The dataset features this map reads."""
        return list(dict.fromkeys(self.column(n).feature for n in self.COLUMNS if getattr(self, n)))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes) -> "ColumnMap":
        """A copy with some entries changed (checked as :meth:`from_dict` checks)."""
        return ColumnMap.from_dict({**self.to_dict(), **changes})

    @classmethod
    def from_dict(cls, values: dict, where: str = "column map") -> "ColumnMap":
        if not isinstance(values, dict):
            raise DatasetError(f"{where}: expected a JSON object, got {type(values).__name__}")
        required = [f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING]
        missing = [name for name in required if name not in values]
        if missing:
            raise DatasetError(
                f"{where}: missing {', '.join(missing)} (the columns of the "
                "end-effector position, orientation and gripper)"
            )
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise DatasetError(
                f"{where}: unknown entr{'y' if len(unknown) == 1 else 'ies'} "
                f"{', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        try:
            return cls(**values)
        except DatasetError as error:
            raise DatasetError(f"{where}: {str(error).removeprefix('column map: ')}") from None

    @classmethod
    def load(cls, spec: "ColumnMap | dict | str | Path | None") -> "ColumnMap | None":
        """A map from a :class:`ColumnMap`, a dict, a preset name (:data:`COLUMN_MAP_PRESETS`) or
        a JSON file; None stays None (the reader then picks the preset the features fit)."""
        if spec is None or isinstance(spec, ColumnMap):
            return spec
        if isinstance(spec, dict):
            return cls.from_dict(spec)
        text = str(spec)
        if text in COLUMN_MAP_PRESETS:
            return COLUMN_MAP_PRESETS[text]
        path = Path(text)
        if not path.is_file():
            raise DatasetError(
                f"column map {text!r}: neither a preset ({', '.join(COLUMN_MAP_PRESETS)}) nor a JSON file"
            )
        try:
            values = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise DatasetError(f"{path}: not a readable JSON column map ({error})") from None
        return cls.from_dict(values, str(path))


#: Layouts of common LeRobot datasets.
#: ``robomimic``: a feature per robomimic observation key (``observation.robot0_eef_pos`` ...),
#: ``action`` robosuite's 7-D action (the layout of ``benchmarks/lerobot_roundtrip.py``).
#: ``libero``: LIBERO's LeRobot conversions (openpi's and others): ``observation.state`` 8-D
#: ``[eef_pos(3), axis-angle(3), finger joints(2)]``, ``action`` 7-D with the gripper command
#: last (-1 open, +1 closed).
COLUMN_MAP_PRESETS = {
    "robomimic": ColumnMap(
        eef_pos="observation.robot0_eef_pos",
        eef_rot="observation.robot0_eef_quat",
        gripper="observation.robot0_gripper_qpos",
        gripper_command="action[-1]",
        joint_pos="observation.robot0_joint_pos",
        object="observation.object",
        actions="action",
        actions_abs10="action_abs10",
    ),
    "libero": ColumnMap(
        eef_pos="observation.state[0:3]",
        eef_rot="observation.state[3:6]",
        rotation="axis_angle",
        gripper="observation.state[6:8]",
        gripper_command="action[-1]",
    ),
}


def _to_xyzw(values: np.ndarray, rotation: str, where: str) -> np.ndarray:
    """(T, 4) xyzw quaternions of an orientation column in the convention ``rotation``."""
    expected = 3 if rotation == "axis_angle" else 4
    if values.shape[1] != expected:
        raise DatasetError(f"{where}: {rotation} needs {expected} entries, the column has {values.shape[1]}")
    if rotation == "quat_wxyz":
        return np.ascontiguousarray(values[:, [1, 2, 3, 0]])
    if rotation == "axis_angle":
        from scipy.spatial.transform import Rotation

        return Rotation.from_rotvec(values).as_quat() if len(values) else np.zeros((0, 4))
    return values


# --------------------------------------------------------------------------- the reader


class LeRobotFolder:
    """A LeRobot dataset opened read-only; the counterpart of
    :class:`keypose.robomimic.RobomimicDataset` (episodes are named ``episode_N``). The frames
    are read by lerobot's ``LeRobotDataset`` where the ``lerobot`` package is installed
    (``backend="auto"``), else by pyarrow from the data files.

    >>> with LeRobotFolder("my_dataset", "libero") as ds:
    ...     demo = ds.read_demo(ds.demo_names[0])
    """

    def __init__(
        self, root: str | Path, column_map: ColumnMap | dict | str | Path | None = None, backend: str = "auto"
    ):
        self.path = Path(root)
        if backend not in BACKENDS:
            raise DatasetError(f"LeRobot reader backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        import importlib.util

        installed = importlib.util.find_spec("lerobot") is not None
        if backend == "auto":
            backend = "lerobot" if installed else "pyarrow"
        elif backend == "lerobot" and not installed:
            raise DatasetError(
                f"{self.path}: the 'lerobot' reader needs the lerobot package (pip install lerobot); "
                "the 'pyarrow' reader needs only pyarrow"
            )
        #: Who reads the frames: ``pyarrow`` (the data files directly) or ``lerobot`` (its
        #: ``LeRobotDataset``); the metadata is read by keypose either way.
        self.backend = backend
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such folder")
        if not is_lerobot_dataset(self.path):
            raise DatasetError(f"{self.path}: no meta/info.json; not a LeRobot dataset")
        self.info = self._read_info()
        self.version = str(self.info.get("codebase_version", ""))
        if self.version not in CODEBASE_VERSIONS:
            raise DatasetError(
                f"{self.path}: meta/info.json: codebase_version {self.version!r}; "
                f"this keypose reads {', '.join(CODEBASE_VERSIONS)}"
            )
        self.features: dict = self.info["features"]
        self.fps = float(self.info["fps"])
        given = ColumnMap.load(column_map)
        # A given map is checked now; the default one when first needed (camera frames need none).
        self._column_map = self._resolve_map(given) if given is not None else None
        self._episodes = self._read_episodes()
        self.demo_names = [f"episode_{i}" for i in sorted(self._episodes)]
        self.other_names: list[str] = []
        self._frames: dict[int, dict[str, np.ndarray]] | None = None

    def __enter__(self) -> "LeRobotFolder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._frames = None

    @property
    def column_map(self) -> ColumnMap:
        """The map in use: the one given, else the preset the dataset's features fit."""
        if self._column_map is None:
            self._column_map = self._resolve_map(None)
        return self._column_map

    # ---- metadata

    def _read_info(self) -> dict:
        where = f"{self.path}: meta/info.json"
        try:
            info = json.loads((self.path / "meta" / "info.json").read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise DatasetError(f"{where}: not readable JSON ({error})") from None
        if not isinstance(info, dict):
            raise DatasetError(f"{where}: not a JSON object")
        for key, kind in (("codebase_version", str), ("fps", (int, float)), ("features", dict), ("data_path", str)):
            if key not in info:
                raise DatasetError(f"{where}: no {key!r}")
            if not isinstance(info[key], kind) or isinstance(info[key], bool):
                raise DatasetError(f"{where}: {key!r} is {info[key]!r}")
        if not np.isfinite(info["fps"]) or info["fps"] <= 0:
            raise DatasetError(f"{where}: fps must be positive, got {info['fps']}")
        return info

    def _feature_width(self, name: str, where: str) -> int:
        feature = self.features.get(name)
        if not isinstance(feature, dict):
            shown = ", ".join(sorted(self.features))
            raise DatasetError(f"{where}: no feature {name!r} in meta/info.json (it has: {shown})")
        dtype, shape = feature.get("dtype"), feature.get("shape")
        if dtype not in _NUMERIC:
            raise DatasetError(f"{where}: feature {name!r} holds {dtype!r} values, not numbers")
        if not isinstance(shape, (list, tuple)) or len(shape) != 1 or not isinstance(shape[0], int):
            raise DatasetError(
                f"{where}: feature {name!r} has shape {shape!r}; a column map reads vectors (one dimension)"
            )
        return shape[0]

    def _resolve_map(self, column_map: ColumnMap | None) -> ColumnMap:
        if column_map is None:
            fitting = [
                name
                for name, m in COLUMN_MAP_PRESETS.items()
                if all(m.column(c).feature in self.features for c in ("eef_pos", "eef_rot", "gripper"))
            ]
            if not fitting:
                raise DatasetError(
                    f"{self.path}: which columns hold the end-effector pose and the gripper? "
                    f"No preset fits its features ({', '.join(sorted(self.features))}); pass a "
                    f"column map (--map eef_pos=FEATURE[a:b] ... or a JSON file, docs/formats.md)"
                )
            column_map = COLUMN_MAP_PRESETS[fitting[0]]
        # Optional columns a preset names but the dataset lacks are dropped; required ones must exist.
        present = {}
        for name in ColumnMap.COLUMNS:
            column = column_map.column(name)
            if column is None:
                continue
            if column.feature not in self.features and name not in ("eef_pos", "eef_rot", "gripper"):
                present[name] = None
                continue
            width = self._feature_width(column.feature, f"{self.path}: column map: {name}")
            column.indices(width, f"{self.path}: column map: {name}")
        column_map = column_map.replace(**present) if present else column_map
        self._check_widths(column_map)
        return column_map

    def _check_widths(self, column_map: ColumnMap) -> None:
        needed = {
            "eef_pos": (3,),
            "eef_rot": (3,) if column_map.rotation == "axis_angle" else (4,),
            "gripper": (1, 2),
            "gripper_command": (1,),
            "object": (14,),
            "actions": (7,),
            "actions_abs10": (10,),
        }
        for name, widths in needed.items():
            column = column_map.column(name)
            if column is None:
                continue
            width = len(column.indices(self._feature_width(column.feature, name), name))
            if width not in widths:
                extra = f" ({column_map.rotation})" if name == "eef_rot" else ""
                raise DatasetError(
                    f"{self.path}: column map: {name} = {column} has {width} entries, "
                    f"expected {' or '.join(map(str, widths))}{extra}"
                )

    def _read_episodes(self) -> dict[int, int]:
        """Episode index -> length, from the episode metadata."""
        meta = self.path / "meta"
        lengths: dict[int, int] = {}
        if self.version.startswith("v2"):
            where = f"{self.path}: meta/episodes.jsonl"
            try:
                lines = (meta / "episodes.jsonl").read_text().splitlines()
            except (OSError, UnicodeDecodeError) as error:
                raise DatasetError(f"{where}: not readable ({error})") from None
            for number, line in enumerate(lines, 1):
                if not line.strip():
                    continue
                try:
                    entry = json.loads(line)
                    lengths[int(entry["episode_index"])] = int(entry["length"])
                except (json.JSONDecodeError, KeyError, TypeError, ValueError):
                    raise DatasetError(
                        f"{where}: line {number} is not an episode entry with episode_index and length"
                    ) from None
        else:
            pq = _require_pyarrow()
            files = sorted((meta / "episodes").glob("chunk-*/file-*.parquet"))
            if not files:
                raise DatasetError(f"{self.path}: no meta/episodes/chunk-*/file-*.parquet (v3.0 episode metadata)")
            for file in files:
                table = _read_table(pq, file, ["episode_index", "length"], self.path)
                for index, length in zip(table.column("episode_index").to_pylist(), table.column("length").to_pylist()):
                    lengths[int(index)] = int(length)
        if not lengths:
            raise DatasetError(f"{self.path}: the episode metadata lists no episode")
        return lengths

    def _data_files(self) -> list[Path]:
        files = sorted((self.path / "data").glob("**/*.parquet"))
        if not files:
            raise DatasetError(f"{self.path}: no parquet files under data/")
        return files

    # ---- frames

    def _tables(self, columns: list[str]):
        """(where, table or DatasetError) pairs holding ``columns`` of every frame: one per data
        file (pyarrow), or one of all frames as lerobot's ``LeRobotDataset`` loads them."""
        if self.backend == "lerobot":
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            try:
                loaded = LeRobotDataset(f"local/{self.path.name}", root=self.path)
                yield "LeRobotDataset", loaded.hf_dataset.with_format("arrow")[:].select(columns)
            except Exception as error:  # lerobot's own errors of a dataset it cannot load
                yield "LeRobotDataset", DatasetError(f"LeRobotDataset cannot load it ({type(error).__name__}: {error})")
            return
        pq = _require_pyarrow()
        for file in self._data_files():
            where = str(file.relative_to(self.path))
            try:
                yield where, _read_table(pq, file, columns, self.path)
            except DatasetError as error:
                yield where, error

    def _load_frames(self) -> dict[int, dict[str, np.ndarray]]:
        """Every mapped feature of every episode, read once (only the mapped columns)."""
        if self._frames is not None:
            return self._frames
        features = self.column_map.features()
        parts: dict[int, list] = {}
        self._damaged: list[str] = []  # a damaged file costs only the episodes it holds
        for where, table in self._tables(["episode_index", "frame_index"] + features):
            try:
                if isinstance(table, DatasetError):
                    raise table
                episodes = table.column("episode_index").to_numpy()
                frames = table.column("frame_index").to_numpy()
                values = {name: _matrix(table.column(name), f"{where}: {name}") for name in features}
            except DatasetError as error:
                self._damaged.append(str(error).removeprefix(f"{self.path}: "))
                continue
            for episode in np.unique(episodes):
                rows = np.flatnonzero(episodes == episode)
                parts.setdefault(int(episode), []).append((frames[rows], {name: v[rows] for name, v in values.items()}))
        out = {}
        for episode, pieces in parts.items():
            frames = np.concatenate([f for f, _ in pieces])
            order = np.argsort(frames, kind="stable")
            out[episode] = {"frame_index": frames[order]}
            for name in features:
                out[episode][name] = np.concatenate([v[name] for _, v in pieces])[order]
        self._frames = out
        return out

    def resolve(self, demo: str | int) -> str:
        """``3``, ``"3"`` or ``"episode_3"`` to an episode's name; an error lists what there is."""
        text = str(demo)
        name = text if text.startswith("episode_") else f"episode_{text}"
        if name not in self.demo_names:
            shown = ", ".join(self.demo_names[:5]) + (", ..." if len(self.demo_names) > 5 else "")
            raise DatasetError(f"{self.path}: no episode {name!r} (it has {len(self.demo_names)}: {shown})")
        return name

    def episode_index(self, demo: str) -> int:
        return int(_EPISODE_NAME.match(self.resolve(demo)).group(1))

    def _episode(self, demo: str) -> dict[str, np.ndarray]:
        index = self.episode_index(demo)
        frames = self._load_frames().get(index)
        where = f"{self.path}: {demo}"
        if frames is None:
            damaged = f" ({'; '.join(self._damaged)})" if self._damaged else ""
            raise DatasetError(
                f"{where}: listed in the episode metadata, but no readable data file holds its frames{damaged}"
            )
        expected = self._episodes[index]
        held = frames["frame_index"]
        if len(held) != expected or not np.array_equal(held, np.arange(expected)):
            span = f"frame_index {held.min()}..{held.max()}" if len(held) else "no frame"
            raise DatasetError(
                f"{where}: the data files hold {len(held)} frames ({span}), the "
                f"episode metadata says {expected} frames numbered from 0"
            )
        return frames

    def read_column(self, demo: str, name: str) -> np.ndarray | None:
        """(T, n) float64 values of one column of the map (None when the map has none)."""
        column = self.column_map.column(name)
        if column is None:
            return None
        values = self._episode(demo)[column.feature]
        return np.ascontiguousarray(values[:, column.indices(values.shape[1], name)])

    def read_demo(self, demo: str) -> dict:
        """The labeller's arrays of one episode, as :meth:`RobomimicDataset.read_demo` gives them:
        ``eef_pos``, ``eef_quat`` (xyzw), ``gripper_qpos`` (2 fingers), ``gripper_command`` (+1
        closed, -1 open, or None), ``joint_pos``, ``object_pos``, ``object_quat`` (or None)."""
        demo = self.resolve(demo)
        where = f"{self.path}: {demo}"
        m = self.column_map
        arrays = {
            "eef_pos": self.read_column(demo, "eef_pos"),
            "eef_quat": self._eef_quat(demo),
            "gripper_qpos": self._gripper(demo),
            "joint_pos": self.read_column(demo, "joint_pos"),
            "object": self.read_column(demo, "object"),
        }
        command = self.read_column(demo, "gripper_command")
        if command is not None:
            closed = (
                command[:, 0] > m.command_threshold
                if m.command_closed == "above"
                else command[:, 0] < m.command_threshold
            )
            arrays["actions"] = np.where(closed, 1.0, -1.0)[:, None]
        else:
            arrays["actions"] = None
        return labeller_arrays(arrays, where)

    def _eef_quat(self, demo: str) -> np.ndarray:
        return _to_xyzw(self.read_column(demo, "eef_rot"), self.column_map.rotation, f"{self.path}: {demo}: eef_rot")

    def _gripper(self, demo: str) -> np.ndarray:
        values = self.read_column(demo, "gripper")
        if values.shape[1] == 2:
            return values
        width = self.column_map.gripper_scale * values[:, 0] + self.column_map.gripper_offset
        return np.stack([0.5 * width, -0.5 * width], axis=1)  # the labeller reads q_left - q_right

    def read_key(self, demo: str, key: str, columns: int | None) -> np.ndarray:
        """A robomimic key (``obs/robot0_eef_pos``, ``obs/object``, ``actions``, ...) through the
        column map, for the trainers; an error names the map entry it needs."""
        demo = self.resolve(demo)
        if key == "obs/robot0_eef_quat":
            values = self._eef_quat(demo)
        elif key == "obs/robot0_gripper_qpos":
            values = self._gripper(demo)
        else:
            name = _ROBOMIMIC_KEYS.get(key)
            values = self.read_column(demo, name) if name else None
            if values is None:
                raise DatasetError(
                    f"{self.path}: {demo}: the column map gives no {name or key!r} "
                    f"(robomimic's {key!r}); add it (--map {name or 'NAME'}=FEATURE)"
                )
        if columns is not None and values.shape[1] != columns:
            raise DatasetError(f"{self.path}: {demo}: {key!r} has {values.shape[1]} columns, expected {columns}")
        return values

    def has_key(self, demo: str, key: str) -> bool:
        name = _ROBOMIMIC_KEYS.get(key)
        return key in ("obs/robot0_eef_quat", "obs/robot0_gripper_qpos") or (
            name is not None and self.column_map.column(name) is not None
        )

    def mask(self, name: str) -> list[str]:
        """Episode names of a split of ``info.json``'s ``splits`` (``"0:180"``), else empty."""
        split = (self.info.get("splits") or {}).get(name)
        match = re.fullmatch(r"(\d+):(\d+)", str(split)) if split is not None else None
        if not match:
            return []
        start, stop = map(int, match.groups())
        return [n for n in self.demo_names if start <= self.episode_index(n) < stop]

    def attrs(self, demo: str) -> dict:
        index = self.episode_index(demo)
        return {"episode_index": index, "length": self._episodes[index]}

    # ---- camera frames

    @property
    def camera_keys(self) -> list[str]:
        """Features holding camera frames (``video`` or ``image``), in the order of info.json."""
        return [
            name for name, f in self.features.items() if isinstance(f, dict) and f.get("dtype") in ("video", "image")
        ]

    def camera_frames(self, demo: str, key: str, frames: list[int]) -> list[np.ndarray]:
        """(H, W, 3) uint8 images of ``frames`` of an episode from a camera feature: decoded
        from its video (PyAV) or read from its images (PIL)."""
        demo = self.resolve(demo)
        if key not in self.camera_keys:
            raise DatasetError(
                f"{self.path}: no camera feature {key!r} (it has: {', '.join(self.camera_keys) or 'none'})"
            )
        length = self._episodes[self.episode_index(demo)]
        if frames and (min(frames) < 0 or max(frames) >= length):
            raise DatasetError(f"{self.path}: {demo}: frames {min(frames)}..{max(frames)} outside its {length} frames")
        if self.features[key]["dtype"] == "image":
            return self._image_frames(demo, key, frames)
        file, start = self._video_file(demo, key)
        return decode_video_frames(
            file, [start + t / self.fps for t in frames], self.fps, f"{self.path}: {demo}: {key}"
        )

    def _video_file(self, demo: str, key: str) -> tuple[Path, float]:
        """The video holding an episode's frames of ``key`` and the time of its first frame."""
        index = self.episode_index(demo)
        template = self.info.get("video_path")
        if not isinstance(template, str):
            raise DatasetError(f"{self.path}: meta/info.json has no video_path for the video feature {key!r}")
        if self.version.startswith("v2"):
            chunk = index // int(self.info.get("chunks_size", 1000))
            values = {"episode_chunk": chunk, "video_key": key, "episode_index": index}
            start = 0.0
        else:
            entry = self._episode_entry(
                index, [f"videos/{key}/chunk_index", f"videos/{key}/file_index", f"videos/{key}/from_timestamp"]
            )
            values = {
                "video_key": key,
                "chunk_index": int(entry[f"videos/{key}/chunk_index"]),
                "file_index": int(entry[f"videos/{key}/file_index"]),
            }
            start = float(entry[f"videos/{key}/from_timestamp"])
        try:
            file = self.path / template.format(**values)
        except (KeyError, IndexError, ValueError) as error:
            raise DatasetError(
                f"{self.path}: meta/info.json: video_path {template!r} cannot be filled ({error})"
            ) from None
        if not file.is_file():
            raise DatasetError(f"{self.path}: {demo}: no video {file.relative_to(self.path)}")
        return file, start

    def _episode_entry(self, index: int, columns: list[str]) -> dict:
        pq = _require_pyarrow()
        for file in sorted((self.path / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
            table = _read_table(pq, file, ["episode_index"] + columns, self.path)
            rows = np.flatnonzero(table.column("episode_index").to_numpy() == index)
            if len(rows):
                return {c: table.column(c)[int(rows[0])].as_py() for c in columns}
        raise DatasetError(f"{self.path}: episode {index} is not in meta/episodes")

    def _image_frames(self, demo: str, key: str, frames: list[int]) -> list[np.ndarray]:
        import io

        from PIL import Image

        pq = _require_pyarrow()
        index = self.episode_index(demo)
        wanted = {t: None for t in frames}
        for file in self._data_files():
            table = _read_table(pq, file, ["episode_index", "frame_index", key], self.path)
            rows = np.flatnonzero(
                (table.column("episode_index").to_numpy() == index)
                & np.isin(table.column("frame_index").to_numpy(), frames)
            )
            for row in rows:
                cell = table.column(key)[int(row)].as_py()
                data = cell.get("bytes") if isinstance(cell, dict) else None
                if data is None and isinstance(cell, dict) and cell.get("path"):
                    data = (self.path / cell["path"]).read_bytes()
                if data is None:
                    raise DatasetError(f"{self.path}: {file.relative_to(self.path)}: {key} holds no image bytes")
                with Image.open(io.BytesIO(data)) as image:
                    wanted[int(table.column("frame_index")[int(row)].as_py())] = np.asarray(image.convert("RGB"))
        missing = [t for t, image in wanted.items() if image is None]
        if missing:
            raise DatasetError(f"{self.path}: {demo}: no {key} image of frame {missing[0]}")
        return [wanted[t] for t in frames]


#: Robomimic keys the trainers read -> the column map's entries.
_ROBOMIMIC_KEYS = {
    "obs/robot0_eef_pos": "eef_pos",
    "obs/object": "object",
    "obs/robot0_joint_pos": "joint_pos",
    "actions": "actions",
    "actions_abs10": "actions_abs10",
}


def _read_table(pq, file: Path, columns: list[str], root: Path):
    where = f"{root}: {file.relative_to(root)}"
    try:
        schema = pq.read_schema(file)
    except Exception as error:  # pyarrow's errors of a damaged file
        raise DatasetError(f"{where}: not a readable parquet file ({type(error).__name__}: {error})") from None
    missing = [c for c in columns if c not in schema.names]
    if missing:
        raise DatasetError(f"{where}: no column {', '.join(map(repr, missing))} (it has: {', '.join(schema.names)})")
    try:
        return pq.read_table(file, columns=columns)
    except Exception as error:
        raise DatasetError(
            f"{where}: cannot read columns {', '.join(columns)} ({type(error).__name__}: {error})"
        ) from None


def _matrix(column, where: str) -> np.ndarray:
    """(T, n) float64 of a parquet column of numbers or of equal-length lists of numbers."""
    import pyarrow as pa

    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if array.null_count:
        raise DatasetError(f"{where}: {array.null_count} missing (null) values")
    kind = array.type
    if pa.types.is_fixed_size_list(kind):
        values, width = array.flatten(), kind.list_size
    elif pa.types.is_list(kind) or pa.types.is_large_list(kind):
        lengths = np.diff(array.offsets.to_numpy())
        if len(lengths) and (lengths != lengths[0]).any():
            raise DatasetError(f"{where}: rows hold lists of different lengths ({lengths.min()} to {lengths.max()})")
        values, width = array.flatten(), int(lengths[0]) if len(lengths) else 0
    else:
        values, width = array, 1
    if not (pa.types.is_integer(values.type) or pa.types.is_floating(values.type) or pa.types.is_boolean(values.type)):
        raise DatasetError(f"{where}: holds {values.type} values, not numbers")
    if values.null_count:
        raise DatasetError(f"{where}: {values.null_count} missing (null) entries")
    flat = np.asarray(values.to_numpy(zero_copy_only=False), dtype=np.float64)
    return flat.reshape(len(array), width) if width else flat.reshape(len(array), 0)


def decode_video_frames(file: Path, times: list[float], fps: float, where: str) -> list[np.ndarray]:
    """(H, W, 3) uint8 frames of a video at the given times (s), decoded with PyAV: each is the
    frame whose timestamp is nearest, within half a frame interval."""
    try:
        import av
    except ImportError:
        raise DatasetError("decoding LeRobot videos needs PyAV: pip install 'keypose[lerobot]'") from None
    if not times:
        return []
    tolerance = 0.5 / fps
    found: dict[int, tuple[float, np.ndarray]] = {}
    order = np.argsort(times)
    try:
        with av.open(str(file)) as container:
            stream = container.streams.video[0]
            container.seek(max(0, int((min(times) - 1.0) / stream.time_base)), stream=stream, backward=True)
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = float(frame.pts * stream.time_base)
                for k in order:
                    gap = abs(t - times[k])
                    if gap <= tolerance and (k not in found or gap < found[k][0]):
                        found[k] = (gap, frame.to_ndarray(format="rgb24"))
                if t > max(times) + tolerance:
                    break
    except av.error.FFmpegError as error:
        raise DatasetError(f"{where}: cannot decode {file.name} ({error})") from None
    missing = [times[k] for k in range(len(times)) if k not in found]
    if missing:
        raise DatasetError(f"{where}: {file.name} has no frame at {missing[0]:.3f} s")
    return [found[k][1] for k in range(len(times))]


def folder_sha256(root: str | Path) -> str:
    """SHA-256 of a LeRobot dataset's labelled content: the relative names and bytes of
    ``meta/info.json``, the episode metadata and the data files, in name order (videos and
    statistics are not read by the labeller and not hashed)."""
    root = Path(root)
    files = [root / "meta" / "info.json"]
    files += sorted((root / "meta").glob("episodes.jsonl")) + sorted((root / "meta" / "episodes").glob("**/*.parquet"))
    files += sorted((root / "data").glob("**/*.parquet"))
    digest = hashlib.sha256()
    for file in files:
        digest.update(file.relative_to(root).as_posix().encode() + b"\0")
        update_digest(digest, file)
    return digest.hexdigest()


# --------------------------------------------------------------------------- labels, the LeRobot way

#: The label file inside a labelled copy.
LABEL_FILE = "meta/keypose_labels.hdf5"
#: Names of the 11 keypose entries (``names`` of the new features in ``info.json``).
KEYPOSE_NAMES = ["x", "y", "z", "r6d_0", "r6d_1", "r6d_2", "r6d_3", "r6d_4", "r6d_5", "finger_left", "finger_right"]
#: Per-frame features a labelled copy adds: name -> (dtype, width, what it holds).
LABEL_FEATURES = {
    "keypose.next": ("float32", 11, "the next keypose (NaN in episodes without labels)"),
    "keypose.prev": ("float32", 11, "the previous keypose (NaN in episodes without labels)"),
    "keypose.stage": ("int64", 1, "the subtask stage (-1 in episodes without labels)"),
    "keypose.event": (
        "int64",
        1,
        "the event on this frame: its primitive's index in keypose.workflow.PRIMITIVES, else -1",
    ),
}


def labelled_copy_label_file(root: str | Path) -> Path:
    """The label file of a labelled copy; an error when the folder is not one."""
    path = Path(root) / LABEL_FILE
    if not path.is_file():
        raise DatasetError(
            f"{root}: a LeRobot dataset without {LABEL_FILE}; label it first (keypose label DATASET -o LABELLED_COPY)"
        )
    return path


def _label_columns(result, length_of) -> dict[int, dict[str, np.ndarray]]:
    """Episode index -> the per-frame label arrays of :data:`LABEL_FEATURES`."""
    from .workflow import PRIMITIVES

    columns = {}
    for demo in result.demos:
        match = _EPISODE_NAME.match(demo.name)
        if not match:
            continue
        index = int(match.group(1))
        length = length_of(index)
        labelled = demo.ok and "next_keypose" in demo.arrays and len(demo.arrays["next_keypose"]) == length
        event = np.full(length, -1, np.int64)
        for e in demo.events:
            if 0 <= e.frame < length:
                event[e.frame] = PRIMITIVES.index(e.primitive)
        nan = np.full((length, KEYPOSE_DIM), np.nan, np.float32)
        columns[index] = {
            "keypose.next": np.asarray(demo.arrays["next_keypose"], np.float32) if labelled else nan,
            "keypose.prev": np.asarray(demo.arrays["prev_keypose"], np.float32) if labelled else nan,
            "keypose.stage": np.asarray(demo.arrays["stage"], np.int64) if labelled else np.full(length, -1, np.int64),
            "keypose.event": event if labelled else np.full(length, -1, np.int64),
        }
    return columns


def _arrow_column(values: np.ndarray, fixed: bool):
    import pyarrow as pa

    if values.ndim == 1:
        return pa.array(values)
    flat = pa.array(values.reshape(-1))
    if fixed:
        return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])
    offsets = pa.array(np.arange(0, values.size + 1, values.shape[1], dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, flat)


def _huggingface_metadata(schema, added: dict[str, tuple[str, int]]) -> dict | None:
    """The ``huggingface`` schema metadata (the `datasets` features LeRobot's loader reads) with
    entries for the added columns, written in the style of the file's own vector features."""
    raw = (schema.metadata or {}).get(b"huggingface")
    if raw is None:
        return None
    meta = json.loads(raw)
    features = meta.get("info", {}).get("features", {})
    template = next((f for f in features.values() if isinstance(f, dict) and "length" in f), None)
    for name, (dtype, width) in added.items():
        value = {"dtype": dtype, "_type": "Value"}
        if width == 1:
            features[name] = value
        elif template is not None:
            features[name] = {**template, "feature": value, "length": width}
        else:
            features[name] = {"feature": value, "length": width, "_type": "Sequence"}
    return meta


def _write_data_file(pq, source: Path, target: Path, columns: dict, where: str) -> dict[str, np.ndarray]:
    """Copies one data file with the label columns added; returns the added values (for stats)."""
    import pyarrow as pa

    table = pq.read_table(source)
    schema = table.schema  # the file's own, before the label columns
    episodes = table.column("episode_index").to_numpy()
    frames = table.column("frame_index").to_numpy()
    groups = []  # (rows, frames, labels) of each labelled episode in the file
    for episode in np.unique(episodes):
        labels = columns.get(int(episode))
        if labels is None:
            continue
        rows = np.flatnonzero(episodes == episode)
        if frames[rows].max(initial=-1) >= len(labels["keypose.stage"]):
            raise DatasetError(f"{where}: episode {episode} has frame_index beyond its labels")
        groups.append((rows, frames[rows], labels))
    fixed = any(pa.types.is_fixed_size_list(f.type) for f in schema)
    added = {}
    for name, (dtype, width, _) in LABEL_FEATURES.items():
        shape = (len(table),) if width == 1 else (len(table), width)
        values = np.full(shape, -1 if dtype == "int64" else np.nan, dtype=np.dtype(dtype))
        for rows, episode_frames, labels in groups:
            values[rows] = labels[name][episode_frames]
        added[name] = values
        if name in table.schema.names:
            table = table.drop_columns([name])
        table = table.append_column(name, _arrow_column(values, fixed))
    meta = _huggingface_metadata(schema, {n: (d, w) for n, (d, w, _) in LABEL_FEATURES.items()})
    if meta is not None:
        table = table.replace_schema_metadata(
            {**(table.schema.metadata or {}), b"huggingface": json.dumps(meta).encode()}
        )
    pq.write_table(table, target)
    return added


def _stats(values: np.ndarray) -> dict:
    """LeRobot's per-feature statistics (min, max, mean, std, count) over finite rows."""
    matrix = values.reshape(len(values), -1).astype(np.float64)
    rows = matrix[np.isfinite(matrix).all(axis=1)]
    if not len(rows):
        rows = np.zeros((1, matrix.shape[1]))
    return {
        "min": rows.min(0).tolist(),
        "max": rows.max(0).tolist(),
        "mean": rows.mean(0).tolist(),
        "std": rows.std(0).tolist(),
        "count": [int(len(rows))],
    }


def write_labelled_copy(result, output: str | Path) -> Path:
    """Writes a copy of the LeRobot dataset ``result`` was labelled from, with the per-frame
    label features of :data:`LABEL_FEATURES` added to every data file and to ``meta/info.json``
    (and ``meta/stats.json``), and the full label file at :data:`LABEL_FILE`. The source is
    never modified; the copy appears complete or not at all."""
    from .labelfile import write_labels
    from .outputs import atomic_directory

    pq = _require_pyarrow()
    output = Path(output)
    if result.source is None or not is_lerobot_dataset(result.source):
        raise DatasetError(
            f"{output}: a labelled copy is made of a LeRobot dataset; "
            f"{result.source} is not one (write a label file: -o LABELS.hdf5)"
        )
    source = Path(result.source).resolve()
    target = output.resolve()
    if target == source or source in target.parents or target in source.parents:
        raise DatasetError(
            f"{output}: the labelled copy must lie outside the dataset {result.source} and must not contain it"
        )
    with LeRobotFolder(source, result.column_map) as ds:
        info, lengths = copy.deepcopy(ds.info), ds._episodes
    columns = _label_columns(result, lambda index: lengths[index])
    with atomic_directory(output, lambda p: (p / LABEL_FILE).is_file()) as temporary:
        shutil.copytree(source, temporary, dirs_exist_ok=True, ignore=_ignore_data_files(source))
        gathered: dict[str, list] = {name: [] for name in LABEL_FEATURES}
        for file in sorted((source / "data").glob("**/*.parquet")):
            relative = file.relative_to(source)
            (temporary / relative).parent.mkdir(parents=True, exist_ok=True)
            added = _write_data_file(pq, file, temporary / relative, columns, f"{source}: {relative}")
            for name, values in added.items():
                gathered[name].append(values)
        for name, (dtype, width, _) in LABEL_FEATURES.items():
            info["features"][name] = {
                "dtype": dtype,
                "shape": [width],
                "names": KEYPOSE_NAMES if width == KEYPOSE_DIM else None,
            }
        (temporary / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        _add_episode_stats(temporary / "meta" / "episodes_stats.jsonl", columns)
        stats_file = temporary / "meta" / "stats.json"
        if stats_file.is_file():
            stats = json.loads(stats_file.read_text())
            for name, parts in gathered.items():
                stats[name] = _stats(np.concatenate(parts))
            stats_file.write_text(json.dumps(stats, indent=4))
        labelled = dataclasses.replace(result, source=str(output), source_sha256=folder_sha256(temporary))
        write_labels(labelled, temporary / LABEL_FILE)
    return output


def _add_episode_stats(path: Path, columns: dict[int, dict[str, np.ndarray]]) -> None:
    """v2.x keeps statistics per episode (``meta/episodes_stats.jsonl``; LeRobot's loader
    aggregates them): the label features' are added to each labelled episode's entry."""
    if not path.is_file():
        return
    lines = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        entry = json.loads(line)
        labels = columns.get(int(entry.get("episode_index", -1)))
        if labels is not None and isinstance(entry.get("stats"), dict):
            for name, values in labels.items():
                entry["stats"][name] = _stats(values)
        lines.append(json.dumps(entry))
    path.write_text("\n".join(lines) + "\n")


def _ignore_data_files(source: Path):
    """copytree's ignore: the data files (rewritten, not copied) and an old label file."""

    def ignore(directory: str, names: list[str]) -> list[str]:
        here = Path(directory).resolve()
        skipped = []
        for name in names:
            path = here / name
            if (path.suffix == ".parquet" and (source / "data") in path.parents) or path == source / LABEL_FILE:
                skipped.append(name)
        return skipped

    return ignore
