"""Re-render a demonstration from its saved states, with each frame's index drawn on it.

The frames are what the VLM reads (and what people look at): images of a fixed camera sampled
uniformly in time, each stamped with its trajectory frame index (0-indexed, 20 Hz), so that any
frame the VLM names maps back to the trajectory without arithmetic on sampled indices.
"""

from __future__ import annotations

import glob
import json
import os
import warnings
from pathlib import Path

import numpy as np

from ..errors import DatasetError, KeyposeError
from ..progress import progress as progress_bar
from ..robomimic import RobomimicDataset
from .env import CONTROL_FREQ, SimError

FRAME_PATTERN = "frame_{:05d}.png"
MANIFEST = "frames.json"


def configure_gl() -> str:
    """Choose MuJoCo's OpenGL backend before robosuite is imported; returns the choice.

    A value already in ``MUJOCO_GL`` is kept. Otherwise EGL when a GPU device node exists, else
    OSMesa (software rendering; Debian's libosmesa6), which works on any machine.
    """
    backend = os.environ.get("MUJOCO_GL")
    if not backend:
        has_gpu = os.path.exists("/dev/nvidia0") or bool(glob.glob("/dev/dri/renderD*"))
        backend = "egl" if has_gpu else "osmesa"
        os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend if backend in ("egl", "osmesa") else "")
    if not os.environ["PYOPENGL_PLATFORM"]:
        del os.environ["PYOPENGL_PLATFORM"]
    return backend


def sample_frames(
    num_samples: int, fps: float, source_fps: float = CONTROL_FREQ, include_last: bool = True
) -> list[int]:
    """Trajectory frames sampled uniformly at ``fps`` from a ``source_fps`` recording.

    Frame 0 is always included, and the last frame too with ``include_last`` (so the outcome is
    visible).
    """
    if num_samples < 1:
        raise KeyposeError("cannot sample frames of an empty demo")
    if not fps > 0:
        raise KeyposeError(f"fps must be positive, got {fps}")
    step = source_fps / fps
    frames = sorted({int(round(k * step)) for k in range(int(np.floor((num_samples - 1) / step)) + 1)})
    frames = [f for f in frames if f < num_samples]
    if include_last and frames[-1] != num_samples - 1:
        frames.append(num_samples - 1)
    return frames


def stamp(image: np.ndarray, text: str) -> "PIL.Image.Image":  # noqa: F821 (PIL is imported when called)
    """A PIL image of ``image`` with ``text`` in a dark box at the top-left corner."""
    from PIL import Image, ImageDraw, ImageFont

    picture = Image.fromarray(np.ascontiguousarray(image))
    draw = ImageDraw.Draw(picture)
    size = max(12, picture.height // 14)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow older than 10.1 has one bitmap size
        font = ImageFont.load_default()
    left, top, right, bottom = draw.textbbox((0, 0), text, font=font)
    pad = max(2, size // 5)
    draw.rectangle([0, 0, right - left + 2 * pad, bottom - top + 2 * pad], fill=(0, 0, 0))
    draw.text((pad - left, pad - top), text, fill=(255, 255, 255), font=font)
    return picture


def render_demo(
    dataset: str | Path,
    demo: str | int,
    out_dir: str | Path,
    fps: float = 10.0,
    camera: str = "agentview",
    size: int = 512,
    force: bool = False,
    progress: bool = True,
) -> list[Path]:
    """Render ``demo`` of a robomimic dataset into ``out_dir``; returns the PNG paths.

    Writes ``frame_NNNNN.png`` (NNNNN = trajectory frame index) and ``frames.json`` (the source,
    the camera, the rates and the list of frames). Existing frames in ``out_dir`` are an error
    unless ``force``, which deletes them first.
    """
    configure_gl()

    dataset = Path(dataset)
    with RobomimicDataset(dataset) as ds:
        name = ds.resolve(demo)
        group = ds.group(name)
        if "states" not in group:
            raise DatasetError(f"{dataset}: {name}: missing 'states'; cannot re-render")
        states = np.asarray(group["states"][()], dtype=np.float64)
        if states.ndim != 2 or len(states) == 0:
            raise DatasetError(f"{dataset}: {name}: 'states' has shape {states.shape}")
        model_file = group.attrs.get("model_file")
        env_args = ds.env_args
    if not env_args:
        raise DatasetError(f"{dataset}: data attribute 'env_args' is missing; cannot re-render")

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    old = sorted(out_dir.glob("frame_*.png"))
    if old and not force:
        raise KeyposeError(
            f"{out_dir} already holds {len(old)} frame_*.png files; "
            "choose another directory or pass --force to replace them"
        )
    for path in old:
        path.unlink()

    frames = sample_frames(len(states), fps)
    written = []
    try:
        bar = progress_bar(len(frames), desc="render", unit="frame", enabled=progress)
        for t, image in rendered_states(
            states,
            frames,
            env_args=env_args,
            model_file=model_file,
            camera=camera,
            size=size,
            where=f"{dataset}: {name}",
        ):
            path = out_dir / FRAME_PATTERN.format(t)
            stamp(image, str(t)).save(path)
            written.append(path)
            bar.update(1)
        bar.close()
    except (SimError, DatasetError):
        raise
    except Exception as error:  # OpenGL context failures are the usual cause
        raise SimError(
            f"rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')}: "
            f"{type(error).__name__}: {error}; on a machine without a GPU install "
            "libosmesa6 and set MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa"
        ) from error
    manifest = {
        "dataset": str(dataset),
        "demo": name,
        "camera": camera,
        "size": size,
        "fps": fps,
        "source_fps": CONTROL_FREQ,
        "num_samples": len(states),
        "frames": frames,
        "files": [p.name for p in written],
    }
    (out_dir / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return written


def rendered_states(
    states: np.ndarray, frames: list[int], *, env_args: dict, model_file, camera: str, size: int, where: str
):
    """Yields ``(t, pixels)`` for each frame ``t``: the scene reset to ``states[t]`` and rendered
    offscreen, ``(size, size, 3)`` uint8, upright. ``where`` names the demo in errors."""
    configure_gl()
    from .env import env_from_args, load_model_xml, set_state

    env = env_from_args(env_args, render=True, camera=camera, size=size)
    try:
        env.reset()
        if model_file:
            try:
                load_model_xml(env, model_file if isinstance(model_file, str) else model_file.decode())
            except SimError as error:
                warnings.warn(f"{where}: {error}; rendering with the environment's own model")
        for t in frames:
            try:
                set_state(env, states[t])
            except SimError as error:
                raise DatasetError(f"{where}: frame {t}: {error}") from None
            yield t, env.sim.render(camera_name=camera, width=size, height=size)[::-1]
    finally:
        env.close()
