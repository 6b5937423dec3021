"""The weight file: the one writer (Python) of the format the C++ engine reads, its reader (the
core's, bound) and the loader of the engines.

Layout (docs/predictor.md, "Weight file"), integers little-endian::

    b"KPWEIGHT"          magic, 8 bytes
    uint32               format version (1)
    uint64               header length H
    H bytes              JSON header, UTF-8
    zero padding         up to the next multiple of 64 bytes (the data offset)
    data                 little-endian float32 tensors, each at a 64-byte aligned offset

The header holds ``format`` ("keypose-weights"), ``model``, the model's sections
(``architecture``, ``consistency``, ``normaliser``, ``training``, ...), and ``tensors`` (name,
dtype, shape, offset from the data start, nbytes), ``data_bytes`` and ``data_crc32`` (zlib's
CRC-32 of the data). The file is written to a temporary name and renamed into place.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np

from ..errors import KeyposeError
from ..outputs import write_bytes

MAGIC = b"KPWEIGHT"
FORMAT_VERSION = 2  # 2: the prefix holds the header's CRC-32; version 1 is still read
ALIGNMENT = 64


class WeightFileError(KeyposeError):
    """A weight file is missing, truncated, corrupt, of another version, or does not fit the
    architecture in its header."""


def load_engine(engine_class_name: str, path: str | Path, threads: int):
    """A C++ engine (``_core.<engine_class_name>``) loaded from a weight file, its errors as
    :class:`WeightFileError`, with its OpenMP thread count set; returns (engine, header dict)."""
    from .. import _core

    try:
        engine = getattr(_core, engine_class_name)(str(path))
    except _core.WeightFileError as error:
        raise WeightFileError(str(error)) from None
    engine.threads = int(threads)
    return engine, json.loads(engine.header)


def _pad(n: int) -> int:
    return (-n) % ALIGNMENT


def write_weight_file(path: str | Path, header: dict, tensors: dict[str, np.ndarray]) -> Path:
    """Writes named float32 tensors and a JSON header (without the tensor table, which is
    added here) atomically to ``path``."""
    path = Path(path)
    for key in ("tensors", "data_bytes", "data_crc32"):
        if key in header:
            raise ValueError(f"write_weight_file: header key {key!r} is filled in by the writer")
    table, chunks, offset = [], [], 0
    for name, value in tensors.items():
        array = np.ascontiguousarray(np.asarray(value, dtype="<f4"))
        if not np.isfinite(array).all():
            raise WeightFileError(f"tensor {name!r} holds non-finite values; refusing to export")
        pad = _pad(offset)
        if pad:
            chunks.append(b"\0" * pad)
            offset += pad
        raw = array.tobytes()
        table.append(
            {"name": name, "dtype": "float32", "shape": list(array.shape), "offset": offset, "nbytes": len(raw)}
        )
        chunks.append(raw)
        offset += len(raw)
    data = b"".join(chunks)
    full = {
        "format": "keypose-weights",
        **header,
        "tensors": table,
        "data_bytes": len(data),
        "data_crc32": zlib.crc32(data) & 0xFFFFFFFF,
    }
    text = json.dumps(full, separators=(",", ":"), allow_nan=False).encode("utf-8")
    prefix = MAGIC + struct.pack("<IQI", FORMAT_VERSION, len(text), zlib.crc32(text) & 0xFFFFFFFF) + text
    blob = prefix + b"\0" * _pad(len(prefix)) + data

    return write_bytes(path, blob)


def read_weight_file(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, {name: float32 array}) of a weight file, read and checked by the C++ reader."""
    from .. import _core

    try:
        text, tensors = _core.nn_read_weight_file(str(path))
    except _core.WeightFileError as error:
        raise WeightFileError(str(error)) from None
    return json.loads(text), dict(tensors)


def training_commit() -> str:
    """The git commit of the keypose sources ("+dirty" when modified), or "unknown"."""
    env = os.environ.get("KEYPOSE_COMMIT")
    if env:
        return env
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        return commit + ("+dirty" if status else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
