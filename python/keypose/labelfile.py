"""The label file: one HDF5 file of labels per dataset (format in docs/formats.md).

Written to a temporary file beside the destination and renamed into place, so a crash never
leaves a half-written file and an existing file is replaced only by a complete one.
"""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from ._version import __version__
from .errors import DatasetError
from .labelling import LabelResult
from .outputs import atomic_output

FORMAT = "keypose-labels"
#: Version 2 stores each per-demo array of all demos in one dataset (version 1: one group per
#: demo, which took most of the time of ``keypose label``); both are read.
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)

#: Per-demo arrays stored in the file (when the demo was labelled).
STORED_ARRAYS = (
    "keyposes",
    "keypose_events",
    "keypose_quat",
    "keypose_joint_pos",
    "stage",
    "prev_keypose",
    "next_keypose",
    "phases",
    "phase_signatures",
    "timeline",
    "timeline_signatures",
    "timeline_phase",
    "timeline_speed",
    "boundaries",
    "gripper_intervals",
    "gripper_kinds",
    "gripper_sentinel",
)
#: Per-event columns, built from ``DemoLabels.events``.
EVENT_COLUMNS = ("event_type", "event_edge", "event_frame", "event_source_frame", "event_matched")

_strings = h5py.string_dtype("utf-8")


def write_labels(result: LabelResult, path: str | Path) -> Path:
    """Writes ``result`` atomically to ``path``; refuses to overwrite the source dataset."""
    path = Path(path)
    if result.source and path.exists() and path.resolve() == Path(result.source).resolve():
        raise DatasetError(f"{path}: refusing to write labels over the input dataset")
    with atomic_output(path) as temporary:
        with h5py.File(temporary, "w") as f:
            _write(f, result)
    return path


def _write(f: h5py.File, result: LabelResult) -> None:
    f.attrs["format"] = FORMAT
    f.attrs["format_version"] = FORMAT_VERSION
    f.attrs["keypose_version"] = __version__
    f.attrs["created"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    f.attrs["source_file"] = Path(result.source).name if result.source else ""
    f.attrs["source_sha256"] = result.source_sha256 or ""
    f.attrs["column_map"] = json.dumps(result.column_map, sort_keys=True) if result.column_map else ""
    f.attrs["config"] = result.config.to_json()
    f.attrs["workflow"] = result.workflow.to_json() if result.workflow else "auto"
    ok = [d for d in result.demos if d.ok and len(d.arrays.get("keyposes", []))]
    if ok:
        low, high = result.normaliser()
        group = f.create_group("normaliser")
        group["low"] = low
        group["high"] = high
        group.attrs["min_range"] = 1e-6
    demos = f.create_group("demos")
    demos.attrs["total"] = len(result.demos)
    demos.create_dataset("name", data=[d.name for d in result.demos], dtype=_strings)
    demos.create_dataset("status", data=[d.status for d in result.demos], dtype=_strings)
    demos.create_dataset("problems", data=[json.dumps(d.problems) for d in result.demos], dtype=_strings)
    demos.create_dataset("notes", data=[json.dumps(d.notes) for d in result.demos], dtype=_strings)
    demos["num_frames"] = np.array([d.num_frames for d in result.demos], dtype=np.int64)
    columns = {key: [_event_column(d.events, key) for d in result.demos] for key in EVENT_COLUMNS}
    for key in STORED_ARRAYS:
        columns[key] = [d.arrays[key] if key in d.arrays else None for d in result.demos]
    arrays = f.create_group("arrays")
    for key, parts in columns.items():
        _write_concatenated(arrays, key, parts)


def _event_column(events, key: str) -> np.ndarray:
    if key == "event_type":
        return np.array([e.primitive for e in events], dtype=object)
    if key == "event_edge":
        return np.array([list(e.edge) for e in events], dtype=object).reshape(len(events), 2)
    field = {"event_frame": "frame", "event_source_frame": "source_frame", "event_matched": "matched"}[key]
    dtype = bool if key == "event_matched" else np.int64
    return np.array([getattr(e, field) for e in events], dtype=dtype)


def _write_concatenated(group: h5py.Group, key: str, parts: list) -> None:
    """One array per demo (None: the demo has none) as ``key`` (all flattened, concatenated)
    and ``key + "_shape"`` ((D, ndim) int64; -1 rows: absent)."""
    present = [np.asarray(p) for p in parts if p is not None]
    ndim = max((p.ndim for p in present), default=1)
    shapes = np.full((len(parts), ndim), -1, dtype=np.int64)
    for i, p in enumerate(parts):
        if p is not None:
            shapes[i, : np.ndim(p)] = np.shape(p)
            shapes[i, np.ndim(p) :] = 1
    strings = any(p.dtype == object or p.dtype.kind in "SU" for p in present)
    flat = [p.reshape(-1) for p in present]
    if strings:
        values = np.concatenate(flat) if flat else np.zeros(0, dtype=object)
        group.create_dataset(key, data=values.astype(object), dtype=_strings)
    else:
        values = np.concatenate(flat) if flat else np.zeros(0)
        group.create_dataset(key, data=values)
    group.create_dataset(f"{key}_shape", data=shapes)


def _natural_key(name: str) -> tuple:
    prefix, _, number = name.rpartition("_")
    return (prefix, int(number)) if number.isdigit() else (name, -1)


def read_labels(path: str | Path) -> dict:
    """A label file as plain Python: ``{"attrs", "config", "workflow", "normaliser",
    "demos": {name: {"status", "problems", "events", <arrays>}}}``."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as error:
        raise DatasetError(f"{path}: not a readable HDF5 file ({error})") from None
    try:
        return _read_labels(f, path)
    except DatasetError:
        raise
    except (KeyError, ValueError, TypeError, OSError, RuntimeError) as error:  # a part missing or damaged
        raise DatasetError(f"{path}: an incomplete or damaged label file ({type(error).__name__}: {error})") from None
    finally:
        f.close()


def _read_labels(f: h5py.File, path: Path) -> dict:
    if f.attrs.get("format") != FORMAT:
        raise DatasetError(f"{path}: not a keypose label file")
    version = int(f.attrs.get("format_version", -1))
    if version not in READABLE_VERSIONS:
        raise DatasetError(
            f"{path}: label format version {version}, this keypose reads "
            f"versions {', '.join(map(str, READABLE_VERSIONS))}"
        )
    out = {
        "attrs": {k: f.attrs[k] for k in f.attrs},
        "config": json.loads(f.attrs["config"]),
        "workflow": None if f.attrs["workflow"] == "auto" else json.loads(f.attrs["workflow"]),
        "normaliser": (
            {"low": f["normaliser/low"][()], "high": f["normaliser/high"][()]} if "normaliser" in f else None
        ),
    }
    out["demos"] = _read_demos_v2(f) if version == 2 else _read_demos_v1(f)
    for demo in out["demos"].values():
        columns = [demo.pop(key) for key in EVENT_COLUMNS]
        demo["events"] = [
            {
                "primitive": _text(t),
                "edge": tuple(_text(x) for x in edge),
                "frame": int(frame),
                "source_frame": int(source),
                "matched": bool(m),
            }
            for t, edge, frame, source, m in zip(*columns)
        ]
        if "keyposes" in demo and "keypose_events" not in demo:
            # Older writers made a keypose of every event.
            demo["keypose_events"] = np.arange(len(demo["keyposes"]), dtype=np.int64)
    return out


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else value


def _read_demos_v2(f: h5py.File) -> dict:
    index = f["demos"]
    names = [_text(n) for n in index["name"][()]]
    demos = {
        name: {
            "status": _text(status),
            "problems": json.loads(problems),
            "notes": json.loads(notes),
            "num_frames": int(frames),
        }
        for name, status, problems, notes, frames in zip(
            names, index["status"][()], index["problems"][()], index["notes"][()], index["num_frames"][()]
        )
    }
    arrays = f["arrays"]
    for key in EVENT_COLUMNS + STORED_ARRAYS:
        if key not in arrays:
            continue
        values, shapes = arrays[key][()], arrays[f"{key}_shape"][()]
        offset = 0
        for name, shape in zip(names, shapes):
            if shape[0] < 0:
                continue
            size = int(np.prod(shape))
            demos[name][key] = values[offset : offset + size].reshape(shape)
            offset += size
    return demos


def _read_demos_v1(f: h5py.File) -> dict:
    demos = {}
    for name in sorted(f["data"], key=_natural_key):
        g = f["data"][name]
        demo = {
            "status": g.attrs["status"],
            "problems": json.loads(g.attrs["problems"]),
            "notes": json.loads(g.attrs.get("notes", "[]")),
            "num_frames": int(g.attrs["num_frames"]),
        }
        for key in EVENT_COLUMNS + STORED_ARRAYS:
            if key in g:
                demo[key] = g[key][()]
        demos[name] = demo
    return demos
