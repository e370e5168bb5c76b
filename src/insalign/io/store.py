"""HDF5 results store (schema in ``docs/results-schema.md``).

The parent process alone writes. A file is built under ``<target>.partial`` and renamed into
place only when every run and the statistics are written, so a crash never leaves a half file
under the final name and never touches an existing result.

The reader's side (the format, :class:`ResultsError`, :func:`open_results` and its one check
:func:`check_results`) lives in :mod:`insalign.io.results_file` and is re-exported here.
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import os
import zlib
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from insalign import __version__
from insalign.core.files import partial_path
from insalign.core.interrupts import raise_if_interrupted
from insalign.core.jit import kernel
from insalign.core.schema import STATS_MOMENTS, BatchResult, recorded, shape, stats_axes
from insalign.io.dims import label_group, label_results, results_coordinates
from insalign.io.results_file import (  # noqa: F401
    FORMAT,
    FORMAT_VERSION,
    ResultsError,
    aiding_names,
    check_results,
    open_results,
)
from insalign.physics.measurements import Aiding
from insalign.scenario.plan import Plan

#: Runs per HDF5 chunk along the run axis (also the granularity of the statistics pass).
RUN_CHUNK = 8


#: Records per HDF5 chunk along the record axis.
RECORD_CHUNK = 1024
#: Deflate level of the compressed datasets (1: the fastest; the ratio hardly improves above it).
GZIP_LEVEL = 1


def layout(a, plan: Plan, compression: str | None) -> tuple[tuple[int, ...], tuple[int, ...], bool]:
    """Shape, chunk shape and whether gzip (+ shuffle) applies, for run array ``a`` of the schema.

    Every dataset carries fletcher32 checksums; the per-record arrays are compressed with
    ``compression='gzip'``. Shared by the writer and the workers' :func:`encode_batch`.
    """
    N, K = plan.scenario.monte_carlo.runs, plan.n_records
    full = shape(a, N, K, plan.n_meas, plan.layout.n, plan.layout.n_calibration)
    chunks = (min(N, RUN_CHUNK),) + tuple(min(n, RECORD_CHUNK) if ax == "record" else n
                                          for ax, n in zip(a.axes, full[1:], strict=True))
    return full, chunks, compression == "gzip" and "record" in a.axes


@kernel
def fletcher32(data):
    """HDF5's Fletcher-32 checksum (``H5_checksum_fletcher32``) of a byte array."""
    n = data.shape[0]
    words = n // 2
    sum1 = np.uint32(0)
    sum2 = np.uint32(0)
    i = 0
    while words > 0:
        t = min(words, 360)
        words -= t
        for _ in range(t):
            sum1 += (np.uint32(data[i]) << np.uint32(8)) | np.uint32(data[i + 1])
            i += 2
            sum2 += sum1
        sum1 = (sum1 & np.uint32(0xFFFF)) + (sum1 >> np.uint32(16))
        sum2 = (sum2 & np.uint32(0xFFFF)) + (sum2 >> np.uint32(16))
    if n % 2:
        sum1 += np.uint32(data[i]) << np.uint32(8)
        sum2 += sum1
        sum1 = (sum1 & np.uint32(0xFFFF)) + (sum1 >> np.uint32(16))
        sum2 = (sum2 & np.uint32(0xFFFF)) + (sum2 >> np.uint32(16))
    sum1 = (sum1 & np.uint32(0xFFFF)) + (sum1 >> np.uint32(16))
    sum2 = (sum2 & np.uint32(0xFFFF)) + (sum2 >> np.uint32(16))
    return (sum2 << np.uint32(16)) | sum1


try:    # ISA-L's deflate: a standard zlib stream (any HDF5 reader inflates it), ~10× faster than zlib
    from isal.isal_zlib import compress as _deflate
except ImportError:  # pragma: no cover - isal has wheels for the usual platforms
    _deflate = zlib.compress


def _filtered(chunk: np.ndarray, gzip: bool) -> bytes:
    """The bytes HDF5 stores for a full chunk: shuffle → deflate (if gzip), then fletcher32."""
    raw = np.ascontiguousarray(chunk, dtype="<f8")
    if gzip:
        data = _deflate(raw.view(np.uint8).reshape(-1, 8).T.tobytes(), GZIP_LEVEL)
    else:
        data = raw.tobytes()
    buf = np.frombuffer(data, dtype=np.uint8)
    return data + int(fletcher32(buf)).to_bytes(4, "little")


@dataclass
class EncodedBatch:
    """A batch as the file's chunks, filtered in the worker: ``chunks[name]`` lists
    ``(chunk offset, stored bytes)``; ``runs`` the batch's (contiguous) run indices."""

    runs: np.ndarray
    chunks: dict[str, list[tuple[tuple[int, ...], bytes]]]


def encode_batch(res: BatchResult, plan: Plan, compression: str | None) -> EncodedBatch | None:
    """Filter a batch into whole HDF5 chunks, so that the parent only copies bytes to the file.

    Possible when the batch covers whole run chunks (contiguous, starting on a chunk boundary,
    ending on one or at the last run); otherwise None and the parent writes it as usual.
    Edge chunks are padded with the datasets' fill value (NaN), as HDF5 stores them.
    """
    runs = np.asarray(res.runs)
    N = plan.scenario.monte_carlo.runs
    r0, r1 = int(runs[0]), int(runs[-1]) + 1
    if not (np.array_equal(runs, np.arange(r0, r1)) and r0 % RUN_CHUNK == 0
            and ((r1 - r0) % RUN_CHUNK == 0 or r1 == N)):
        return None
    out = {}
    for a in recorded(plan.kind):
        full, cshape, gzip = layout(a, plan, compression)
        arr = res.arrays[a.name]
        lst = []
        for b0 in range(0, r1 - r0, cshape[0]):
            for k0 in range(0, full[1], cshape[1]) if "record" in a.axes else [None]:
                block = np.full(cshape, np.nan)
                if k0 is None:
                    part = arr[b0:b0 + cshape[0]]
                    block[: part.shape[0]] = part
                    offset = (r0 + b0,) + (0,) * (len(full) - 1)
                else:
                    part = arr[b0:b0 + cshape[0], k0:k0 + cshape[1]]
                    block[: part.shape[0], : part.shape[1]] = part
                    offset = (r0 + b0, k0) + (0,) * (len(full) - 2)
                lst.append((offset, _filtered(block, gzip)))
        out[a.name] = lst
    return EncodedBatch(runs, out)


def lock_path(target: Path) -> Path:
    return target.with_name(target.name + ".lock")


class InUse(ResultsError):
    """Another run holds the target (its ``<target>.lock``)."""

    def __init__(self, target: Path, pid: int | None):
        super().__init__(f"{target}: in use by another run" + (f" (pid {pid})" if pid else "")
                         + "; wait for it to finish or stop it")
        self.pid = pid


class NoSpace(ResultsError):
    """The results file would not fit on the target's file system."""


def _lock_pid(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


class RunLock:
    """An exclusive ``flock`` on ``<target>.lock``, held for the whole run, taken before any HDF5
    file is opened: HDF5 opens ``<target>.partial`` with truncation *before* it takes its own
    lock, so without this a second run would wipe the first one's partial file. The kernel drops
    the lock when the holder dies (even by SIGKILL); a leftover lock file is harmless."""

    def __init__(self, target: Path):
        self.path = lock_path(Path(target))
        self.target = Path(target)
        self.fd: int | None = None

    def acquire(self) -> RunLock:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise InUse(self.target, _lock_pid(self.path)) from None
                raise
            try:                 # the holder before us may have unlinked the file: lock the live one
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            self.path.unlink(missing_ok=True)           # while still holding it (see acquire)
            os.close(self.fd)
            self.fd = None


def held_by(target: Path) -> InUse | None:
    """The :class:`InUse` error if a run holds ``target`` now, else None (the lock is not kept)."""
    try:
        RunLock(target).acquire().release()
    except InUse as e:
        return e
    except OSError:                  # no lock file can be made there: the writer will say why
        return None
    return None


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
        "state_names": np.array(p.layout.names, dtype="S"),
        "state_groups": np.array(p.layout.group_names, dtype="S"),
        "jacobian": p.jacobian, "second_order": bool(p.layout.has("second_order")),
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
                 engine: str = "unknown", mode: str = "monte_carlo", truth: bool = True,
                 header: dict | None = None):
        self.engine = engine
        #: the file's ``mode`` and arrays (:func:`insalign.core.schema.recorded`); ``stats/`` needs a truth
        self.mode, self.truth, self.header = mode, truth, dict(header or {})
        self.arrays = recorded(plan.kind, mode, truth)
        self.moments = Moments()            # of the chunks 0 … next_chunk − 1, combined in order
        self.next_chunk = 0
        self._waiting: dict[int, Moments] = {}
        self.target = Path(target)
        self.tmp = partial_path(self.target)
        self.plan = plan
        self.compression = compression
        self.resume = resume
        self.f: h5py.File | None = None
        self.lock = RunLock(self.target)

    def __enter__(self) -> ResultsWriter:
        self.target.parent.mkdir(parents=True, exist_ok=True)
        self.lock.acquire()                  # before h5py touches <target>.partial
        try:
            if self.resume:
                self.f = self._open_for_resume()
                self._advance()              # the moments of the chunks finished before
            else:
                self.f = h5py.File(self.tmp, "w")
                self._create()
        except BaseException:
            if self.f is not None:
                self.f.close()
                self.f = None
            if not self.resume:              # a file cut while its layout was made holds no run
                self.tmp.unlink(missing_ok=True)
            self.lock.release()
            raise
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
                raise ResultsError(f"{self.tmp}: made from a different scenario ({diff}); resume with the scenario "
                                   "and the --runs/--set options of the interrupted run (the command it printed "
                                   "when it stopped), or start over with --force (its finished runs are lost)")
        except ResultsError:
            f.close()
            raise
        return f

    def pending_runs(self) -> np.ndarray:
        """Indices of the runs not stored yet, ascending."""
        return np.flatnonzero(~self.f["runs/done"][...])

    def __exit__(self, exc_type, exc, tb):
        try:
            if self.f is not None:
                done = int(np.count_nonzero(self.f["runs/done"][...]))
                self.f.close()
                self.f = None
                if exc_type is not None and done == 0 and self.tmp.exists():
                    self.tmp.unlink()
        finally:
            self.lock.release()
        return False

    def discard(self) -> None:
        """Close and remove the partial file (still under the lock, so no other run's file)."""
        if self.f is not None:
            self.f.close()
            self.f = None
        self.tmp.unlink(missing_ok=True)

    def _create(self) -> None:
        p, f = self.plan, self.f
        N = p.scenario.monte_carlo.runs
        write_header(f, p, runs_planned=N, mode=self.mode, engine=self.engine, **self.header)
        f["time_s"] = p.time_s
        runs = f.create_group("runs")
        for a in self.arrays:
            full, chunks, gzip = layout(a, p, self.compression)
            kw = {"chunks": chunks, "fillvalue": np.nan, "fletcher32": True}
            if gzip:
                kw.update(compression="gzip", compression_opts=GZIP_LEVEL, shuffle=True)
            ds = runs.create_dataset(a.name, shape=full, dtype="f8", **kw)
            ds.attrs.update({"axes": ",".join(("run",) + a.axes), "unit": a.unit, "description": a.description})
        runs.create_dataset("failed_record", shape=(N,), dtype="i8", fillvalue=-1)
        runs.create_dataset("done", shape=(N,), dtype=bool, fillvalue=False)
        label_results(f, meas=aiding_parts(p))

    def _advance(self) -> None:
        """Fold the moments of every newly completed chunk, in chunk order, into ``moments``
        (a chunk without moments from its worker is read back from the file)."""
        if not self.truth:                   # no errors: no across-run statistics
            return
        done = self.f["runs/done"][...]
        n_chunks = -(-done.size // RUN_CHUNK)
        while self.next_chunk < n_chunks:
            c = self.next_chunk
            if not done[c * RUN_CHUNK:(c + 1) * RUN_CHUNK].all():
                break
            m = self._waiting.pop(c, None)
            self.moments = self.moments.combined(_chunk_from_file(self.f, c) if m is None else m)
            self.next_chunk += 1

    def write_batch(self, res: BatchResult | EncodedBatch, failures=(), moments: dict | None = None) -> None:
        """Store the histories of a batch of (not necessarily contiguous) runs, or the chunks a
        worker encoded (:func:`encode_batch`: written as they are, no filter runs here).

        ``failures`` (:class:`insalign.engine.health.Failure`) are recorded in ``runs/failed_record`` and
        the ``failures`` attribute; those runs are left out of ``stats/``.
        """
        runs = self.f["runs"]
        for fl in failures:
            runs["failed_record"][fl.run] = fl.record
            self.f.attrs["failures"] = "\n".join(filter(None, [self.f.attrs.get("failures", ""), fl.message()]))
        if isinstance(res, EncodedBatch):
            for name, chunks in res.chunks.items():
                dsid = runs[name].id
                for offset, data in chunks:
                    dsid.write_direct_chunk(offset, data, filter_mask=0)
            runs["done"][int(res.runs[0]):int(res.runs[-1]) + 1] = True
            self.f.flush()
            self._waiting.update(moments or {})
            self._advance()
            return
        idx = np.asarray(res.runs)
        order = np.argsort(idx)
        idx = idx[order]
        contiguous = bool(np.all(np.diff(idx) == 1))
        sel = slice(int(idx[0]), int(idx[-1]) + 1) if contiguous else idx
        for name, arr in res.arrays.items():
            runs[name][sel] = arr[order]
        runs["done"][sel] = True
        self.f.flush()          # a finished batch survives an interruption
        self._waiting.update(moments or {})
        self._advance()

    def commit(self) -> Path:
        """Write ``stats/`` from the finished runs and rename the file into place."""
        self._advance()
        if self.truth:
            m = self.moments
            for c in range(self.next_chunk, -(-self.f["runs/done"].shape[0] // RUN_CHUNK)):
                m = m.combined(_chunk_from_file(self.f, c))      # chunks with unfinished runs
            _write_moments(self.f, m)
        self.f.attrs["runs_done"] = int(np.count_nonzero(self.f["runs/done"][...]))
        self.f.close()
        self.f = None
        raise_if_interrupted()               # a swallowed interrupt: the file stays partial
        os.replace(self.tmp, self.target)
        return self.target


def aiding_parts(plan: Plan) -> tuple[tuple[str, int], ...]:
    """``(name, m)`` of each aiding measurement stacked on the ``meas`` axis (its labels and units:
    :data:`insalign.physics.measurements.MEASUREMENTS`)."""
    return Aiding.of(plan.aiding_spec).names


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


class Moments:
    """Run count, mean and sum of squared deviations M2 per record, of a set of runs.

    Sets combine exactly as one (Chan, Golub & LeVeque's pairwise update), so the file's
    statistics are built from per-chunk moments (:data:`RUN_CHUNK` runs, two-pass inside the
    chunk) combined in chunk order: the same numbers whether a chunk's moments come from its
    worker or are read back from the file, whatever the batching, workers or resumes.
    """

    def __init__(self, n: int = 0, mean: dict | None = None, m2: dict | None = None):
        self.n, self.mean, self.m2 = n, mean or {}, m2 or {}

    @classmethod
    def of_runs(cls, arrays: dict[str, np.ndarray], healthy: np.ndarray) -> Moments:
        n = int(np.count_nonzero(healthy))
        if n == 0:
            return cls()
        mean, m2 = {}, {}
        for name, with_std in STATS_MOMENTS.items():
            x = np.ascontiguousarray(arrays[name][healthy])
            mean[name] = x.sum(axis=0) / n
            if with_std:
                m2[name] = np.square(x - mean[name]).sum(axis=0)
        return cls(n, mean, m2)

    def combined(self, other: Moments) -> Moments:
        if other.n == 0:
            return self
        if self.n == 0:
            return other
        n = self.n + other.n
        mean, m2 = {}, {}
        for name, with_std in STATS_MOMENTS.items():
            d = other.mean[name] - self.mean[name]
            mean[name] = self.mean[name] + d * (other.n / n)
            if with_std:
                m2[name] = self.m2[name] + other.m2[name] + d * d * (self.n * other.n / n)
        return Moments(n, mean, m2)


def chunk_moments(res: BatchResult, failures=()) -> dict[int, Moments]:
    """Moments of each whole run chunk of a batch (healthy runs only), keyed by chunk index."""
    bad = {fl.run for fl in failures}
    runs = np.asarray(res.runs)
    out = {}
    for b0 in range(0, len(runs), RUN_CHUNK):
        sl = slice(b0, b0 + RUN_CHUNK)
        healthy = np.array([int(r) not in bad for r in runs[sl]])
        out[int(runs[b0]) // RUN_CHUNK] = Moments.of_runs({k: res.arrays[k][sl] for k in STATS_MOMENTS}, healthy)
    return out


def _chunk_from_file(f: h5py.File, c: int) -> Moments:
    N = f["runs/done"].shape[0]
    sl = slice(c * RUN_CHUNK, min(N, (c + 1) * RUN_CHUNK))
    healthy = f["runs/done"][sl]
    if "failed_record" in f["runs"]:
        healthy = healthy & (f["runs/failed_record"][sl] < 0)
    return Moments.of_runs({k: f["runs"][k][sl] for k in STATS_MOMENTS}, healthy)


def _write_moments(f: h5py.File, m: Moments) -> None:
    if "stats" in f:
        del f["stats"]
    g = f.create_group("stats")
    g.attrs["n_runs"] = int(m.n)
    K = f["time_s"].shape[0]
    for name, with_std in STATS_MOMENTS.items():
        shape = f["runs"][name].shape[1:] if name in f["runs"] else (K, len(f.attrs["state_names"]))
        mean = m.mean[name] if m.n else np.full(shape, np.nan)
        if name.startswith("nees"):
            g[f"a{name}"] = mean
            continue
        g[f"{name}_mean"] = mean
        if with_std:
            if m.n > 1:
                g[f"{name}_std"] = np.sqrt(m.m2[name] / (m.n - 1))
            else:
                g[f"{name}_std"] = np.zeros(shape) if m.n == 1 else np.full(shape, np.nan)
    if "state_names" in f.attrs:             # a results file (not a bare test fixture): its dimensions
        label_group(g, stats_axes(), results_coordinates(f))


def write_statistics(f: h5py.File) -> None:
    """``stats/`` from the stored healthy runs of a file, read chunk by chunk (memory: one chunk).

    Across-run mean and standard deviation of errors and truth, mean σ and ANEES at every
    record; the same numbers as the writer's streaming statistics (:class:`Moments`).
    """
    m = Moments()
    for c in range(-(-f["runs/done"].shape[0] // RUN_CHUNK)):
        m = m.combined(_chunk_from_file(f, c))
    _write_moments(f, m)
