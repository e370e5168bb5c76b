"""Every row of the bad-input catalogue, through the installed ``align`` console script: its exit
code (2, or 3 for a run without a usable run), one line on stderr, no traceback, nothing touched,
no hang (each case is bounded by ``bad_inputs.TIMEOUT_S``)."""

from pathlib import Path

import pytest

from .bad_inputs import CASES, materialise, run_align, snapshot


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
