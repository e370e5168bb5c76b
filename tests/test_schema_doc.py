"""docs/results-schema.md is generated from core/schema.py (scripts/schema_doc.py): the committed
file is what the schema renders, and every array the schema names appears in it."""

from __future__ import annotations

import importlib.util

from insalign.core.schema import CONSISTENCY_ARRAYS, RUN_ARRAYS, RUN_FLAGS, SITE_ARRAYS, stats_axes

from .conftest import ROOT


def _script():
    spec = importlib.util.spec_from_file_location("schema_doc", ROOT / "scripts" / "schema_doc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_committed_schema_doc_is_the_generated_one():
    assert (ROOT / "docs" / "results-schema.md").read_text() == _script().render(), \
        "docs/results-schema.md differs from the schema: run scripts/schema_doc.py"


def test_every_schema_array_is_in_the_doc():
    text = _script().render()
    names = ([f"runs/{a.name}" for a in RUN_ARRAYS] + [f"runs/{n}" for n, _, _ in RUN_FLAGS]
             + [f"site/{n}" for n, _, _ in SITE_ARRAYS] + [f"stats/{n}" for n in stats_axes()]
             + [f"stats/consistency/{n}" for n, _, _ in CONSISTENCY_ARRAYS])
    assert [n for n in names if f"`{n}`" not in text] == []
