"""Atomic file writes (a reader never sees a half-written file) and inter-process file locks."""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Callable, Iterator

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None
    import msvcrt


def atomic_write(path: str | Path, write: Callable[[str], None], suffix: str = ".tmp") -> Path:
    """Call ``write(tmp_path)``, flush it to disk, then move the finished file over ``path``.

    The file gets the mode a plain ``open`` would give it (0666 less the umask; a temporary file
    starts as 0600), so that a shared sweep directory stays readable to its group. ``suffix`` of the
    temporary file: writers that pick the format from the extension (matplotlib, PIL) need the real one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        _fsync(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    if fcntl is not None:  # POSIX: make the rename itself durable
        _fsync(path.parent)
    return path


def _fsync(path: str | Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> Path:
    def w(tmp: str) -> None:
        with open(tmp, "w") as f:
            f.write(text)
    return atomic_write(path, w)


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def _lock(f: IO, wait: bool) -> bool:
    """Lock the open file ``f`` exclusively; False if ``wait`` is off and another process holds it."""
    try:
        if fcntl is not None:
            fcntl.lockf(f, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        else:
            f.seek(0)
            msvcrt.locking(f.fileno(), msvcrt.LK_LOCK if wait else msvcrt.LK_NBLCK, 1)
    except (BlockingIOError, PermissionError):  # held elsewhere (EAGAIN or EACCES, by platform)
        if wait:
            raise
        return False
    return True


def _unlock(f: IO) -> None:
    if fcntl is not None:
        fcntl.lockf(f, fcntl.LOCK_UN)
    else:
        f.seek(0)
        msvcrt.locking(f.fileno(), msvcrt.LK_UNLCK, 1)


@contextmanager
def file_lock(path: str | Path) -> Iterator[None]:
    """Hold an exclusive lock on the file ``path`` (created if missing) for the block, waiting for any
    other process that holds it: for a read-modify-write of a file that several processes update
    (a sweep's manifest, when two multiruns start into one directory). POSIX record locks
    (``fcntl.lockf``), which NFS also honours; ``msvcrt.locking`` on Windows."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        _lock(f, wait=True)
        try:
            yield
        finally:
            _unlock(f)


def hold_lock(path: str | Path, owner: str) -> IO | None:
    """Lock the file ``path`` (created if missing) without waiting, and write ``owner`` into it: the
    lock lasts until the returned file is closed or the process ends, however it ends (a killed
    process's lock is released by the OS). None if another process holds it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path, "a+")
    try:
        held = _lock(f, wait=False)
    except OSError:  # the filesystem has no record locks (ENOLCK, EOPNOTSUPP)
        f.close()
        raise
    if not held:
        f.close()
        return None
    f.seek(0)
    f.truncate()
    f.write(owner)
    f.flush()
    return f


def lock_holder(path: str | Path) -> str | None:
    """What the process holding the lock on ``path`` wrote into it (see :func:`hold_lock`); None if no
    process holds it, the file does not exist or cannot be opened for writing (a lock needs that);
    OSError where the filesystem has no record locks.
    Not for a lock this process holds: POSIX locks do not exclude their own process, and closing
    any handle of the file would release them."""
    try:
        f = open(path, "r+")
    except OSError:
        return None
    with f:
        if _lock(f, wait=False):
            _unlock(f)
            return None
        try:
            return f.read().strip() or "a process"
        except OSError:  # Windows: the locked byte cannot be read
            return "a process"
