"""``align summary RESULTS``: what the experiment is, its verdict, the table (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    BadInput,
    regular_file,
)
from insalign.core.states import layout_from_names


def summary(
    results: Annotated[Path, typer.Argument(help="results file written by align run")],
    json_: Annotated[bool, typer.Option("--json", help="machine-readable JSON (SI units)")] = False,
    write: Annotated[bool, typer.Option("--write", help="store the statistics in stats/consistency")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress notice")] = False,
):
    """Per-state consistency table: final errors, σ, 3σ containment, ANEES bands, verdict."""
    import json

    from insalign.analysis.results import analyse
    from insalign.analysis.summary import consistency_datasets, summarize
    from insalign.io.store import open_results
    from insalign.io.summary_store import write_summary
    from insalign.report.summary_text import print_summary

    regular_file(results, "a results file")
    with open_results(results) as f:
        if f.attrs.get("mode") == "recorded":
            from insalign.analysis.innovations import recorded_summary
            from insalign.report.recorded_text import print_recorded_summary

            rs = recorded_summary(f)
            if json_:
                typer.echo(json.dumps(rs, indent=2, ensure_ascii=False))
            else:
                print_recorded_summary(rs)
            return
        if f.attrs.get("mode") == "covariance":
            from insalign.engine.covariance import print_final_sigma

            if json_:
                typer.echo(json.dumps({"mode": "covariance", "time_s": float(f["time_s"][-1]),
                                       "sigma_post_final_si": dict(zip(layout_from_names(f.attrs["state_names"]).names,
                                                                       map(float, f["stats/sigma_post_mean"][-1]),
                                                                       strict=True))},
                                      indent=2))
            else:
                print_final_sigma(f)
            return
        from insalign.core.notice import slow_notice

        with slow_notice(f"summary: reading the runs of {results} …", not quiet):
            an = analyse(f)
    s = summarize(an)
    _require_finite_anees(results, s)
    if json_:
        typer.echo(json.dumps(s, indent=2, ensure_ascii=False))
    else:
        print_summary(s)
    if write:
        write_summary(results, s, an.n_runs, consistency_datasets(an))
        typer.echo(f"wrote stats/consistency to {results}", err=True)


def _require_finite_anees(results: Path, s: dict) -> None:
    """Finished, healthy runs give finite ANEES: a non-finite one means values were altered
    after the writer checked them (runs/failed_record would have marked a failed run)."""
    groups = {"all states": s["anees"], **s["groups"]}
    for name, a in groups.items():
        if any(a.get(k) is None for k in ("final", "mean", "fraction_in_band")):
            raise BadInput(f"{results}: NaN or ∞ in runs not marked as failed (ANEES of {name} is not finite); "
                           "the file was altered or is corrupt")


def register(app: typer.Typer) -> None:
    app.command()(summary)
