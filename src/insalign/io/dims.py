"""HDF5 dimension scales: named dimensions and coordinates for netCDF readers.

With them ``xarray.open_dataset(path, group="runs", engine="h5netcdf")`` (and MATLAB ``ncread``,
Julia ``NCDatasets``) shows ``error_post`` as ``(run, time_s, state)`` with the state names, their
SI units and the record times as coordinates, instead of ``phony_dim_0 …``. The axes of each
dataset come from the schema (:mod:`insalign.core.schema`: ``RUN_ARRAYS``, :func:`stats_axes`,
``SITE_AXES``, ``CONSISTENCY_AXES``; the IMU log's from :mod:`insalign.io.imu_export`), so an
array added to the schema gets its dimensions without a change here.

netCDF keeps a dimension's coordinate in the group of the variables (a reader opening one group
sees only that group), so each group gets its own small scales (``runs/time_s``, ``stats/time_s``
are copies of the root ``time_s``; K values). A coordinate's auxiliary coordinates along the same
dimension (``state_unit`` …) are listed in each variable's ``coordinates`` attribute (CF).
The arrays' own bytes are not touched: readers that ignore dimension scales (h5py, ``h5read``)
see the same datasets as before plus the coordinate datasets.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import h5py
import numpy as np

from insalign.core.schema import (
    AXES,
    CONSISTENCY_AXES,
    FIXED_LABELS,
    REPEATED_SUFFIX,
    SITE_AXES,
    dimensions,
    run_axes,
    stats_axes,
)
from insalign.core.states import layout_from_names
from insalign.physics.measurements import meas_labels


@dataclass
class Coordinate:
    """The values of one dimension's coordinate, its unit, meaning and auxiliary coordinates
    (``name → (values, description)``) along the same dimension."""

    values: np.ndarray
    unit: str
    description: str
    aux: dict[str, tuple[np.ndarray, str]] = field(default_factory=dict)


def _strings(values) -> np.ndarray:
    return np.array([v.decode() if isinstance(v, bytes) else str(v) for v in values], dtype=object)


def _write(g: h5py.Group, name: str, values: np.ndarray) -> h5py.Dataset:
    values = np.asarray(values)
    if values.dtype.kind in "OUS":
        return g.create_dataset(name, data=_strings(values), dtype=h5py.string_dtype())
    return g.create_dataset(name, data=values)


def _scale(g: h5py.Group, dim: str, coord: Coordinate) -> h5py.Dataset:
    """The dimension scale ``dim`` of group ``g`` (created once, with its auxiliary coordinates)."""
    ds = g[dim] if dim in g else _write(g, dim, coord.values)
    for key, value in (("units", coord.unit), ("description", coord.description)):
        if key not in ds.attrs:
            ds.attrs[key] = value
    if not ds.is_scale:
        ds.make_scale(dim)
    for name, (values, description) in coord.aux.items():
        if name not in g:
            a = _write(g, name, values)
            a.attrs["description"] = description
            a.dims[0].attach_scale(ds)
    return ds


def label_group(g: h5py.Group, axes_of: Mapping[str, tuple[str, ...]],
                coords: Mapping[str, Coordinate]) -> None:
    """Attach dimension scales to every dataset of ``g`` named in ``axes_of`` (its schema axes).

    A dataset named like its only dimension becomes the scale itself (the root ``time_s``). Each
    labelled dataset also gets the CF ``units`` attribute (a copy of the schema's ``unit``, when it
    has one) and the ``coordinates`` attribute naming the auxiliary coordinates of its dimensions.
    Idempotent: a dimension already attached is left alone (``--resume`` reopens a file).
    """
    for name, axes in axes_of.items():
        if name not in g or not isinstance(g[name], h5py.Dataset):
            continue
        ds = g[name]
        dims = dimensions(axes)
        if len(dims) != ds.ndim:
            raise ValueError(f"{ds.name}: {ds.ndim} axes, the schema says {axes}")
        if dims == (name,):
            _scale(g, name, coords[name])
            continue
        aux = []
        for i, dim in enumerate(dims):
            base = dim[: -len(REPEATED_SUFFIX)] if dim.endswith(REPEATED_SUFFIX) and dim not in coords else dim
            coord = coords.get(base) or Coordinate(np.arange(ds.shape[i]), "1", "index (no labels known)")
            if dim != base:                    # the second axis of a square array: no auxiliaries
                coord = Coordinate(coord.values, coord.unit, coord.description + " (columns)")
            aux += list(coord.aux)
            if len(ds.dims[i]) == 0:
                ds.dims[i].attach_scale(_scale(g, dim, coord))
        if "unit" in ds.attrs and "units" not in ds.attrs:
            ds.attrs["units"] = ds.attrs["unit"]
        if aux:
            ds.attrs["coordinates"] = " ".join(aux)


def fixed_coordinate(axis: str) -> Coordinate:
    """The coordinate of an axis whose components are the same in every file (``ned``, ``body`` …)."""
    return Coordinate(_strings(FIXED_LABELS[axis]), "", AXES[axis].description)


def results_coordinates(f: h5py.File, n_runs: int | None = None,
                        meas: tuple[tuple[str, int], ...] | None = None) -> dict[str, Coordinate]:
    """The coordinates of a results file's dimensions, from the file itself (``time_s``,
    ``state_names``, ``state_groups``) and, for ``meas``, the aiding parts ``(name, m)`` (else the
    ``runs/meas`` scale already written)."""
    layout = layout_from_names(f.attrs["state_names"])
    units = [g.si_unit for g in layout.groups for _ in g.names]
    group_of = [g.name for g in layout.groups for _ in g.names]
    # the calibration's components are the fed-back states' (their names and units, as CALIB_LABELS's 12)
    cal = layout.calibration_states
    calib_names = [layout.names[i] for i in cal]
    calib_units = [units[i] for i in cal]
    ax = AXES
    out = {
        "time_s": Coordinate(f["time_s"][...], "s", ax["record"].description),
        "state": Coordinate(_strings(layout.names), "", ax["state"].description, {
            "state_unit": (_strings(units), "SI unit of the state's numbers"),
            "state_group": (_strings(group_of), "the state's group (velocity, misalignment, …)"),
            "state_label": (_strings(layout.labels), "Unicode label of the state (ΔV_N …)")}),
        "calib": Coordinate(_strings(calib_names), "", ax["calib"].description,
                            {"calib_unit": (_strings(calib_units), "SI unit of the component")}),
        "group": Coordinate(_strings(layout.group_names), "", ax["group"].description),
        **{axis: fixed_coordinate(axis) for axis in ("euler", "ned", "body")},
    }
    if n_runs is None and "runs/done" in f:
        n_runs = f["runs/done"].shape[0]
    if n_runs is not None:
        out["run"] = Coordinate(np.arange(n_runs, dtype=np.int64), "1", ax["run"].description)
    if meas is not None:
        labels = meas_labels(meas)
        out["meas"] = Coordinate(_strings([m for m, _ in labels]), "", ax["meas"].description,
                                 {"meas_unit": (_strings([u for _, u in labels]), "unit of the component")})
    elif "runs/meas" in f:
        g = f["runs"]
        aux = {"meas_unit": (g["meas_unit"][...], "unit of the component")} if "meas_unit" in g else {}
        out["meas"] = Coordinate(g["meas"][...], "", ax["meas"].description, aux)
    return out


def label_results(f: h5py.File, meas: tuple[tuple[str, int], ...] | None = None) -> None:
    """Dimension scales for every group of a results file that is there now: the root ``time_s``,
    ``site/``, ``runs/``, ``stats/`` and ``stats/consistency`` (see :func:`label_group`)."""
    coords = results_coordinates(f, meas=meas)
    label_group(f, {"time_s": ("record",)}, coords)
    for path, axes in (("site", SITE_AXES), ("runs", run_axes()), ("stats", stats_axes()),
                       ("stats/consistency", CONSISTENCY_AXES)):
        if path in f:
            label_group(f[path], axes, coords)
