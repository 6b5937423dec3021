"""The wheel without its extras: built from this checkout, installed into a fresh virtual
environment (no torch, diffusers, robosuite or mujoco), it imports and labels a file exactly as
the development install does, and the commands that need an extra say which one.

The fresh environment gets only the wheel's own dependencies, from pip's cache or PyPI.
"""
from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import h5py
import numpy as np
import pytest

from keypose.sim.synthetic import write_synthetic_dataset

ROOT = Path(__file__).resolve().parents[2]


def run(argv, **kwargs) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(a) for a in argv], capture_output=True, text=True, env=env, **kwargs)


@pytest.fixture(scope="module")
def fresh_env(tmp_path_factory) -> Path:
    """A new virtual environment with the wheel of this checkout and nothing else."""
    tmp = tmp_path_factory.mktemp("install")
    wheels = tmp / "wheels"
    built = run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", wheels,
                 ROOT], timeout=1200)
    assert built.returncode == 0, built.stderr[-3000:]
    (wheel,) = wheels.glob("keypose-*.whl")
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=True, clear=True).create(env_dir)
    installed = run([env_dir / "bin" / "python", "-m", "pip", "install", "-q", wheel], timeout=1200)
    assert installed.returncode == 0, installed.stderr[-3000:]
    return env_dir


def test_wheel_without_extras_labels_like_the_development_install(fresh_env, tmp_path):
    python = fresh_env / "bin" / "python"
    probe = run([python, "-c", "import importlib.util as u, keypose; "
                 "print(keypose.__file__); "
                 "print(*[m for m in ('torch', 'diffusers', 'robosuite', 'mujoco') if u.find_spec(m)])"])
    assert probe.returncode == 0, probe.stderr
    where, present = (probe.stdout.splitlines() + [""])[:2]
    assert Path(where).is_relative_to(fresh_env), where  # the wheel's copy, not this checkout's
    assert present == "", f"extras installed without being asked for: {present}"

    data = write_synthetic_dataset(tmp_path / "demos.hdf5", n_demos=4, seed=3)
    ours = run([sys.executable, "-m", "keypose.cli", "label", data, "-o", tmp_path / "dev.hdf5"])
    assert ours.returncode == 0, ours.stderr
    theirs = run([fresh_env / "bin" / "keypose", "label", data, "-o", tmp_path / "wheel.hdf5"])
    assert theirs.returncode == 0, theirs.stderr
    with h5py.File(tmp_path / "dev.hdf5", "r") as a, h5py.File(tmp_path / "wheel.hdf5", "r") as b:
        names = []
        a.visit(names.append)
        datasets = [n for n in names if isinstance(a[n], h5py.Dataset)]
        assert any(n.endswith("keypose_frames") or "keypose" in n for n in datasets), datasets
        for name in datasets:
            assert name in b, name
            np.testing.assert_array_equal(a[name][()], b[name][()], err_msg=name)


def test_commands_that_need_an_extra_name_it(fresh_env, tmp_path):
    keypose = fresh_env / "bin" / "keypose"
    out = run([keypose, "train", "policy", tmp_path / "labels.hdf5", "--kind", "dp", "-o", tmp_path / "p.ckpt"])
    assert out.returncode == 2
    assert "pip install 'keypose[train]'" in out.stderr, out.stderr
    out = run([keypose, "demos", "--task", "can", "-n", "1", "-o", tmp_path / "d.hdf5"])
    assert out.returncode == 2
    assert "keypose[sim]" in out.stderr, out.stderr


def test_the_type_stubs_name_every_symbol_of_the_compiled_module():
    """python/keypose/_core.pyi (make stubs) is current: it lists exactly the module's public
    names, so editors and type checkers see the API that is built."""
    import ast

    from keypose import _core

    stub = ROOT / "python" / "keypose" / "_core.pyi"
    tree = ast.parse(stub.read_text())
    listed = next(node.value for node in tree.body if isinstance(node, ast.AnnAssign)
                  and getattr(node.target, "id", "") == "__all__")
    names = set(ast.literal_eval(listed))
    built = {n for n in dir(_core) if not n.startswith("_")}
    assert names == built, f"run make stubs: missing {sorted(built - names)}, stale {sorted(names - built)}"
