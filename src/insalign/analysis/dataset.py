"""A results file as one labelled ``xarray.Dataset`` (``insalign.open_results``).

Read through h5py, not through the file's dimension scales, so a file written before they
existed (format 1 without scales) opens the same way. Nothing is computed: the arrays are the
file's, SI, with

* coordinates ``time_s`` (s), ``state`` (the layout's names; ``state_unit``, ``state_group``,
  ``state_label`` beside it), ``run``, ``meas`` (``meas_unit``), ``calib`` (``calib_unit``),
  ``euler``, ``group``, ``ned``, ``body`` and ``state_col`` (the second axis of a covariance);
* data variables: the ``runs/`` arrays by their schema name (``error_post`` (run, time_s, state) …,
  ``done``, ``failed_record``), the ``stats/`` arrays by theirs (``error_post_mean`` (time_s, state),
  ``anees_post`` …), ``stats/consistency`` as ``consistency_<name>`` and ``site/`` as ``site_<name>``;
* attributes: the root attributes (the scenario: ``name``, ``filter_kind``, ``config_yaml`` …; byte
  arrays as lists of str, booleans as 0/1 so that the dataset writes to netCDF as it is),
  ``n_runs`` of ``stats/`` and ``source_file``.

Monte Carlo, covariance (``mode = "covariance"``: no runs, no ``run`` dimension) and recorded
files (``mode = "recorded"``: one run, the estimate arrays) open alike; an IMU log of ``align imu``
and the JSON of ``align observability`` are refused with how to read them. The ``runs/`` arrays are
read lazily, when their values are used (``runs=`` keeps some runs, ``runs=[]`` none), so a file
larger than memory opens; the statistics, the site and the coordinates are read at once.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np

from insalign.core.schema import CONSISTENCY_AXES, SITE_AXES, dimensions, run_axes, stats_axes
from insalign.io import store
from insalign.io.dims import Coordinate, results_coordinates

#: What to install when xarray is missing.
EXTRA = "pip install 'insalign[xarray]'"


class MissingExtra(store.ResultsError):
    """An optional dependency (xarray, pandas, pyarrow) is not installed (one line, what to install)."""


def require(module: str, what: str):
    """Import ``module`` or raise :class:`MissingExtra` naming ``what`` needs it and the extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtra(f"{what} needs {module}, which is not installed: {EXTRA}") from None


def _attr(value):
    """An HDF5 attribute as a netCDF-writable value."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, np.ndarray) and value.dtype.kind in "SO":
        return [v.decode() if isinstance(v, bytes) else str(v) for v in value]
    if isinstance(value, np.ndarray) and value.dtype == bool:
        return value.astype(np.int8)
    return value


def _meas_parts(f) -> tuple[tuple[str, int], ...] | None:
    """The aiding parts of a file without a ``runs/meas`` scale (written before the scales)."""
    if "runs/innovation" not in f or "runs/meas" in f:
        return None
    return (("velocity", 3),) + ((("magnetometer", 3),) if bool(f.attrs.get("magnetometer", False)) else ())


def _coords(xr, coords: dict[str, Coordinate]) -> dict:
    out = {}
    for dim, c in coords.items():
        values = np.asarray(c.values)
        values = values.astype(str) if values.dtype.kind in "OS" else values
        out[dim] = xr.Variable((dim,), values, {"units": c.unit, "description": c.description} if c.unit
                               else {"description": c.description})
        for name, (aux, description) in c.aux.items():
            out[name] = xr.Variable((dim,), np.asarray(aux).astype(str), {"description": description})
    if "state" in coords:
        s = coords["state"]
        out["state_col"] = xr.Variable(("state_col",), np.asarray(s.values).astype(str),
                                       {"description": s.description + " (columns)"})
    return out


@functools.cache
def _stored_array():
    """The lazily read array type (built on first use: xarray is optional)."""
    from xarray.backends import BackendArray
    from xarray.core import indexing

    class StoredArray(BackendArray):
        """One dataset of a results file, read when its values are asked for (the file is opened
        for each read, so a dataset holds no open file)."""

        def __init__(self, path: Path, name: str, shape: tuple[int, ...], dtype):
            self.path, self.name, self.shape, self.dtype = str(path), name, shape, dtype

        def __getitem__(self, key):
            # BASIC: h5py takes integers and slices; xarray applies any array index to what they read
            return indexing.explicit_indexing_adapter(key, self.shape, indexing.IndexingSupport.BASIC, self._read)

        def _read(self, key):
            try:
                with h5py.File(self.path, "r") as f:
                    return f[self.name][key]
            except (OSError, KeyError) as err:    # the file changed or its bytes are damaged
                raise store.ResultsError(f"{self.path}: cannot read {self.name.lstrip('/')} "
                                         f"({_read_problem(err)})") from None

    return lambda path, ds: indexing.LazilyIndexedArray(StoredArray(path, ds.name, ds.shape, ds.dtype))


def _read_problem(err: BaseException) -> str:
    """Why a dataset of a results file does not read, in words."""
    return "missing" if isinstance(err, KeyError) else "file truncated or corrupt: a checksum or filter failed"


def _variables(xr, g, axes_of: dict, prefix: str = "", lazy_from: Path | None = None) -> dict:
    """The datasets of ``g`` named in ``axes_of`` as variables: read now, or on access from ``lazy_from``."""
    out = {}
    for name, axes in axes_of.items():
        if name not in g:
            continue
        ds = g[name]
        try:
            data = ds[...] if lazy_from is None else _stored_array()(lazy_from, ds)
        except OSError as err:
            raise store.ResultsError(f"{g.file.filename}: cannot read {ds.name.lstrip('/')} "
                                     f"({_read_problem(err)})") from None
        attrs = {k: _attr(ds.attrs[k]) for k in ("unit", "description") if k in ds.attrs}
        if "unit" in attrs:
            attrs["units"] = attrs["unit"]
        out[prefix + name] = xr.Variable(dimensions(axes), data, attrs)
    return out


def open_results(path: str | Path, runs: slice | Sequence[int] | None = None):
    """The results file at ``path`` as an ``xarray.Dataset`` (module docstring).

    ``runs``: the run indices to keep (default all; ``[]`` only the statistics and the site). The
    ``runs/`` arrays are read when their values are used (``ds.load()`` reads them all), the rest now.
    Raises :class:`insalign.io.store.ResultsError` (one line) for a file that is not an insalign
    results file (an IMU log of ``align imu`` names the groups to open instead) and
    :class:`MissingExtra` when xarray is not installed.
    """
    xr = require("xarray", "insalign.open_results")
    path = Path(path)
    _refuse_other_kinds(path)
    with store.open_results(path) as f:
        coords = results_coordinates(f, meas=_meas_parts(f))
        variables = {}
        if "runs" in f:
            n = f["runs/done"].shape[0]
            rows = np.arange(n)[runs] if isinstance(runs, slice) else (
                np.arange(n) if runs is None else np.unique(np.asarray(runs, dtype=np.int64)))
            if rows.size and (rows.min() < 0 or rows.max() >= n):
                raise store.ResultsError(f"{path}: runs {rows.min()}…{rows.max()} asked, the file holds 0…{n - 1}")
            if rows.size:
                variables.update(_variables(xr, f["runs"], run_axes(), lazy_from=path))
        if "stats" in f:
            variables.update(_variables(xr, f["stats"], stats_axes()))
            if "consistency" in f["stats"]:
                variables.update(_variables(xr, f["stats/consistency"], CONSISTENCY_AXES, "consistency_"))
        if "site" in f:
            variables.update(_variables(xr, f["site"], SITE_AXES, "site_"))
        attrs = {k: _attr(v) for k, v in f.attrs.items()}
        if "stats" in f and "n_runs" in f["stats"].attrs:
            attrs["n_runs"] = int(f["stats"].attrs["n_runs"])
        attrs["source_file"] = str(path)
    used = {d for v in variables.values() for d in v.dims}
    cvars = {k: v for k, v in _coords(xr, coords).items() if v.dims[0] in used or k in used}
    out = xr.Dataset(variables, coords=cvars, attrs=attrs)
    return out.isel(run=rows) if "run" in out.dims and len(rows) != out.sizes["run"] else out


def _refuse_other_kinds(path: Path) -> None:
    """An ``align imu`` log or an ``align observability`` JSON is not a results file: say how to read it."""
    if not path.is_file():                   # missing, a FIFO (h5py would block): store.open_results says why
        return
    with open(path, "rb") as fh:
        head = fh.read(64).lstrip()
    if head.startswith(b"{"):
        raise store.ResultsError(f"{path}: a JSON file (align observability writes one), not a results file; "
                                 "read it with json.load")
    try:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format")
    except OSError:
        return                               # store.open_results says why
    if fmt == "insalign-imu":
        raise store.ResultsError(f"{path}: an IMU log of align imu, not a results file; open its groups with "
                                 f"xarray.open_dataset(path, group='imu', engine='h5netcdf') (also 'truth', "
                                 "'spec', 'site')")
