"""Labels written back the LeRobot way: a copy of the dataset with per-frame keypose features and
the label file inside (docs/formats.md, "LeRobot datasets")."""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np

from ..errors import DatasetError
from ..layout import KEYPOSE_DIM
from .reader import EPISODE_NAME, LeRobotFolder, folder_sha256, is_lerobot_dataset, require_pyarrow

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
    from ..workflow import PRIMITIVES

    columns = {}
    for demo in result.demos:
        match = EPISODE_NAME.match(demo.name)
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
    from ..labelfile import write_labels
    from ..outputs import atomic_directory

    pq = require_pyarrow()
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
