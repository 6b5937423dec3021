"""The reader of LeRobot datasets (v2.x and v3.0): episodes, frames, videos and the folder's
hash; the folder is opened read-only."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..robomimic import labeller_arrays, update_digest
from .columns import COLUMN_MAP_PRESETS, ColumnMap, to_xyzw

#: Layouts read.
CODEBASE_VERSIONS = ("v2.0", "v2.1", "v3.0")
#: Readers of the frames: lerobot's ``LeRobotDataset`` where installed ("auto"), or pyarrow.
BACKENDS = ("auto", "pyarrow", "lerobot")
EPISODE_NAME = re.compile(r"^episode_(\d+)$")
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


def require_pyarrow():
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
            pq = require_pyarrow()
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
        pq = require_pyarrow()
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
        return int(EPISODE_NAME.match(self.resolve(demo)).group(1))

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
        return to_xyzw(self.read_column(demo, "eef_rot"), self.column_map.rotation, f"{self.path}: {demo}: eef_rot")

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
        pq = require_pyarrow()
        for file in sorted((self.path / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
            table = _read_table(pq, file, ["episode_index"] + columns, self.path)
            rows = np.flatnonzero(table.column("episode_index").to_numpy() == index)
            if len(rows):
                return {c: table.column(c)[int(rows[0])].as_py() for c in columns}
        raise DatasetError(f"{self.path}: episode {index} is not in meta/episodes")

    def _image_frames(self, demo: str, key: str, frames: list[int]) -> list[np.ndarray]:
        import io

        from PIL import Image

        pq = require_pyarrow()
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
