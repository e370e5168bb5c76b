#!/usr/bin/env python
"""Render docs/results-schema.md from src/insalign/core/schema.py (the layout's one owner): the
tables come from the schema's lists, the prose from scripts/templates/results-schema.md.j2.

    python scripts/schema_doc.py           # write the file
    python scripts/schema_doc.py --check   # exit 1 if the committed file differs
"""

from __future__ import annotations

import sys
from pathlib import Path

import jinja2

from insalign.core import schema
from insalign.io.store import FORMAT_VERSION

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results-schema.md"
#: The letter of each axis length in the tables.
SYMBOL = {"run": "N", "record": "K", "state": "n", "meas": "m", "calib": str(schema.N_CALIB), "euler": "3",
          "group": "g", "ned": "3", "body": "3"}


def _shape(axes: tuple[str, ...]) -> str:
    return "()" if not axes else "(" + ",".join(SYMBOL.get(a, a) for a in axes) + ("," if len(axes) == 1 else "") + ")"


def render() -> str:
    runs = [{"name": a.name, "shape": _shape(("run",) + a.axes), "unit": a.unit, "description": a.description,
             "note": "; EKF only" * a.ekf_only + "; `mode = \"recorded\"` only" * a.recorded_only
             + "; absent from a recording without truth" * (a.needs_truth and not a.recorded_only)}
            for a in schema.RUN_ARRAYS]
    runs += [{"name": name, "shape": "(N,)", "unit": kind, "description": meaning, "note": ""}
             for name, kind, meaning in schema.RUN_FLAGS]
    template = jinja2.Environment(loader=jinja2.FileSystemLoader(ROOT / "scripts" / "templates"),
                                  keep_trailing_newline=True, autoescape=False).get_template("results-schema.md.j2")
    return template.render(
        version=FORMAT_VERSION, root_attrs=[(", ".join(f"`{n.strip()}`" for n in names.split(",")), kind, meaning)
                                            for names, kind, meaning in schema.ROOT_ATTRS],
        site=[(n, _shape(axes), schema.SITE_UNITS[n], meaning) for n, axes, meaning in schema.SITE_ARRAYS], runs=runs,
        stats=[(n, _shape(axes), schema.stats_description(n)) for n, axes in schema.stats_axes().items()],
        consistency=[(n, _shape(axes), meaning) for n, axes, meaning in schema.CONSISTENCY_ARRAYS],
        axes=[a for a in schema.AXES.values() if a.name in SYMBOL], repeated=schema.REPEATED_SUFFIX,
        per_state=schema.PER_STATE, per_meas=schema.PER_MEAS, per_calib=schema.PER_CALIB,
        per_pair=schema.PER_STATE_PAIR)


def main(argv: list[str]) -> int:
    text = render()
    if "--check" in argv:
        same = OUT.read_text() == text
        print(f"{OUT}: {'up to date' if same else 'differs from the schema; run scripts/schema_doc.py'}")
        return 0 if same else 1
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
