"""Every row of the bad-input catalogue, through the installed ``align`` console script: its exit
code (2, or 3 for a run without a usable run), one line on stderr, no traceback, nothing touched,
no hang (each case is bounded by ``bad_inputs.TIMEOUT_S``)."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .bad_inputs import CASES, GOOD, align_command, materialise, run_align, snapshot


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case, tmp_path):
    argv, expected, protected = materialise(case, tmp_path)
    before = snapshot(protected)
    r = run_align(argv, tmp_path)
    err = r.stderr
    assert r.returncode == case.code, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert expected in err, err
    assert "Traceback" not in err
    assert snapshot(protected) == before
    assert not list(tmp_path.glob("*.partial"))


def test_ids_are_unique():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))


def test_the_docs_table_lists_every_case():
    text = (Path(__file__).parents[1] / "docs" / "bad-inputs.md").read_text()
    for case in CASES:
        assert f"`{case.id}`" in text, f"run scripts/bad_inputs_table.py: {case.id} missing from docs/bad-inputs.md"


def test_a_2gb_sparse_log_is_refused_in_bounded_memory(tmp_path):
    """The reader sniffs the first line: a 2 GB file of NUL bytes is never read whole (peak RSS
    of the command well under the 2 GB it would take, and under 200 MB)."""
    log = tmp_path / "sparse.csv"
    with open(log, "wb") as fh:
        fh.truncate(2 << 30)                         # sparse: no disk used
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump(GOOD))
    # a fresh parent, so that RUSAGE_CHILDREN is this command's peak alone
    probe = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
             "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); print(r.stderr, end='')")
    r = subprocess.run([sys.executable, "-c", probe, *align_command(), "process", str(log), "--scenario", str(cfg),
                        "--out", str(tmp_path / "o.h5")], capture_output=True, text=True, timeout=120)
    first, err = r.stdout.split("\n", 1)
    rc, peak_kib = map(int, first.split())
    assert rc == 2 and err.startswith("error: ") and "a NUL byte: binary data" in err and err.count("\n") == 1
    assert peak_kib < 200 * 1024, f"peak RSS {peak_kib / 1024:.0f} MiB"
    assert not (tmp_path / "o.h5").exists()
