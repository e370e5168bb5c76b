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
* CF ``units`` and ``long_name`` on every data variable (``long_name`` also on every coordinate), from
  the schema (:mod:`insalign.core.schema`; the state units from :mod:`insalign.core.states`), not from
  the file's ``unit`` attribute. Where the components along a dimension differ in unit, ``units``
  lists them by group in component order, ``"velocity: m/s; misalignment: rad; accel_bias: m/s^2;
  gyro_drift: rad/s (per component: coordinate state_unit)"``, and the per-component unit is the
  string coordinate beside the dimension (``state_unit``, ``meas_unit``, ``calib_unit``): select a
  state (``ds.error_post.sel(state="psi_D")``) and its ``state_unit`` is the unit of its numbers.
  One unit for all (a file without magnetometer: ``innovation`` in ``m/s``) is that unit alone; a
  covariance (``P0``, ``P_post_final``: ``state`` × ``state_col``) is in the row state's unit times
  the column state's; a count or ratio is ``1``. One variable per array, not one per state,
  so that the arrays stay what xarray computes with;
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

from insalign.core.schema import (
    BY_NAME,
    CONSISTENCY_ARRAYS,
    CONSISTENCY_AXES,
    PER_CALIB,
    PER_MEAS,
    PER_STATE,
    PER_STATE_PAIR,
    RUN_ARRAYS,
    RUN_FLAGS,
    SITE_ARRAYS,
    SITE_AXES,
    SITE_UNITS,
    dimensions,
    run_axes,
    stats_axes,
    stats_description,
)
from insalign.io import store
from insalign.io.dims import Coordinate, results_coordinates

#: The schema unit and meaning of each ``runs/`` dataset (the run arrays and the writer's flags: "1").
RUN_UNITS = {a.name: a.unit for a in RUN_ARRAYS}
RUN_MEANINGS = {**{a.name: a.description for a in RUN_ARRAYS}, **{n: m for n, _, m in RUN_FLAGS}}
SITE_MEANINGS = {n: m for n, _, m in SITE_ARRAYS}
CONSISTENCY_MEANINGS = {n: m for n, _, m in CONSISTENCY_ARRAYS}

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
    return tuple((name, 3) for name in store.aiding_names(f))        # those files knew these two


def _coords(xr, coords: dict[str, Coordinate]) -> dict:
    out = {}
    for dim, c in coords.items():
        values = np.asarray(c.values)
        values = values.astype(str) if values.dtype.kind in "OS" else values
        attrs = {"long_name": _long_name(c.description), "description": c.description}
        out[dim] = xr.Variable((dim,), values, {"units": c.unit, **attrs} if c.unit else attrs)
        for name, (aux, description) in c.aux.items():
            out[name] = xr.Variable((dim,), np.asarray(aux).astype(str),
                                    {"long_name": _long_name(description), "description": description})
    if "state" in coords:
        s = coords["state"]
        out["state_col"] = xr.Variable(("state_col",), np.asarray(s.values).astype(str),
                                       {"long_name": _long_name(s.description) + " (columns)",
                                        "description": s.description + " (columns)"})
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


def _components(coords: dict[str, Coordinate]) -> dict[str, list[tuple[str, str]]]:
    """``(group, unit)`` of each component along the dimensions whose components differ in unit
    (``state``: the layout's groups and SI units; ``meas``, ``calib``: the label's stem and unit)."""
    out = {}
    for dim, unit_name, group_of in (("state", "state_unit", "state_group"), ("meas", "meas_unit", None),
                                     ("calib", "calib_unit", None)):
        c = coords.get(dim)
        if c is None or unit_name not in c.aux:
            continue
        units = [_text(u) for u in np.asarray(c.aux[unit_name][0])]
        groups = ([_text(v) for v in np.asarray(c.aux[group_of][0])] if group_of in c.aux else
                  [_text(v).rsplit("_", 1)[0] for v in np.asarray(c.values)])
        out[dim] = list(zip(groups, units, strict=True))
    return out


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _joined(parts: list[tuple[str, str]], coordinate: str) -> str:
    """One unit if every component has it, else ``group: unit; …`` in component order."""
    if len({u for _, u in parts}) == 1:
        return parts[0][1]
    runs: list[tuple[str, str]] = []
    for part in parts:
        if not runs or runs[-1] != part:
            runs.append(part)
    return "; ".join(f"{g}: {u}" for g, u in runs) + f" (per component: coordinate {coordinate})"


def _units(unit: str, comps: dict[str, list[tuple[str, str]]]) -> str:
    """The CF ``units`` of a variable whose schema unit is ``unit``: the schema's per-component markers
    (:data:`insalign.core.schema.PER_STATE` …) resolved with the file's own components."""
    if unit == PER_STATE and "state" in comps:
        return _joined(comps["state"], "state_unit")
    if unit == PER_MEAS and "meas" in comps:
        return _joined(comps["meas"], "meas_unit")
    if unit == PER_CALIB and "calib" in comps:
        return _joined(comps["calib"], "calib_unit")
    if unit == PER_STATE_PAIR and "state" in comps:
        one = {u for _, u in comps["state"]}
        if len(one) == 1:
            u = one.pop()
            return "1" if u == "1" else f"({u})^2"
        return "row state unit × column state unit: " + _joined(comps["state"], "state_unit")
    return unit


def _long_name(text: str) -> str:
    return " ".join(text.replace("`", "").split())


def _variables(xr, g, axes_of: dict, comps: dict, unit_of, meaning_of, prefix: str = "",
               lazy_from: Path | None = None) -> dict:
    """The datasets of ``g`` named in ``axes_of`` as variables (read now, or on access from ``lazy_from``),
    each with CF ``units`` (``unit_of(name)`` resolved per component) and ``long_name`` (``meaning_of(name)``)."""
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
        attrs = {"units": _units(unit_of(name), comps), "long_name": _long_name(meaning_of(name))}
        if "description" in ds.attrs:
            attrs["description"] = _attr(ds.attrs["description"])
        out[prefix + name] = xr.Variable(dimensions(axes), data, attrs)
    return out


def _stats_unit(name: str) -> str:
    """The schema unit of a ``stats/`` dataset: that of the run array it summarises."""
    if name == "P_post_final":
        return BY_NAME[name].unit
    base = name.removeprefix("a") if name.startswith("anees") else name.rsplit("_", 1)[0]
    return BY_NAME[base].unit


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
        comps = _components(coords)
        variables = {}
        if "runs" in f:
            n = f["runs/done"].shape[0]
            rows = np.arange(n)[runs] if isinstance(runs, slice) else (
                np.arange(n) if runs is None else np.unique(np.asarray(runs, dtype=np.int64)))
            if rows.size and (rows.min() < 0 or rows.max() >= n):
                raise store.ResultsError(f"{path}: runs {rows.min()}…{rows.max()} asked, the file holds 0…{n - 1}")
            if rows.size:
                variables.update(_variables(xr, f["runs"], run_axes(), comps, lambda n: RUN_UNITS.get(n, "1"),
                                            RUN_MEANINGS.get, lazy_from=path))
        if "stats" in f:
            variables.update(_variables(xr, f["stats"], stats_axes(), comps, _stats_unit, stats_description))
            if "consistency" in f["stats"]:
                variables.update(_variables(xr, f["stats/consistency"], CONSISTENCY_AXES, comps, lambda n: "1",
                                            CONSISTENCY_MEANINGS.get, "consistency_"))
        if "site" in f:
            variables.update(_variables(xr, f["site"], SITE_AXES, comps, SITE_UNITS.get, SITE_MEANINGS.get, "site_"))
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
