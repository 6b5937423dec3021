"""What the predictor and the policies share: the normaliser, the weight file (one writer, the
core's reader, the engine loader), checkpoints and devices; the Python side of ``cpp/src/nn``."""

from .checkpoint import machine_record, read_checkpoint, resolve_device, save_checkpoint
from .normaliser import MinMax
from .weights import WeightFileError, load_engine, read_weight_file, training_commit, write_weight_file

__all__ = [
    "MinMax",
    "WeightFileError",
    "load_engine",
    "machine_record",
    "read_checkpoint",
    "read_weight_file",
    "resolve_device",
    "save_checkpoint",
    "training_commit",
    "write_weight_file",
]
