"""spacemarl.utils.io: an atomic write leaves either the old file or the whole new one, with a plain file's mode;
a process's lock names it while it lives and is released when it is killed."""
import os
import stat
import subprocess
import sys

import pytest

from spacemarl.utils.io import atomic_write, atomic_write_text, hold_lock, lock_holder


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield
    os.umask(old)


def test_written_file_has_the_mode_a_plain_open_gives(tmp_path, umask_027):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    out = atomic_write_text(tmp_path / "atomic.txt", "x")
    assert stat.S_IMODE(out.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o640


def test_a_writer_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    target = atomic_write_text(tmp_path / "f.json", "old")

    def half_then_crash(tmp: str) -> None:
        with open(tmp, "w") as f:
            f.write("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(target, half_then_crash)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json"]


def hold_in_child(path) -> subprocess.Popen:
    """A separate process that takes the lock on ``path`` with hold_lock and keeps it until killed."""
    code = ("import sys, time; from spacemarl.utils.io import hold_lock\n"
            "f = hold_lock(sys.argv[1], 'pid-of-the-child')\n"
            "print('held' if f else 'refused', flush=True); time.sleep(600)")
    child = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "held"
    return child


def test_a_held_lock_names_its_holder_and_a_killed_holder_releases_it(tmp_path):
    """hold_lock/lock_holder, with a real second process: while it lives it is named as the holder and a
    second hold is refused; once it is killed (SIGKILL: no clean-up runs) the lock is free again."""
    path = tmp_path / "job" / ".running.lock"
    assert lock_holder(path) is None  # no file yet
    child = hold_in_child(path)
    try:
        assert lock_holder(path) == "pid-of-the-child"
        assert hold_lock(path, "me") is None
    finally:
        child.kill()
        child.wait(30)
    assert lock_holder(path) is None
    mine = hold_lock(path, "me")
    assert mine is not None and path.read_text() == "me"
    mine.close()
