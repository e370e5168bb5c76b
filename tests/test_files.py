"""core/files: the atomic write and the target check every writer shares."""

from __future__ import annotations

import os

import pytest

from insalign.core.files import TargetError, atomic_write, check_target, partial_path


def test_the_temporary_is_renamed_into_place_only_on_success(tmp_path):
    target = tmp_path / "out.h5"
    target.write_text("old")
    with atomic_write(target) as tmp:
        assert tmp == partial_path(target) == tmp_path / "out.h5.partial"
        tmp.write_text("new")
        assert target.read_text() == "old"               # not before the block ends
    assert target.read_text() == "new" and not tmp.exists()


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_an_exception_removes_the_temporary_and_leaves_the_target(tmp_path, exc):
    target = tmp_path / "out.h5"
    target.write_text("old")
    with pytest.raises(exc), atomic_write(target, suffix=".tmp") as tmp:
        assert tmp.name == "out.h5.tmp"
        tmp.write_text("half")
        raise exc()
    assert target.read_text() == "old" and not tmp.exists()
    assert sorted(os.listdir(tmp_path)) == ["out.h5"]


def test_check_target_messages(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    with pytest.raises(TargetError, match=r"d: is a directory, expected a file name for the results$"):
        check_target(d, True, "results go to a regular file", directory="expected a file name for the results")
    with pytest.raises(TargetError, match=r"d: exists and is a directory; expected a file name$"):
        check_target(d, True, "expected a file name")
    fifo = tmp_path / "p"
    os.mkfifo(fifo)
    with pytest.raises(TargetError, match=r"p: exists and is a FIFO \(named pipe\); results go"):
        check_target(fifo, True, "results go to a regular file", directory="x")
    f = tmp_path / "f"
    f.write_text("x")
    check_target(f, True, "expected a file name")                       # --force: fine
    check_target(tmp_path / "missing", False, "expected a file name")   # new: fine
    with pytest.raises(TargetError, match=r"f: exists; pass --force to overwrite it$"):
        check_target(f, False, "expected a file name")
    replaced = r"f: exists; pass --force to overwrite it \(it is replaced only on success\)$"
    with pytest.raises(TargetError, match=replaced):
        check_target(f, False, "expected a file name", replaced_on_success=True)


def test_busy_comes_after_the_kind_and_before_the_overwrite_check(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    seen = []

    def busy(p):
        seen.append(p)
        return TargetError(f"{p}: in use")

    with pytest.raises(TargetError, match="in use"):
        check_target(f, False, "expected a file name", busy=busy)
    assert seen == [f]
    check_target(tmp_path / "new", False, "w", busy=lambda p: None)
