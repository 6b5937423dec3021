"""Writing output files: whole or not at all, never over what is not a regular file, with the
permissions an ordinary ``open(path, "w")`` would give.

Every writer of keypose goes through :func:`atomic_output`: the content is written to a
temporary file beside the destination (named ``.<name>.<pid>.<random>.tmp``), which is renamed
over the destination only once complete. An exception, Ctrl-C or SIGTERM during the write
deletes the temporary file and leaves the destination as it was; temporaries left by a process
that was killed outright (SIGKILL) are removed by the next write to the same destination.
"""

from __future__ import annotations

import os
import re
import signal
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import KeyposeError


def check_output_path(path: str | Path) -> Path:
    """``path`` as a Path; a KeyposeError when something that is not a regular file (a device
    such as /dev/null, a FIFO, a directory) is already there."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise KeyposeError(f"{path}: exists and is not a regular file; refusing to replace it (write to a file)")
    return path


def _umask() -> int:
    """The process's umask (reading it means setting it, so it is set back at once)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def ordinary_permissions(path: str | Path) -> None:
    """Gives a file 0666 less the umask (mkstemp makes its files 0600)."""
    os.chmod(path, 0o666 & ~_umask())


def _temporary_pattern(path: Path) -> re.Pattern:
    return re.compile(rf"^\.{re.escape(path.name)}\.(\d+)\.[^.]+\.tmp$")


def remove_stale_temporaries(path: Path) -> None:
    """Deletes temporaries of ``path`` whose writing process no longer runs."""
    pattern = _temporary_pattern(path)
    for candidate in path.parent.glob(f".{path.name}.*.tmp"):
        match = pattern.match(candidate.name)
        if not match or int(match.group(1)) == os.getpid():
            continue
        try:
            os.kill(int(match.group(1)), 0)
        except ProcessLookupError:
            candidate.unlink(missing_ok=True)
        except (PermissionError, OverflowError):  # alive under another user, or not a pid
            pass


def new_temporary(path: Path) -> Path:
    """An empty temporary file beside ``path`` (the directory is made if needed)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    os.close(handle)
    return Path(temporary)


def publish(temporary: str | Path, path: str | Path) -> None:
    """Gives a finished temporary file the ordinary permissions and renames it into place."""
    check_output_path(path)
    ordinary_permissions(temporary)
    os.replace(temporary, path)


class _Interrupts:
    """While a write runs: SIGTERM and SIGINT raise KeyboardInterrupt (SIGTERM would otherwise
    end the process without unwinding), and are remembered, so that an interrupt some library
    swallowed (h5py ignores exceptions raised inside its finalisers) still stops the publish."""

    def __init__(self) -> None:
        self.caught = None
        self._previous = {}

    def __enter__(self) -> "_Interrupts":
        if threading.current_thread() is threading.main_thread():  # only it may set handlers
            for signum in (signal.SIGTERM, signal.SIGINT):
                self._previous[signum] = signal.signal(signum, self._interrupt)
        return self

    def _interrupt(self, signum, frame):
        self.caught = signum
        raise KeyboardInterrupt(f"signal {signum}")

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


@contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yields the temporary path to write; publishes it over ``path`` when the block ends
    normally, deletes it when it raises or was interrupted (Ctrl-C, SIGTERM)."""
    path = check_output_path(path)
    temporary = new_temporary(path)
    try:
        with _Interrupts() as interrupts:
            yield temporary
            if interrupts.caught is not None:
                raise KeyboardInterrupt(f"signal {interrupts.caught}")
            publish(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically (see :func:`atomic_output`)."""
    with atomic_output(path) as temporary:
        with open(temporary, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    """Writes UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


@contextmanager
def atomic_directory(path: str | Path, replaceable) -> Iterator[Path]:
    """Yields an empty temporary directory beside ``path`` to fill; when the block ends normally
    it takes the place of ``path`` (whose old content, if any, is removed afterwards). An
    existing ``path`` is replaced only when ``replaceable(path)`` is true (a folder this tool
    wrote before); an exception or interrupt removes the temporary directory."""
    import shutil

    path = Path(path)
    if path.exists() and not (path.is_dir() and not path.is_symlink() and replaceable(path)):
        raise KeyposeError(f"{path}: exists and is not a folder keypose wrote; refusing to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent))
    os.chmod(temporary, 0o777 & ~_umask())  # mkdtemp makes its folders 0700
    old = None
    try:
        with _Interrupts() as interrupts:
            yield temporary
            if interrupts.caught is not None:
                raise KeyboardInterrupt(f"signal {interrupts.caught}")
            if path.exists():
                old = path.with_name(f".{path.name}.{os.getpid()}.old.tmp")
                os.replace(path, old)
            os.replace(temporary, path)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        if old is not None and not path.exists():
            os.replace(old, path)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
