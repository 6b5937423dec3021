"""Output files: never over what is not a regular file, the permissions of an ordinary write,
nothing left behind by an interrupted write (keypose.outputs, used by every writer)."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import textwrap
import time

import pytest

import keypose
from keypose import cli
from keypose.outputs import atomic_output, write_text
from keypose.sim.synthetic import write_synthetic_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("out") / "demos.hdf5", n_demos=2, seed=2)


def test_special_files_are_not_replaced(dataset, tmp_path, capsys):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for target in (fifo, tmp_path):  # a FIFO, a directory
        assert cli.main(["label", str(dataset), "-o", str(target), "--quiet"]) == 2
        assert "exists and is not a regular file" in capsys.readouterr().err
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]  # no temporary left
    if os.path.exists("/dev/null"):
        with pytest.raises(keypose.KeyposeError, match="not a regular file"):
            write_text("/dev/null", "x")
        assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_outputs_get_the_permissions_of_an_ordinary_write(dataset, tmp_path):
    mask = os.umask(0o027)
    try:
        label_file = tmp_path / "labels.hdf5"
        keypose.write_labels(keypose.label(dataset, progress=False), label_file)
        text = write_text(tmp_path / "note.txt", "hello\n")
        for path in (label_file, text):
            assert stat.S_IMODE(os.stat(path).st_mode) == 0o640, path
    finally:
        os.umask(mask)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_output(target) as temporary:
            temporary.write_text("half")
            raise RuntimeError("stop")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_temporaries_of_killed_writers_are_removed_by_the_next_write(tmp_path):
    target = tmp_path / "out.txt"
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    child.kill()
    child.wait()
    stale = tmp_path / f".out.txt.{child.pid}.abcd.tmp"  # a writer that was SIGKILLed
    stale.write_text("junk")
    mine = tmp_path / f".out.txt.{os.getpid()}.efgh.tmp"  # a live writer's (this process)
    mine.write_text("in progress")
    write_text(target, "new")
    assert target.read_text() == "new"
    assert not stale.exists() and mine.exists()


def test_sigterm_during_a_write_removes_the_temporary(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        from keypose.outputs import atomic_output
        with atomic_output({str(tmp_path / "out.bin")!r}) as temporary:
            temporary.write_bytes(b"x" * 1000)
            print("writing", flush=True)
            time.sleep(30)
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=env)
    assert child.stdout.readline().strip() == b"writing"
    time.sleep(0.2)
    child.send_signal(signal.SIGTERM)
    child.wait(timeout=30)
    assert child.returncode != 0
    assert list(tmp_path.iterdir()) == []


def test_an_interrupt_swallowed_during_the_write_still_stops_the_publish(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_output(target) as temporary:
            temporary.write_text("new")
            try:  # as h5py's finalisers do with an exception raised inside them
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(1)
            except KeyboardInterrupt:
                pass
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
