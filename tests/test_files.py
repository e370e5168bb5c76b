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


def test_write_together_commits_every_output_at_the_end_or_none(tmp_path):
    from insalign.core.files import write_together

    a, b = tmp_path / "a.h5", tmp_path / "sub" / "b.csv"
    a.write_text("old a")
    with write_together():
        with atomic_write(a) as tmp:
            tmp.write_text("new a")
        assert a.read_text() == "old a"                  # the rename waits for the block
        with atomic_write(b) as tmp:                     # a missing parent is created
            tmp.write_text("new b")
    assert a.read_text() == "new a" and b.read_text() == "new b"
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.h5", "b.csv", "sub"]
    with pytest.raises(KeyboardInterrupt), write_together():
        with atomic_write(a) as tmp:
            tmp.write_text("newer a")
        raise KeyboardInterrupt                          # the second output never finished
    assert a.read_text() == "new a" and not partial_path(a).exists()


def test_an_interrupt_swallowed_on_the_way_renames_nothing(tmp_path):
    from insalign.core.interrupts import INTERRUPTED

    target = tmp_path / "out.csv"
    target.write_text("old")
    INTERRUPTED.set()                                    # as the signal handler does
    try:
        with pytest.raises(KeyboardInterrupt), atomic_write(target) as tmp:
            tmp.write_text("complete, but after an interrupt")
    finally:
        INTERRUPTED.clear()
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["out.csv"]


def test_check_distinct_finds_one_file_under_two_names(tmp_path):
    from insalign.core.files import check_distinct, same_file

    cfg = tmp_path / "s.yaml"
    cfg.write_text("name: t\n")
    os.link(cfg, tmp_path / "hard.yaml")
    (tmp_path / "soft.yaml").symlink_to(cfg)
    (tmp_path / "d").mkdir()
    for alias in (cfg, tmp_path / "hard.yaml", tmp_path / "soft.yaml", tmp_path / "d" / ".." / "s.yaml"):
        assert same_file(alias, cfg)
        with pytest.raises(TargetError, match=r": --out is also the scenario \(the same file\); nothing was written"):
            check_distinct([("the scenario", cfg)], [("--out", alias)])
    new = tmp_path / "new.h5"
    assert not same_file(new, cfg)
    check_distinct([("the scenario", cfg)], [("--out", new), ("--allan", tmp_path / "a.png")])
    with pytest.raises(TargetError, match=r"new.h5: --allan is also --out"):          # two outputs, not yet made
        check_distinct([("the scenario", cfg)], [("--out", new), ("--allan", tmp_path / "d" / ".." / "new.h5")])


def test_every_state_label_is_valid_mathtext():
    """A group symbol with a subscript (s_a) is braced: ``s_a_{x}`` is a mathtext error."""
    from matplotlib.mathtext import MathTextParser

    from insalign.core.states import layout_for

    parser = MathTextParser("path")
    for label in layout_for(True, True).tex_labels:
        parser.parse(label)
