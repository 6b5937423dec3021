"""The label file: one HDF5 file of labels per dataset (format in docs/formats.md).

Written to a temporary file beside the destination and renamed into place, so a crash never
leaves a half-written file and an existing file is replaced only by a complete one.
"""
from __future__ import annotations

import json
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import h5py
import numpy as np

from ._version import __version__
from .errors import DatasetError
from .labelling import LabelResult

FORMAT = "keypose-labels"
FORMAT_VERSION = 1

#: Per-demo arrays stored in the file (when the demo was labelled).
STORED_ARRAYS = (
    "keyposes", "keypose_events", "keypose_quat", "keypose_joint_pos", "stage", "prev_keypose",
    "next_keypose", "phases", "phase_signatures", "timeline", "timeline_signatures",
    "timeline_phase", "timeline_speed",
    "boundaries", "gripper_intervals", "gripper_kinds", "gripper_sentinel",
)

_strings = h5py.string_dtype("utf-8")


def write_labels(result: LabelResult, path: str | Path) -> Path:
    """Writes ``result`` atomically to ``path``; refuses to overwrite the source dataset."""
    path = Path(path)
    if result.source and path.exists() and path.resolve() == Path(result.source).resolve():
        raise DatasetError(f"{path}: refusing to write labels over the input dataset")
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(handle)
    try:
        with h5py.File(temporary, "w") as f:
            _write(f, result)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def _write(f: h5py.File, result: LabelResult) -> None:
    f.attrs["format"] = FORMAT
    f.attrs["format_version"] = FORMAT_VERSION
    f.attrs["keypose_version"] = __version__
    f.attrs["created"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    f.attrs["source_file"] = Path(result.source).name if result.source else ""
    f.attrs["source_sha256"] = result.source_sha256 or ""
    f.attrs["config"] = result.config.to_json()
    f.attrs["workflow"] = result.workflow.to_json() if result.workflow else "auto"
    ok = [d for d in result.demos if d.ok and len(d.arrays.get("keyposes", []))]
    if ok:
        low, high = result.normaliser()
        group = f.create_group("normaliser")
        group["low"] = low
        group["high"] = high
        group.attrs["min_range"] = 1e-6
    data = f.create_group("data")
    data.attrs["total"] = len(result.demos)
    for demo in result.demos:
        g = data.create_group(demo.name)
        g.attrs["status"] = demo.status
        g.attrs["problems"] = json.dumps(demo.problems)
        g.attrs["notes"] = json.dumps(demo.notes)
        g.attrs["num_frames"] = demo.num_frames
        events = demo.events
        g.create_dataset("event_type", data=[e.primitive for e in events], dtype=_strings)
        g.create_dataset("event_edge", data=np.array([list(e.edge) for e in events], dtype=object)
                         .reshape(len(events), 2), dtype=_strings)
        g["event_frame"] = np.array([e.frame for e in events], dtype=np.int64)
        g["event_source_frame"] = np.array([e.source_frame for e in events], dtype=np.int64)
        g["event_matched"] = np.array([e.matched for e in events], dtype=bool)
        for key in STORED_ARRAYS:
            if key in demo.arrays:
                g.create_dataset(key, data=demo.arrays[key])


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
    with f:
        if f.attrs.get("format") != FORMAT:
            raise DatasetError(f"{path}: not a keypose label file")
        version = int(f.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise DatasetError(f"{path}: label format version {version}, this keypose reads "
                               f"version {FORMAT_VERSION}")
        out = {
            "attrs": {k: f.attrs[k] for k in f.attrs},
            "config": json.loads(f.attrs["config"]),
            "workflow": None if f.attrs["workflow"] == "auto" else json.loads(f.attrs["workflow"]),
            "normaliser": ({"low": f["normaliser/low"][()], "high": f["normaliser/high"][()]}
                           if "normaliser" in f else None),
            "demos": {},
        }
        for name in sorted(f["data"], key=_natural_key):
            g = f["data"][name]
            demo = {
                "status": g.attrs["status"],
                "problems": json.loads(g.attrs["problems"]),
                "notes": json.loads(g.attrs.get("notes", "[]")),
                "num_frames": int(g.attrs["num_frames"]),
                "events": [
                    {"primitive": t.decode() if isinstance(t, bytes) else t,
                     "edge": tuple(x.decode() if isinstance(x, bytes) else x for x in edge),
                     "frame": int(frame), "source_frame": int(source), "matched": bool(m)}
                    for t, edge, frame, source, m in zip(
                        g["event_type"][()], g["event_edge"][()], g["event_frame"][()],
                        g["event_source_frame"][()], g["event_matched"][()])
                ],
            }
            for key in STORED_ARRAYS:
                if key in g:
                    demo[key] = g[key][()]
            if "keyposes" in demo and "keypose_events" not in demo:
                # Older writers made a keypose of every event.
                demo["keypose_events"] = np.arange(len(demo["keyposes"]), dtype=np.int64)
            out["demos"][name] = demo
        return out
