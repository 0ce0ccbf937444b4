"""spacemarl.utils.io: an atomic write leaves either the old file or the whole new one, with a plain file's mode."""
import os
import stat

import pytest

from spacemarl.utils.io import atomic_write, atomic_write_text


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
