"""Checkpoints of the PyTorch trainers (written atomically, checked by format and version on
read), the training device and the machine a run names in its record. torch is imported when
called: the engines and the labeller run without it."""

from __future__ import annotations

from pathlib import Path

from ..errors import KeyposeError
from ..outputs import atomic_output


def save_checkpoint(path: Path, state: dict) -> Path:
    import torch

    path = Path(path)
    with atomic_output(path) as temporary:
        torch.save(state, temporary)
    return path


def read_checkpoint(path: str | Path, fmt: str, version: int, what: str) -> dict:
    """A checkpoint written by save_checkpoint, checked to be of format `fmt` and `version`."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise KeyposeError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # torch raises many kinds on a corrupt file
        raise KeyposeError(f"{path}: not a readable checkpoint ({error})") from None
    if not isinstance(state, dict) or state.get("format") != fmt:
        raise KeyposeError(f"{path}: not a keypose {what} checkpoint")
    if state.get("version") != version:
        raise KeyposeError(f"{path}: checkpoint version {state.get('version')}, this keypose reads {version}")
    return state


def resolve_device(name: str) -> "torch.device":  # noqa: F821 (imported when called)
    """The device named "auto" (CUDA when present, else the CPU), "cpu", "cuda", "cuda:1" ..."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise KeyposeError(f"device {name!r} requested but CUDA is not available")
    return torch.device(name)


def machine_record() -> dict:
    """The machine a run trained on, as the record names it: CPU model, the instruction set of
    the engine's kernels, cores, PyTorch's version and threads."""
    import os
    import platform

    import torch

    from .. import _core

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model,
        "simd": _core.nn_simd_level(),
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
