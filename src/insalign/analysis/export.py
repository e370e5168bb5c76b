"""``align export``: a results file as a tidy table (Parquet, CSV) or a netCDF file.

Tables (pandas' long form, one row per observation, SI as in the file):

* ``history``: one row per finished run × record × state, columns ``run, time_s, state,
  state_unit, state_group`` and one per per-state run array (``truth``, ``error_prior``,
  ``error_post``, ``sigma_prior``, ``sigma_post``; a recorded file adds ``estimate_prior``,
  ``estimate_post``);
* ``final``: the same at the last record only (one row per run × state);
* ``stats``: one row per record × state of the across-run statistics (``error_post_mean`` …,
  ``sigma_post_mean``; the only table of a covariance file).

Run tables are written a block of runs at a time (bounded memory). ``netcdf`` writes the whole
:func:`insalign.analysis.dataset.open_results` dataset (netCDF-4, via h5netcdf): ``ncread`` in
MATLAB, ``NCDatasets`` in Julia, ``xarray.open_dataset`` in Python. It is built in memory, so a
file whose runs exceed half the free memory is refused with what to do.
The file is written under ``<out>.partial`` and renamed when complete.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from insalign.analysis.dataset import open_results, require
from insalign.analysis.results import READ_BUDGET_BYTES
from insalign.core.files import atomic_write
from insalign.core.schema import dimensions, run_axes
from insalign.core.text import human_bytes
from insalign.engine.resources import available_memory
from insalign.io import store
from insalign.io.store import ResultsError

#: ``--to``: the file suffix of each format.
FORMATS = {"parquet": ".parquet", "csv": ".csv", "netcdf": ".nc"}
#: ``--to``: the suffixes an output file of each format may carry (the first is :data:`FORMATS`'); no
#: suffix at all is accepted, any other is refused (``-o x.parquet --to csv`` would write CSV into it).
SUFFIXES = {"parquet": (".parquet", ".pq"), "csv": (".csv",), "netcdf": (".nc", ".nc4")}
#: ``--to``: the format's name in messages.
NAMES = {"parquet": "Parquet", "csv": "CSV", "netcdf": "netCDF-4"}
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


def check_suffix(out: Path, to: str, option: str = "--out") -> None:
    """Refuse an output name whose suffix contradicts ``--to`` (:data:`SUFFIXES`), naming the option
    and the suffixes expected; a name without a suffix is accepted."""
    suffix = Path(out).suffix.lower()
    if not suffix or suffix in SUFFIXES[to]:
        return
    other = next((f for f, sufs in SUFFIXES.items() if suffix in sufs), None)
    raise ResultsError(f"{option} {out}: --to {to} writes {NAMES[to]}, expected a "
                       f"file name ending in {' or '.join(SUFFIXES[to])}"
                       + (f" (or --to {other} for {suffix})" if other else ""))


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
            raise ResultsError(f"{ds.attrs.get('source_file')}: no statistics (no stats/ group: a recording "
                               "without truth has no errors to average); --what history or final")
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


def _run_blocks(results: Path, budget: int) -> list[list[int]]:
    """The finished runs of the file in blocks whose per-state arrays fit ``budget`` bytes as a table."""
    with store.open_results(results) as f:
        if "runs" not in f:
            return []
        done = np.flatnonzero(f["runs/done"][...])
        columns = [n for n, axes in run_axes().items() if dimensions(axes) == RUN_INDEX and n in f["runs"]]
        rows_per_run = int(np.prod(f["runs"][columns[0]].shape[1:])) if columns else 1
    # 8 bytes a cell (floats; the string columns hold pointers), the arrays read plus the table built
    # from them, twice over for the copies pandas makes on the way
    step = max(1, budget // max(1, rows_per_run * (len(columns) + len(RUN_INDEX) + 2) * 8 * 4))
    return [list(done[i:i + step]) for i in range(0, len(done), step)]


def _memory_check(results: Path) -> int:
    """Refuse a netCDF export whose arrays would not fit in half the free memory (it is built in
    memory); return their size in bytes."""
    import h5py

    with store.open_results(results) as f:
        size = sum(ds.size * ds.dtype.itemsize for ds in f.get("runs", {}).values() if isinstance(ds, h5py.Dataset))
    free = available_memory()
    if size > free // 2:
        raise ResultsError(f"{results}: {human_bytes(size)} of run arrays, more than half the free memory "
                           f"({human_bytes(free)}); export a table (--to parquet, written run block by run block) or "
                           "open runs/ lazily with xarray.open_dataset(path, group='runs', engine='h5netcdf')")
    return size


def export_results(results: str | Path, out: str | Path, to: str, what: str | None = None, *,
                   progress=None, budget: int = READ_BUDGET_BYTES) -> tuple[Path, str]:
    """Write the export of ``results`` to ``out``; return the path and what it holds (for the CLI line).

    Run tables are built and written ``budget`` bytes of runs at a time (memory stays bounded
    whatever the file's size); ``progress(text)`` is called before each block when there are several.
    """
    check_options(to, what)
    results, out = Path(results), Path(out)
    check_suffix(out, to)
    what = what or TABLES[0]
    first = open_results(results, runs=[])   # the store's check (one line naming the file) before anything
    if to == "parquet":
        require("pyarrow", "align export --to parquet")
    if to == "netcdf":
        require("h5netcdf", "align export --to netcdf")
        size = _memory_check(results)
        say = progress if progress is not None and size > budget // 4 else (lambda text: None)  # ~2 s and more
        say(f"reading {human_bytes(size)} of run arrays")
        ds = open_results(results)
        say("writing netCDF")
        with atomic_write(out) as tmp:
            ds.to_netcdf(tmp, engine="h5netcdf")
        return out, f"netCDF-4: {len(ds.data_vars)} variables, dimensions " + \
            ", ".join(f"{d} {n}" for d, n in ds.sizes.items())
    blocks = [None] if what == "stats" else _run_blocks(results, budget)
    if not blocks:                          # a covariance file: tidy_table says why
        tidy_table(first, what)
    rows = 0
    with atomic_write(out) as tmp:
        writer = None
        for i, block in enumerate(blocks):
            if progress is not None and len(blocks) > 1:
                progress(f"runs {block[0]}–{block[-1]} (block {i + 1}/{len(blocks)})")
            table = tidy_table(open_results(results, runs=[] if block is None else block), what)
            rows += len(table)
            if to == "parquet":
                import pyarrow as pa  # start-up: an optional extra, checked above
                import pyarrow.parquet as pq

                arrow = pa.Table.from_pandas(table, preserve_index=False)
                writer = writer or pq.ParquetWriter(tmp, arrow.schema)
                writer.write_table(arrow)
            else:
                table.to_csv(tmp, index=False, float_format="%.17g", mode="w" if i == 0 else "a", header=i == 0)
        if writer is not None:
            writer.close()
    return out, f"{what}: {rows} rows × {len(table.columns)} columns"
