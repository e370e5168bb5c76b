"""``align export``: a results file as a tidy table (Parquet, CSV) or a netCDF file.

Tables (pandas' long form, one row per observation, SI as in the file):

* ``history``: one row per finished run × record × state, columns ``run, time_s, state,
  state_unit, state_group`` and one per per-state run array (``truth``, ``error_prior``,
  ``error_post``, ``sigma_prior``, ``sigma_post``; a recorded file adds ``estimate_prior``,
  ``estimate_post``);
* ``final``: the same at the last record only (one row per run × state);
* ``stats``: one row per record × state of the across-run statistics (``error_post_mean`` …,
  ``sigma_post_mean``; the only table of a covariance file).

``netcdf`` writes the whole :func:`insalign.analysis.dataset.open_results` dataset (netCDF-4, via
h5netcdf): ``ncread`` in MATLAB, ``NCDatasets`` in Julia, ``xarray.open_dataset`` in Python.
The file is written under ``<out>.partial`` and renamed when complete.
"""

from __future__ import annotations

from pathlib import Path

from insalign.analysis.dataset import open_results, require
from insalign.core.files import atomic_write
from insalign.io.store import ResultsError

#: ``--to``: the file suffix of each format.
FORMATS = {"parquet": ".parquet", "csv": ".csv", "netcdf": ".nc"}
#: ``--what`` of the tables, the default first.
TABLES = ("history", "final", "stats")
#: The index columns of the run tables, in order.
RUN_INDEX = ("run", "time_s", "state")


def check_options(to: str, what: str | None) -> None:
    """Refuse an unknown ``--to`` or ``--what`` (and ``--what`` with netCDF, which holds everything)."""
    if to not in FORMATS:
        raise ResultsError(f"--to {to}: expected one of {', '.join(FORMATS)}")
    if what is not None and to == "netcdf":
        raise ResultsError(f"--what {what}: a netCDF export holds everything; --what picks a table "
                           "(--to parquet or csv)")
    if what is not None and what not in TABLES:
        raise ResultsError(f"--what {what}: expected one of {', '.join(TABLES)}")


def default_path(results: Path, to: str, what: str | None) -> Path:
    """``RUN.h5`` → ``RUN.nc`` or ``RUN.<what>.parquet`` / ``.csv`` beside it."""
    if to == "netcdf":
        return results.with_suffix(FORMATS[to])
    return results.with_suffix(f".{what or TABLES[0]}{FORMATS[to]}")


def tidy_table(ds, what: str):
    """The ``what`` table (module docstring) of an :func:`open_results` dataset, a pandas DataFrame."""
    require("pandas", "align export")
    if what == "stats":
        names = [n for n, v in ds.data_vars.items() if v.dims == ("time_s", "state")]
        if not names:
            raise ResultsError(f"{ds.attrs.get('source_file')}: no statistics (no stats/ group)")
        return _frame(ds[names], ("time_s", "state"))
    if "run" not in ds.dims:
        raise ResultsError(f"{ds.attrs.get('source_file')}: a {ds.attrs.get('mode')} file has no runs; "
                           "--what stats exports its σ")
    names = [n for n, v in ds.data_vars.items() if v.dims == RUN_INDEX]
    done = ds["done"].values.astype(bool)
    sub = ds[names].isel(run=done)
    if what == "final":
        sub = sub.isel(time_s=[-1])
    return _frame(sub, RUN_INDEX)


def _frame(sub, index: tuple[str, ...]):
    df = sub.to_dataframe(dim_order=list(index)).reset_index()
    keep = list(index) + [c for c in ("state_unit", "state_group") if c in df.columns]
    return df[keep + [c for c in sub.data_vars]]


def export_results(results: str | Path, out: str | Path, to: str, what: str | None = None) -> tuple[Path, str]:
    """Write the export of ``results`` to ``out``; return the path and what it holds (for the CLI line)."""
    check_options(to, what)
    results, out = Path(results), Path(out)
    if to == "parquet":
        require("pyarrow", "align export --to parquet")
    ds = open_results(results)
    if to == "netcdf":
        require("h5netcdf", "align export --to netcdf")
        with atomic_write(out) as tmp:
            ds.to_netcdf(tmp, engine="h5netcdf")
        return out, f"netCDF-4: {len(ds.data_vars)} variables, dimensions " + \
            ", ".join(f"{d} {n}" for d, n in ds.sizes.items())
    table = tidy_table(ds, what or TABLES[0])
    with atomic_write(out) as tmp:
        if to == "parquet":
            table.to_parquet(tmp, index=False, engine="pyarrow")
        else:
            table.to_csv(tmp, index=False, float_format="%.17g")
    return out, f"{what or TABLES[0]}: {len(table)} rows × {len(table.columns)} columns"
