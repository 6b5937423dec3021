"""The wheel without its extras: the manylinux wheel of `make wheel`, built from this checkout and
installed into a fresh virtual environment (no torch, diffusers, robosuite or mujoco), imports
and labels a file exactly as the development install does, with the system's MuJoCo, FCL and
the other libraries the extension links out of reach (it loads the copies in keypose.libs/),
and the commands that need an extra say which one.

The fresh environment gets only the wheel's own dependencies, from pip's cache or PyPI.
"""

from __future__ import annotations

import os
import re
import shutil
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
    # Not this process's Python path or venv, nor an outer make's flags (make wheel is a new make).
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "VIRTUAL_ENV", "MAKEFLAGS", "MFLAGS", "MAKELEVEL")
    }
    return subprocess.run([str(a) for a in argv], capture_output=True, text=True, env=env, **kwargs)


# The system libraries a manylinux wheel may take from the machine (auditwheel's policy lists
# them); everything else the extension loads must be the wheel's own copy.
SYSTEM_LIBRARIES = {
    "linux-vdso",
    "ld-linux-x86-64",
    "libc",
    "libm",
    "libstdc++",
    "libgcc_s",
    "libz",
    "libpthread",
    "libdl",
    "librt",
}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The manylinux wheel of this checkout, built by `make wheel` (pip wheel, auditwheel repair)."""
    wheels = tmp_path_factory.mktemp("wheels")
    built = run(["make", "-s", "-C", ROOT, "wheel", f"WHEEL_DIR={wheels}"], timeout=1200)
    assert built.returncode == 0, (built.stdout + built.stderr)[-3000:]
    (found,) = wheels.glob("keypose-*.whl")
    return found


@pytest.fixture(scope="module")
def fresh_env(wheel, tmp_path_factory) -> Path:
    """A new virtual environment with the wheel of this checkout and nothing else."""
    env_dir = tmp_path_factory.mktemp("install") / "venv"
    venv.EnvBuilder(with_pip=True, clear=True).create(env_dir)
    installed = run([env_dir / "bin" / "python", "-m", "pip", "install", "-q", wheel], timeout=1200)
    assert installed.returncode == 0, installed.stderr[-3000:]
    return env_dir


def loaded_libraries(extension: Path) -> dict[str, Path]:
    """ldd of a shared object: each library it loads (directly or not), by name, and its file."""
    out = run(["ldd", extension])
    assert out.returncode == 0, out.stderr
    assert "not found" not in out.stdout, out.stdout
    found = {}
    for line in out.stdout.splitlines():
        m = re.match(r"\s*(\S+)(?: => (\S+))?", line)
        path = m.group(2) or (m.group(1) if m.group(1).startswith("/") else None)
        if path:
            found[Path(m.group(1)).name] = Path(path)
    return found


def base_name(soname: str) -> str:
    """libmujoco-8e561b7b.so.2.2.2 and libmujoco.so.2.2.2 -> libmujoco."""
    return re.sub(r"(-[0-9a-f]{8})?\.so.*$", "", soname)


def extension_of(python: Path) -> Path:
    out = run([python, "-c", "import keypose._core as c; print(c.__file__)"])
    assert out.returncode == 0, out.stderr
    return Path(out.stdout.strip())


def label_and_compare(keypose: Path, tmp_path: Path, wrap=()) -> None:
    """keypose label with `keypose` (under the command prefix `wrap`) gives the labels that the
    development install gives, array for array."""
    data = write_synthetic_dataset(tmp_path / "demos.hdf5", n_demos=4, seed=3)
    ours = run([sys.executable, "-m", "keypose.cli", "label", data, "-o", tmp_path / "dev.hdf5"])
    assert ours.returncode == 0, ours.stderr
    theirs = run([*wrap, keypose, "label", data, "-o", tmp_path / "wheel.hdf5"])
    assert theirs.returncode == 0, theirs.stderr
    with h5py.File(tmp_path / "dev.hdf5", "r") as a, h5py.File(tmp_path / "wheel.hdf5", "r") as b:
        names = []
        a.visit(names.append)
        datasets = [n for n in names if isinstance(a[n], h5py.Dataset)]
        assert any(n.endswith("keypose_frames") or "keypose" in n for n in datasets), datasets
        for name in datasets:
            assert name in b, name
            np.testing.assert_array_equal(a[name][()], b[name][()], err_msg=name)


def test_wheel_without_extras_labels_like_the_development_install(fresh_env, tmp_path):
    python = fresh_env / "bin" / "python"
    probe = run(
        [
            python,
            "-c",
            "import importlib.util as u, keypose; "
            "print(keypose.__file__); "
            "print(*[m for m in ('torch', 'diffusers', 'robosuite', 'mujoco') if u.find_spec(m)])",
        ]
    )
    assert probe.returncode == 0, probe.stderr
    where, present = (probe.stdout.splitlines() + [""])[:2]
    assert Path(where).is_relative_to(fresh_env), where  # the wheel's copy, not this checkout's
    assert present == "", f"extras installed without being asked for: {present}"
    label_and_compare(fresh_env / "bin" / "keypose", tmp_path)


def test_the_wheel_is_manylinux_and_its_extension_loads_only_the_bundled_libraries(wheel, fresh_env):
    assert re.search(r"-manylinux_\d+_\d+_x86_64\.whl$", wheel.name), wheel.name
    extension = extension_of(fresh_env / "bin" / "python")
    bundled = (extension.parent.parent / "keypose.libs").resolve()
    libraries = loaded_libraries(extension)
    inside = {base_name(n) for n, p in libraries.items() if p.resolve().is_relative_to(bundled)}
    outside = {n: str(p) for n, p in libraries.items() if not p.resolve().is_relative_to(bundled)}
    assert {"libmujoco", "libfcl", "libccd", "liboctomap", "liboctomath", "libgomp"} <= inside, libraries
    assert {base_name(n) for n in outside} <= SYSTEM_LIBRARIES, outside


def test_the_wheel_labels_with_the_system_libraries_hidden(fresh_env, tmp_path):
    """In a mount namespace (unshare) every library file that the development install's extension
    loads beyond the manylinux system libraries (Debian's MuJoCo, FCL, libccd, octomap, ...) is
    covered by an empty file: the development install can no longer import its extension, the
    wheel still labels exactly as it does."""
    if shutil.which("unshare") is None or run(["unshare", "--mount", "true"]).returncode != 0:
        pytest.skip("no mount namespace here (unshare --mount needs root); the ldd test stands alone")
    system = {
        p.resolve()
        for n, p in loaded_libraries(extension_of(Path(sys.executable))).items()
        if base_name(n) not in SYSTEM_LIBRARIES
    }
    assert any(base_name(p.name) == "libmujoco" for p in system), system
    empty = tmp_path / "empty"
    empty.write_bytes(b"")
    # unshare --mount ... bash -c SCRIPT hide EMPTY FILE... -- COMMAND...: the mounts stay inside.
    hide = [
        "unshare",
        "--mount",
        "--propagation",
        "private",
        "bash",
        "-c",
        'e=$1; shift; while [ "$1" != -- ]; do mount --bind "$e" "$1" || exit 97; shift; done; shift; exec "$@"',
        "hide",
        empty,
        *sorted(system),
        "--",
    ]

    control = run([*hide, sys.executable, "-c", "import keypose._core"])
    assert control.returncode not in (0, 97), control.stderr
    assert "libmujoco" in control.stderr or "too short" in control.stderr, control.stderr
    label_and_compare(fresh_env / "bin" / "keypose", tmp_path, wrap=hide)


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
    listed = next(
        node.value
        for node in tree.body
        if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "__all__"
    )
    names = set(ast.literal_eval(listed))
    built = {n for n in dir(_core) if not n.startswith("_")}
    assert names == built, f"run make stubs: missing {sorted(built - names)}, stale {sorted(names - built)}"
