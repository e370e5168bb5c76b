"""HDF5 results store (schema in ``docs/results-schema.md``).

The parent process alone writes. A file is built under ``<target>.partial`` and renamed into
place only when every run and the statistics are written, so a crash never leaves a half file
under the final name and never touches an existing result.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path

import h5py
import numpy as np

from . import __version__
from .plan import Plan
from .schema import BatchResult, recorded, shape
from .states import LAYOUT

FORMAT = "insalign-results"
FORMAT_VERSION = 1
#: Runs per HDF5 chunk along the run axis (also the granularity of the statistics pass).
RUN_CHUNK = 16


class ResultsError(ValueError):
    """A file that is not a readable insalign results file (one-line message)."""


def partial_path(target: Path) -> Path:
    return target.with_name(target.name + ".partial")


def write_header(f: h5py.File, p: Plan, runs_planned: int, mode: str = "monte_carlo", **attrs) -> None:
    """Root attributes and the ``site/`` group of a results file (shared by every writer)."""
    s = p.scenario
    f.attrs.update({
        "format": FORMAT, "format_version": FORMAT_VERSION, "mode": mode, "config_yaml": s.to_yaml(),
        "insalign_version": __version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "name": s.name, "filter_kind": p.kind, "magnetometer": bool(p.magnetometer),
        "runs_planned": runs_planned, "seed": s.monte_carlo.seed,
        "truth_mode": p.truth_mode, "p0_mode": s.filter.p0.from_,
        "state_names": np.array(LAYOUT.names, dtype="S"),
        "units": "SI: m/s, rad, m/s^2, rad/s; magnetometer nT",
        **attrs,
    })
    site = f.create_group("site")
    site["gravity_mps2"] = p.gravity_mps2
    site["earth_rate_ned_rps"] = p.earth_rate_ned_rps
    site["C_body_from_ned"] = p.C_body_from_ned
    site["latitude_rad"] = p.latitude_rad
    site["longitude_rad"] = p.longitude_rad
    site["height_m"] = p.height_m
    site["accel_bias_body_mps2"] = p.accel_bias_body
    site["gyro_drift_body_rps"] = p.gyro_drift_body
    site["P0"] = p.P0
    if p.magnetometer:
        site["mag_field_ned_nT"] = p.mag_field_ned_nT
        site["mag_sigma_nT"] = p.mag_sigma_nT
        site.attrs["mag_model"] = p.mag_info.get("model", "")
        site.attrs["mag_epoch"] = p.mag_info.get("epoch", float("nan"))


class ResultsWriter:
    """Create (or resume) a results file for ``plan`` and fill it batch by batch.

    The file lives under ``<target>.partial`` until :meth:`commit` computes the statistics and
    renames it into place. If the run stops early (Ctrl-C, SIGTERM, an error) the partial file
    keeps every finished run (``runs/done``) so that ``align run --resume`` can continue it; a
    partial file with no finished run is removed. An existing file under the target name is
    never opened for writing.
    """

    def __init__(self, target: str | Path, plan: Plan, compression: str | None = "gzip", resume: bool = False,
                 engine: str = "unknown"):
        self.engine = engine
        self.target = Path(target)
        self.tmp = partial_path(self.target)
        self.plan = plan
        self.compression = compression
        self.resume = resume
        self.f: h5py.File | None = None

    def __enter__(self) -> ResultsWriter:
        self.target.parent.mkdir(parents=True, exist_ok=True)
        if self.resume:
            self.f = self._open_for_resume()
        else:
            self.f = h5py.File(self.tmp, "w")
            self._create()
        return self

    def _open_for_resume(self) -> h5py.File:
        if not self.tmp.exists():
            raise ResultsError(f"{self.tmp}: no partial file to resume (run without --resume)")
        try:
            f = h5py.File(self.tmp, "r+")
        except OSError:
            raise ResultsError(f"{self.tmp}: partial file is unreadable (truncated?); "
                               "start over with --force") from None
        try:
            if f.attrs.get("format") != FORMAT or "runs/done" not in f:
                raise ResultsError(f"{self.tmp}: not an insalign partial results file")
            if f.attrs.get("engine") != self.engine:
                raise ResultsError(f"{self.tmp}: computed by the {f.attrs.get('engine')} engine, this run uses "
                                   f"{self.engine}; start over with --force")
            if f.attrs.get("insalign_version") != __version__:
                raise ResultsError(f"{self.tmp}: written by insalign {f.attrs.get('insalign_version')}, "
                                   f"this is {__version__}; start over with --force")
            mine = self.plan.scenario.to_yaml()
            if f.attrs.get("config_yaml") != mine:
                diff = _first_difference(f.attrs.get("config_yaml", ""), mine)
                raise ResultsError(f"{self.tmp}: made from a different scenario ({diff}); start over with --force")
        except ResultsError:
            f.close()
            raise
        return f

    def pending_runs(self) -> np.ndarray:
        """Indices of the runs not stored yet, ascending."""
        return np.flatnonzero(~self.f["runs/done"][...])

    def __exit__(self, exc_type, exc, tb):
        if self.f is not None:
            done = int(np.count_nonzero(self.f["runs/done"][...]))
            self.f.close()
            self.f = None
            if exc_type is not None and done == 0 and self.tmp.exists():
                self.tmp.unlink()
        return False

    def _create(self) -> None:
        p, f = self.plan, self.f
        N, K = p.scenario.monte_carlo.runs, p.n_records
        write_header(f, p, runs_planned=N, engine=self.engine)
        f["time_s"] = p.time_s
        runs = f.create_group("runs")
        for a in recorded(p.kind):
            full = shape(a, N, K, p.n_meas)
            chunks = (min(N, RUN_CHUNK),) + tuple(min(n, 1024) if ax == "record" else n
                                                  for ax, n in zip(a.axes, full[1:], strict=True))
            kw = {"chunks": chunks, "fillvalue": np.nan, "fletcher32": True}
            if self.compression == "gzip" and "record" in a.axes:
                kw.update(compression="gzip", compression_opts=1, shuffle=True)
            ds = runs.create_dataset(a.name, shape=full, dtype="f8", **kw)
            ds.attrs.update({"axes": ",".join(("run",) + a.axes), "unit": a.unit, "description": a.description})
        runs.create_dataset("failed_record", shape=(N,), dtype="i8", fillvalue=-1)
        runs.create_dataset("done", shape=(N,), dtype=bool, fillvalue=False)

    def write_batch(self, res: BatchResult, failures=()) -> None:
        """Store the histories of a batch of (not necessarily contiguous) runs.

        ``failures`` (:class:`insalign.health.Failure`) are recorded in ``runs/failed_record`` and
        the ``failures`` attribute; those runs are left out of ``stats/``.
        """
        runs = self.f["runs"]
        for fl in failures:
            runs["failed_record"][fl.run] = fl.record
            self.f.attrs["failures"] = "\n".join(filter(None, [self.f.attrs.get("failures", ""), fl.message()]))
        idx = np.asarray(res.runs)
        order = np.argsort(idx)
        idx = idx[order]
        contiguous = bool(np.all(np.diff(idx) == 1))
        sel = slice(int(idx[0]), int(idx[-1]) + 1) if contiguous else idx
        for name, arr in res.arrays.items():
            runs[name][sel] = arr[order]
        runs["done"][sel] = True
        self.f.flush()          # a finished batch survives an interruption

    def commit(self) -> Path:
        """Write ``stats/`` from the finished runs and rename the file into place."""
        write_statistics(self.f)
        self.f.attrs["runs_done"] = int(np.count_nonzero(self.f["runs/done"][...]))
        self.f.close()
        self.f = None
        os.replace(self.tmp, self.target)
        return self.target


def _first_difference(a: str, b: str) -> str:
    """The first scenario key whose value differs between two YAML dumps."""
    import yaml

    def flat(d, pre=""):
        out = {}
        for k, v in (d or {}).items():
            out.update(flat(v, f"{pre}{k}.") if isinstance(v, dict) else {f"{pre}{k}": v})
        return out

    fa, fb = flat(yaml.safe_load(a) or {}), flat(yaml.safe_load(b) or {})
    for k in list(fa) + [k for k in fb if k not in fa]:
        if fa.get(k) != fb.get(k):
            return f"{k}: {fa.get(k)!r} there, {fb.get(k)!r} here"
    return "same keys, different text"


#: Runs per block of the statistics pass: fixed, so the sums' order depends only on the file.
STATS_RUN_BLOCK = 256


def write_statistics(f: h5py.File) -> None:
    """Across-run mean and standard deviation of errors, mean σ and ANEES at every record.

    Computed by the parent from the stored healthy runs, a time window at a time and, inside
    it, in fixed blocks of :data:`STATS_RUN_BLOCK` runs in run order (two passes: mean, then
    squared deviations). Memory is bounded by one block, whatever the number of runs, and the
    numbers depend only on the stored runs — not on batching or the number of workers.
    """
    done = f["runs/done"][...]
    if "failed_record" in f["runs"]:
        done = done & (f["runs/failed_record"][...] < 0)     # statistics over healthy runs only
    if "stats" in f:
        del f["stats"]
    g = f.create_group("stats")
    rows = np.flatnonzero(done)
    N = rows.size
    g.attrs["n_runs"] = int(N)
    K = f["time_s"].shape[0]
    names = {"error_prior": True, "error_post": True, "sigma_prior": False, "sigma_post": False, "truth": True}
    for n, with_std in names.items():
        g.create_dataset(f"{n}_mean", shape=(K, LAYOUT.n), dtype="f8")
        if with_std:
            g.create_dataset(f"{n}_std", shape=(K, LAYOUT.n), dtype="f8")
    for n in ("nees_prior", "nees_post"):
        g.create_dataset(f"a{n}", shape=(K,), dtype="f8")
    blocks = [rows[i:i + STATS_RUN_BLOCK] for i in range(0, N, STATS_RUN_BLOCK)]
    step = 1024
    for k0 in range(0, K, step):
        k1 = min(K, k0 + step)
        for n, with_std in (*names.items(), ("nees_prior", False), ("nees_post", False)):
            d = f["runs"][n]

            def read(b, d=d, k0=k0, k1=k1):
                return d[int(b[0]):int(b[-1]) + 1, k0:k1][b - b[0]]

            if N == 0:
                mean = np.full(d.shape[1:], np.nan)[k0:k1]
                std = mean
            else:
                total = sum((read(b).sum(axis=0) for b in blocks[1:]), read(blocks[0]).sum(axis=0))
                mean = total / N
                if with_std:
                    ss = sum((((read(b) - mean) ** 2).sum(axis=0) for b in blocks[1:]),
                             ((read(blocks[0]) - mean) ** 2).sum(axis=0))
                    std = np.sqrt(ss / (N - 1)) if N > 1 else np.zeros_like(mean)
            if n.startswith("nees"):
                g[f"a{n}"][k0:k1] = mean
            else:
                g[f"{n}_mean"][k0:k1] = mean
                if with_std:
                    g[f"{n}_std"][k0:k1] = std


def open_results(path: str | Path) -> h5py.File:
    """Open an insalign results file read-only; :class:`ResultsError` if it is not one."""
    path = Path(path)
    if not path.exists():
        raise ResultsError(f"{path}: no such file")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise ResultsError(f"{path}: not an HDF5 file (or truncated/corrupt)") from None
    if f.attrs.get("format") != FORMAT:
        f.close()
        raise ResultsError(f"{path}: not an insalign results file (no format='{FORMAT}' attribute)")
    v = int(f.attrs.get("format_version", 0))
    if v > FORMAT_VERSION:
        f.close()
        raise ResultsError(f"{path}: results format {v} is newer than this insalign reads ({FORMAT_VERSION})")
    return f
