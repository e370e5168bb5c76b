"""`align examples`: the shipped scenario files (package data, one copy: configs/) copied out."""

from __future__ import annotations

import contextlib
import io

from insalign.cli import main
from insalign.io.examples import shipped

from .conftest import ROOT


def _align(argv):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_the_shipped_files_are_the_repository_configs():
    files = shipped()
    repo = {str(p.relative_to(ROOT / "configs")): p.read_bytes() for p in (ROOT / "configs").rglob("*.yaml")}
    assert files == repo and "default.yaml" in files and any(k.startswith("imu/") for k in files)


def test_examples_copies_every_file_once_and_each_one_checks(tmp_path):
    dest = tmp_path / "ex"
    rc, out, err = _align(["examples", str(dest)])
    assert rc == 0 and err == "" and f"in {dest}" in out
    copied = {str(p.relative_to(dest)) for p in dest.rglob("*.yaml")}
    assert copied == set(shipped())
    for rel in sorted(copied):                      # base: links resolve beside the copies
        assert _align(["check", str(dest / rel)])[0] == 0, rel
    (dest / "default.yaml").write_text("edited")
    rc, _out, err = _align(["examples", str(dest)])  # an existing file: refused, nothing written
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1 and "--force" in err
    assert (dest / "default.yaml").read_text() == "edited"
    assert _align(["examples", str(dest), "--force"])[0] == 0
    assert (dest / "default.yaml").read_bytes() == shipped()["default.yaml"]
    assert not list(dest.rglob("*.partial"))


def test_examples_refuses_to_copy_onto_the_shipped_files_themselves(tmp_path):
    rc, _out, err = _align(["examples", str(ROOT / "configs"), "--force"])
    assert rc == 2 and "is also the shipped" in err and err.count("\n") == 1
