"""``align imu SCENARIO``: a simulated IMU log (HDF5, CSV) and its Allan deviation (thin: the library does the work)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import (
    BadInput,
    check_writable,
    scenario_inputs,
    scenario_option,
)
from insalign.core.files import check_distinct, check_target


def imu(
    config: Annotated[Path, typer.Argument(help="scenario YAML file")],
    out: Annotated[Path, typer.Option("--out", "-o", help="HDF5 file of the increments")],
    duration_s: Annotated[float | None, typer.Option("--duration-s", help="length of the recording from power-on, s "
                                                     "(default: the scenario's own, its coarse window and duration_s "
                                                     "— a turntable or poses profile whole)")] = None,
    csv: Annotated[bool, typer.Option("--csv", help="also write OUT with .csv: time and increments")] = False,
    allan: Annotated[Path | None, typer.Option("--allan", help="Allan-deviation figure (png, pdf, svg)")] = None,
    run_: Annotated[int, typer.Option("--run", help="which run of the scenario's seed")] = 0,
    set_: Annotated[list[str], typer.Option("--set", help="override a key")] = [],  # noqa: B006
    force: Annotated[bool, typer.Option("--force", help="overwrite existing files")] = False,
):
    """One run's raw 100 Hz increments (docs/imu-model.md layout) and their Allan deviation."""
    from insalign.core.files import write_together
    from insalign.io import imu_export as ie
    from insalign.scenario.plan import make_plan

    scenario = scenario_option(config, list(set_))
    plan = None
    if duration_s is None:                    # the scenario's whole run: window + navigation time
        plan = make_plan(scenario)
        duration_s = (plan.n_coarse + plan.n_sub * plan.n_steps) / scenario.imu.rate_hz
    n = duration_s * scenario.imu.rate_hz
    if not (duration_s > 0 and duration_s <= ie.MAX_DURATION_S):
        raise BadInput(f"--duration-s {duration_s:g}: expected 0 < T ≤ {ie.MAX_DURATION_S:g} s")
    if n < 2 or abs(n - round(n)) > 1e-6 * n:
        raise BadInput(f"--duration-s {duration_s:g}: must be a whole number (≥ 2) of samples at "
                       f"{scenario.imu.rate_hz:g} Hz")
    if run_ < 0:
        raise BadInput(f"--run {run_}: expected a run index ≥ 0")
    targets = [("--out", out)] + ([("the --csv file", out.with_suffix(".csv"))] if csv else []) \
        + ([("--allan", allan)] if allan else [])
    if allan is not None and allan.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise BadInput(f"--allan {allan}: expected a .png, .pdf or .svg file name")
    if allan is not None and round(n) < ie.ALLAN_MIN_SAMPLES:
        rate = scenario.imu.rate_hz
        raise BadInput(f"--allan {allan}: an Allan deviation needs at least {ie.ALLAN_MIN_SAMPLES} samples "
                       f"(--duration-s {ie.ALLAN_MIN_SAMPLES / rate:g} at {rate:g} Hz); "
                       f"--duration-s {duration_s:g} gives {round(n)}")
    check_distinct(scenario_inputs(config), targets)
    for _label, t in targets:                 # every output before anything is written
        check_writable(t)
        check_target(t, force, "expected a file name")
    rec = ie.simulate_recording(plan or make_plan(scenario), float(round(n)) / scenario.imu.rate_hz, run=run_)
    with write_together():                    # all the outputs or none (an interrupt keeps none)
        written = ie.write_recording(out, rec, csv=csv)
        if allan is not None:
            written.append(ie.allan_figure(rec, allan))
    for p in written:
        typer.echo(f"{'allan' if p == allan else 'imu'}: {p}")


def register(app: typer.Typer) -> None:
    app.command()(imu)
