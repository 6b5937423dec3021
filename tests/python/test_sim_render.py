"""`keypose render`: frames re-rendered offscreen from saved states, stamped with their index."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("robosuite")
PIL = pytest.importorskip("PIL.Image")

from keypose.sim.generate import generate  # noqa: E402


def _cli(*args, timeout=300):
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "osmesa")  # software rendering works on any machine
    env.setdefault("PYOPENGL_PLATFORM", env["MUJOCO_GL"])
    return subprocess.run(
        [sys.executable, "-m", "keypose.cli", *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_render_writes_stamped_frames(tmp_path):
    dataset = tmp_path / "can.hdf5"
    generate("can", 1, seed=5, out=dataset, workers=1, progress=False)
    out = tmp_path / "frames"
    result = _cli("render", str(dataset), "--demo", "0", "--fps", "0.5", "--size", "96", "--quiet", "-o", str(out))
    assert result.returncode == 0, result.stderr
    manifest = json.loads((out / "frames.json").read_text())
    frames = manifest["frames"]
    assert frames[0] == 0 and frames[1] == 40 and frames[-1] == manifest["num_samples"] - 1
    assert manifest["files"] == [f"frame_{t:05d}.png" for t in frames]
    first = np.asarray(PIL.open(out / manifest["files"][0]).convert("RGB"))
    last = np.asarray(PIL.open(out / manifest["files"][-1]).convert("RGB"))
    assert first.shape == (96, 96, 3)
    assert first.std() > 10  # a scene, not a blank image
    assert np.abs(first[20:].astype(int) - last[20:].astype(int)).mean() > 1  # the scene changed
    # The index is drawn as white text on a black box in the top-left corner.
    corner = first[:10, :10]
    assert (corner.max(axis=2) < 40).mean() > 0.4 and corner.max() > 200

    # Frames already in the directory are not silently mixed with new ones.
    again = _cli("render", str(dataset), "--fps", "1", "--quiet", "-o", str(out))
    assert again.returncode == 2 and "--force" in again.stderr
    missing = _cli("render", str(dataset), "--demo", "7", "--quiet", "-o", str(tmp_path / "x"))
    assert missing.returncode == 2 and "demo_7" in missing.stderr
