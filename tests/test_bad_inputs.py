"""Every row of the bad-input catalogue: exit 2, one line, no traceback, nothing touched."""

from pathlib import Path

import pytest

from insalign.cli import main

from .bad_inputs import CASES, materialise


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input(case, tmp_path, capsys):
    argv, expected, protected = materialise(case, tmp_path)
    before = {p: p.read_bytes() for p in protected}
    code = main(argv + (["-q"] if argv[0] == "run" else []))
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert expected in err, err
    assert "Traceback" not in err
    for p, data in before.items():
        assert p.read_bytes() == data, p
    assert not list(tmp_path.glob("*.partial"))


def test_the_docs_table_lists_every_case():
    text = (Path(__file__).parents[1] / "docs" / "bad-inputs.md").read_text()
    for cid, *_ in CASES:
        assert f"`{cid}`" in text, f"run scripts/bad_inputs_table.py: {cid} missing from docs/bad-inputs.md"
