"""The images the VLM reads: frames of one demo, sampled uniformly, each with its number drawn on.

Sources (``source=``):

- ``"obs"``: camera images stored in the dataset (``obs/<key>``, e.g. robomimic's
  ``agentview_image``);
- ``"render"``: re-rendered offscreen in robosuite from the demo's saved ``states`` (needs the
  simulator, and ``MUJOCO_GL=osmesa`` on a machine without a GPU);
- ``"frames"``: a folder written by ``keypose render`` (its ``frames.json`` lists the frames;
  those images carry trajectory frame numbers, so the VLM answers with those);
- ``"schematic"``: a drawing of the end-effector path, the gripper opening and the object, for
  datasets with neither images nor a simulator (synthetic data, tests); a VLM reads real camera
  frames far better;
- ``"auto"``: the first of frames (when a folder is given), obs, render, schematic that the
  dataset allows.
"""

from __future__ import annotations

import base64
import io
import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import DEMO_DT
from ..errors import DatasetError, KeyposeError
from ..progress import progress as progress_bar
from .parse import SampledFrames

IMAGE_SOURCES = ("auto", "obs", "render", "frames", "schematic")
#: Recording rate of robomimic demonstrations (DESIGN section 3).
SOURCE_FPS = 1.0 / DEMO_DT


def sample_frame_indices(
    num_frames: int, fps: float | None = None, count: int | None = None, source_fps: float = SOURCE_FPS
) -> list[int]:
    """Frames sampled uniformly: at ``fps`` (frame 0, then every ``source_fps / fps`` frames,
    and the last frame so the outcome is seen), or ``count`` frames spread from the first to the
    last. Exactly one of ``fps`` and ``count``."""
    if num_frames < 1:
        raise KeyposeError("cannot sample frames of an empty demo")
    if (fps is None) == (count is None):
        raise KeyposeError("give either a sampling rate (fps) or a number of frames (count)")
    if count is not None:
        if count < 1:
            raise KeyposeError(f"the number of frames must be >= 1, got {count}")
        count = min(count, num_frames)
        if count == 1:
            return [0]
        return sorted({int(round(x)) for x in np.linspace(0, num_frames - 1, count)})
    if not fps > 0:
        raise KeyposeError(f"fps must be positive, got {fps}")
    step = source_fps / fps
    frames = sorted(
        {min(num_frames - 1, int(round(k * step))) for k in range(int(np.floor((num_frames - 1) / step)) + 1)}
    )
    if frames[-1] != num_frames - 1:
        frames.append(num_frames - 1)
    return frames


@dataclass
class DemoImages:
    """The images of one demo and what they show."""

    images: list  # PIL images, image k shows trajectory frame sampled.frames[k]
    sampled: SampledFrames
    source: str  # which source made them
    source_fps: float = SOURCE_FPS  # the demo's recording rate


def stamp(image, text: str):
    """The image (PIL or array) with ``text`` in a dark box at its top-left corner."""
    from ..sim.render import stamp as draw_label

    return draw_label(np.asarray(image.convert("RGB") if hasattr(image, "convert") else image), text)


def to_data_url(image, quality: int = 90) -> str:
    """A ``data:image/jpeg;base64,...`` URL of a PIL image."""
    buffer = io.BytesIO()
    image.convert("RGB").save(buffer, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def schematic_frames(
    eef_pos: np.ndarray,
    gripper_qpos: np.ndarray,
    frames: list[int],
    size: int = 384,
    object_pos: np.ndarray | None = None,
    progress: bool = False,
) -> list:
    """Drawings of the demo at each frame: top view (x-y) above, side view (x-z) below, the
    whole path in grey, the path so far in blue, the gripper as a circle (filled when closed,
    with its opening as a bar on the right), the object as a green square."""
    from PIL import Image, ImageDraw

    eef_pos = np.asarray(eef_pos, dtype=float)
    width = np.asarray(gripper_qpos, dtype=float) @ np.array([1.0, -1.0])
    points = eef_pos if object_pos is None else np.concatenate([eef_pos, object_pos])
    low, high = points.min(axis=0), points.max(axis=0)
    span = float(max(np.max(high - low), 1e-3)) * 1.15
    centre = (low + high) / 2
    panel = size // 2
    full = max(float(width.max()), 1e-6)

    def to_pixel(p, axes, top):
        u = (p[axes[0]] - centre[axes[0]]) / span + 0.5
        v = (p[axes[1]] - centre[axes[1]]) / span + 0.5
        return (12 + u * (size - 40), top + 4 + (1 - v) * (panel - 8))

    images = []
    with progress_bar(len(frames), desc="drawing", unit="frame", enabled=progress, leave=False) as bar:
        for t in frames:
            picture = Image.new("RGB", (size, size), (250, 250, 248))
            draw = ImageDraw.Draw(picture)
            draw.line([(0, panel), (size, panel)], fill=(180, 180, 180))
            for axes, top, name in (((0, 1), 0, "top view"), ((0, 2), panel, "side view")):
                draw.text((size - 70, top + 4), name, fill=(120, 120, 120))
                path = [to_pixel(p, axes, top) for p in eef_pos[::2]]
                draw.line(path, fill=(200, 200, 200), width=1)
                done = [to_pixel(p, axes, top) for p in eef_pos[: t + 1 : 2]] + [to_pixel(eef_pos[t], axes, top)]
                if len(done) > 1:
                    draw.line(done, fill=(60, 110, 200), width=2)
                if object_pos is not None:
                    x, y = to_pixel(object_pos[t], axes, top)
                    draw.rectangle([x - 6, y - 6, x + 6, y + 6], fill=(60, 170, 80))
                x, y = to_pixel(eef_pos[t], axes, top)
                closed = width[t] < 0.5 * full
                draw.ellipse(
                    [x - 7, y - 7, x + 7, y + 7], outline=(200, 50, 50), width=2, fill=(200, 50, 50) if closed else None
                )
            opening = float(np.clip(width[t] / full, 0, 1))
            draw.rectangle([size - 18, size - 10 - opening * (size - 40), size - 8, size - 10], fill=(200, 50, 50))
            images.append(picture)
            bar.update(1)
    return images


def _render_states(
    dataset: Path,
    name: str,
    states: np.ndarray,
    model_file,
    env_args: dict,
    frames: list[int],
    camera: str,
    size: int,
    progress: bool,
) -> list:
    from ..sim.render import configure_gl, rendered_states

    configure_gl()
    from PIL import Image

    images = []
    with progress_bar(len(frames), desc="rendering", unit="frame", enabled=progress, leave=False) as bar:
        for _, pixels in rendered_states(
            states,
            frames,
            env_args=env_args,
            model_file=model_file,
            camera=camera,
            size=size,
            where=f"{dataset}: {name}",
        ):
            images.append(Image.fromarray(np.ascontiguousarray(pixels)))
            bar.update(1)
    return images


def _frames_folder(folder: Path, num_frames: int, name: str) -> tuple[list, list[int]]:
    from PIL import Image

    manifest = folder / "frames.json"
    try:
        info = json.loads(manifest.read_text())
        frames = [int(f) for f in info["frames"]]
        files = [str(f) for f in info["files"]]
    except FileNotFoundError:
        raise DatasetError(f"{folder}: no frames.json (write the folder with keypose render)") from None
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise DatasetError(f"{manifest}: not a keypose render manifest ({error})") from None
    if info.get("demo") not in (None, name):
        raise DatasetError(f"{folder} holds frames of {info.get('demo')}, not {name}")
    if len(files) != len(frames) or not frames:
        raise DatasetError(f"{manifest}: {len(frames)} frames but {len(files)} files")
    if frames[-1] >= num_frames:
        raise DatasetError(f"{manifest}: frame {frames[-1]} is past the end of {name} ({num_frames} frames)")
    images = []
    for file in files:
        try:
            with Image.open(folder / file) as image:
                images.append(image.convert("RGB"))
        except OSError as error:
            raise DatasetError(f"{folder / file}: cannot read the image ({error})") from None
    return images, frames


def demo_images(
    dataset: str | Path,
    demo: str,
    *,
    fps: float | None = 5.0,
    count: int | None = None,
    source: str = "auto",
    image_key: str | None = None,
    frames_dir: str | Path | None = None,
    camera: str = "agentview",
    size: int = 384,
    progress: bool = True,
) -> DemoImages:
    """The sampled, numbered images of ``demo`` (a name such as ``demo_0``) of a robomimic file
    or of an episode (``episode_0``) of a LeRobot dataset."""
    from ..lerobot import is_lerobot_dataset
    from ..robomimic import RobomimicDataset

    if source not in IMAGE_SOURCES:
        raise KeyposeError(f"unknown image source {source!r}; choose one of {', '.join(IMAGE_SOURCES)}")
    dataset = Path(dataset)
    if is_lerobot_dataset(dataset):
        return _lerobot_images(
            dataset, demo, fps=fps, count=count, source=source, image_key=image_key, size=size, progress=progress
        )
    with RobomimicDataset(dataset) as ds:
        demo = ds.resolve(demo)
        group = ds.group(demo)
        if "obs/robot0_eef_pos" not in group:
            raise DatasetError(f"{dataset}: {demo}: missing 'obs/robot0_eef_pos'")
        eef_pos = np.asarray(group["obs/robot0_eef_pos"][()], dtype=float)
        num_frames = len(eef_pos)
        if num_frames == 0:
            raise DatasetError(f"{dataset}: {demo}: the demo is empty")
        keys = [k for k in group["obs"] if k.endswith("_image")] if "obs" in group else []
        if image_key is not None and f"obs/{image_key}" not in group:
            raise DatasetError(
                f"{dataset}: {demo}: no image key obs/{image_key} (image keys: {', '.join(keys) or 'none'})"
            )
        try:
            env_args = ds.env_args
        except DatasetError:  # not JSON: no simulator to re-render with
            env_args = {}
        simulated = (
            "states" in group and isinstance(env_args, dict) and env_args.get("env_name") not in (None, "Synthetic")
        )
        chosen = source
        if source == "auto":
            if frames_dir is not None:
                chosen = "frames"
            elif image_key is not None or keys:
                chosen = "obs"
            elif simulated and _robosuite_available():
                chosen = "render"
            else:
                chosen = "schematic"
                warnings.warn(
                    f"{dataset}: {demo} has no camera images and cannot be re-rendered: "
                    "drawing schematic frames of the end-effector path (a VLM reads real "
                    "camera frames far better; see --images)"
                )
        if chosen == "frames":
            if frames_dir is None:
                raise KeyposeError("image source 'frames' needs a folder (--frames DIR)")
            images, frames = _frames_folder(Path(frames_dir), num_frames, demo)
            sampled = SampledFrames(tuple(frames), num_frames, labels="trajectory")
            # keypose render has drawn each frame's trajectory number already.
            return DemoImages(images, sampled, f"frames from {frames_dir}")
        frames = sample_frame_indices(num_frames, fps=fps if count is None else None, count=count)
        sampled = SampledFrames(tuple(frames), num_frames, labels="sampled", fps=fps if count is None else None)
        if chosen == "obs":
            if image_key is not None:
                key = image_key
            elif keys:
                key = "agentview_image" if "agentview_image" in keys else keys[0]
            else:
                raise DatasetError(
                    f"{dataset}: {demo}: no camera images (obs/*_image) in the dataset; choose another --images source"
                )
            from PIL import Image

            pixels = group["obs"][key]
            raw = [Image.fromarray(np.ascontiguousarray(np.asarray(pixels[t], dtype=np.uint8))) for t in frames]
            raw = [image.resize((size, size)) if image.size != (size, size) else image for image in raw]
            what = f"dataset images obs/{key}"
        elif chosen == "render":
            if not simulated:
                raise DatasetError(
                    f"{dataset}: {demo}: cannot re-render: the dataset has no simulator states or no robosuite env_args"
                )
            states = np.asarray(group["states"][()], dtype=np.float64)
            raw = _render_states(
                dataset, demo, states, group.attrs.get("model_file"), env_args, frames, camera, size, progress
            )
            what = f"robosuite camera {camera}"
        else:
            object_pos = None
            if "obs/object" in group and group["obs/object"].shape[-1] >= 10:
                object_pos = np.asarray(group["obs/object"][()], dtype=float)[:, 7:10]
            if "obs/robot0_gripper_qpos" not in group:
                raise DatasetError(f"{dataset}: {demo}: missing 'obs/robot0_gripper_qpos'")
            qpos = np.asarray(group["obs/robot0_gripper_qpos"][()], dtype=float)
            raw = schematic_frames(eef_pos, qpos, frames, size=size, object_pos=object_pos, progress=progress)
            what = "schematic drawing"
    images = [stamp(image, str(k)) for k, image in enumerate(raw)]
    return DemoImages(images, sampled, what)


def _lerobot_images(
    dataset: Path,
    demo: str,
    *,
    fps: float | None,
    count: int | None,
    source: str,
    image_key: str | None,
    size: int,
    progress: bool,
) -> DemoImages:
    """:func:`demo_images` of a LeRobot episode: frames of a camera feature (decoded from its
    video) or, without cameras, the schematic drawing."""
    from PIL import Image

    from ..lerobot import LeRobotFolder

    with LeRobotFolder(dataset) as ds:
        demo = ds.resolve(demo)
        num_frames = ds.attrs(demo)["length"]
        if num_frames == 0:
            raise DatasetError(f"{dataset}: {demo}: the episode is empty")
        keys = ds.camera_keys
        if image_key is not None and image_key not in keys:
            raise DatasetError(f"{dataset}: no camera feature {image_key!r} (cameras: {', '.join(keys) or 'none'})")
        chosen = source
        if source == "auto":
            chosen = "obs" if keys else "schematic"
            if not keys:
                warnings.warn(
                    f"{dataset} has no camera features: drawing schematic frames of the "
                    "end-effector path (a VLM reads real camera frames far better)"
                )
        if chosen in ("render", "frames"):
            raise KeyposeError(
                f"image source {chosen!r} is for robomimic files; a LeRobot dataset's "
                "frames come from its cameras (obs) or the schematic drawing"
            )
        frames = sample_frame_indices(num_frames, fps=fps if count is None else None, count=count, source_fps=ds.fps)
        sampled = SampledFrames(tuple(frames), num_frames, labels="sampled", fps=fps if count is None else None)
        if chosen == "obs":
            if not keys:
                raise DatasetError(f"{dataset}: no camera features (video or image); choose --images schematic")
            key = image_key or next((k for k in keys if "image" in k), keys[0])
            raw = [Image.fromarray(pixels) for pixels in ds.camera_frames(demo, key, frames)]
            raw = [image.resize((size, size)) if image.size != (size, size) else image for image in raw]
            what = f"dataset camera {key}"
        else:
            arrays = ds.read_demo(demo)
            raw = schematic_frames(
                arrays["eef_pos"],
                arrays["gripper_qpos"],
                frames,
                size=size,
                object_pos=arrays["object_pos"],
                progress=progress,
            )
            what = "schematic drawing"
    return DemoImages([stamp(image, str(k)) for k, image in enumerate(raw)], sampled, what, ds.fps)


def _robosuite_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("robosuite") is not None
