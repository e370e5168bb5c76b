"""A long static IMU log read block by block for ``align characterise``: the same CSV and
``align imu`` HDF5 layouts, units and one-line errors as :mod:`insalign.io.logs`, in bounded memory.

A 24 h log at 200 Hz is 17 M rows: read whole as float64 with its text it would take several GB.
Here each block of :data:`ROWS` rows is parsed, checked (finite values, time stamps increasing and
evenly spaced across the block boundaries, at rest) and kept as float32 *deviations from the mean
of the first block* (the Allan variance does not see a constant; the deviations of a static log
are small numbers, so float32 keeps them to 1e-7 of the noise). The float64 phase of one channel
is built from the blocks when it is analysed (:meth:`StaticRecord.phase`), so the peak is the
float32 record (24 B/row) plus two float64 columns (16 B/row): ≈ 0.7 GB at 17 M rows.

Every defect raises :class:`~insalign.io.logs.DataError`: ``<file>: <what>: <why>``.
"""

from __future__ import annotations

import itertools
import math
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from insalign.core import units
from insalign.io.logs import (
    IMU_FORMAT,
    TIME_UNITS,
    DataError,
    check_range,
    csv_columns,
    csv_lines,
    shown,
    unit_option,
)

#: rows parsed per block
ROWS = 1 << 17
#: fewest samples characterised (an Allan deviation from 1 to n/10 samples needs 100)
MIN_SAMPLES = 100
#: a time step further than this fraction from the first block's median is a gap or irregular sampling
STEP_TOLERANCE = 0.1
#: at rest: the mean specific force of a window keeps its direction within this of the first window's, deg
MAX_TILT_DEG = 2.0
#: at rest: the mean rate of a window stays within this of the first window's, deg/s
MAX_RATE_CHANGE_DPS = 1.0
#: at rest: the mean |f| is within this fraction of standard gravity (else not at rest, or a unit error)
GRAVITY_BAND = 0.25
#: the at-rest windows, s (at least :data:`WINDOW_MIN` samples)
WINDOW_S = 1.0
WINDOW_MIN = 50
CHANNELS = ("gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")

Progress = Callable[[int, int | None], None]


@dataclass
class StaticRecord:
    """A static log in blocks: rate and specific force ``[gyro xyz | accel xyz]`` (rad/s, m/s²,
    body axes) less :attr:`offset`, float32."""

    path: Path
    kind: str                          #: "csv" | "hdf5"
    dt_s: float                        #: sample period (median step of the first block), s
    t0_s: float                        #: time of the first sample kept, s
    blocks: list[np.ndarray]           #: (rows, 6) float32 each
    offset: np.ndarray                 #: (6,) float64, subtracted from every sample (rad/s, m/s²)
    sums: np.ndarray                   #: (4, 6) Σ1, Σt, Σt², Σty of the deviations (t from t0, s), the trend
    site: dict | None = None           #: latitude_deg, longitude_deg, height_m of an HDF5 log
    ignored: dict = field(default_factory=dict)   #: CSV columns not read → (min, max) of their values
    trimmed: int = 0                   #: samples dropped at the start (the turn-on transient)

    @classmethod
    def from_rates(cls, rate: np.ndarray, dt_s: float, path: str | Path = "<memory>") -> StaticRecord:
        """A record of rates and specific forces (n, 6) in memory (rad/s, m/s²; tests, scripts)."""
        rate = np.asarray(rate, float)
        offset = rate[: min(len(rate), ROWS)].mean(axis=0)
        dev = rate - offset
        t = (np.arange(len(rate)) + 0.5) * dt_s
        sums = np.array([np.full(6, len(t)), np.full(6, t.sum()), np.full(6, t @ t), t @ dev])
        blocks = [dev[j:j + ROWS].astype(np.float32) for j in range(0, len(dev), ROWS)]
        return cls(Path(path), "memory", float(dt_s), 0.0, blocks, offset, sums)

    @property
    def n(self) -> int:
        return int(sum(len(b) for b in self.blocks))

    @property
    def duration_s(self) -> float:
        return self.n * self.dt_s

    @property
    def mean(self) -> np.ndarray:
        """Mean rate and specific force (6,) (rad/s, m/s²)."""
        return self.offset + self._dev_sum() / max(1, self.n)

    def deviation_sum(self) -> np.ndarray:
        """Σ of the deviations from :attr:`offset` per channel (6,), float64."""
        return self._dev_sum()

    def _dev_sum(self) -> np.ndarray:
        return np.sum([b.sum(axis=0, dtype=np.float64) for b in self.blocks], axis=0)

    def trend(self) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares line of each channel's deviation, ``a + b t`` (t from t0, s): (a, b)."""
        s1, st, stt, sty = self.sums
        sy = self._dev_sum()
        det = s1 * stt - st * st
        b = np.where(det > 0, (s1 * sty - st * sy) / np.where(det > 0, det, 1.0), 0.0)
        return (sy - b * st) / np.maximum(s1, 1.0), b

    def phase(self, c: int, detrend: bool = False) -> np.ndarray:
        """The float64 phase (n + 1,) of channel ``c``: x_0 = 0, x_{i+1} = x_i + y_i T, the
        deviations y less their line when ``detrend`` (a temperature drift taken out)."""
        x = np.empty(self.n + 1)
        x[0] = 0.0
        a, b = self.trend() if detrend else (np.zeros(6), np.zeros(6))
        pos = 1
        for blk in self.blocks:
            k = len(blk)
            x[pos:pos + k] = blk[:, c]
            if detrend:
                t = (np.arange(pos - 1, pos - 1 + k) + 0.5) * self.dt_s
                x[pos:pos + k] -= a[c] + b[c] * t
            pos += k
        x[1:] *= self.dt_s
        np.cumsum(x[1:], out=x[1:])
        return x


def read_static_log(path: str | Path, gyro_unit: str | None = None, accel_unit: str | None = None,
                    trim_s: float = 0.0, progress: Progress | None = None) -> StaticRecord:
    """Read a static log (CSV or ``align imu`` HDF5) block by block into a :class:`StaticRecord`.

    Parameters
    ----------
    path : str or Path
        The log: an HDF5 file (by its signature) or a CSV of ``docs/process.md``.
    gyro_unit, accel_unit : str, optional
        Units of bare CSV column names (``--gyro-unit`` / ``--accel-unit``).
    trim_s : float
        Seconds dropped from the start (a MEMS part's turn-on transient), s.
    progress : callable, optional
        ``progress(rows read, rows expected or None)`` after each block.

    Returns
    -------
    StaticRecord
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    with open(path, "rb") as fh:
        hdf5 = fh.read(8) == b"\x89HDF\r\n\x1a\n"
    if hdf5:
        if gyro_unit or accel_unit:
            raise DataError(f"{path}: --gyro-unit/--accel-unit: an HDF5 log is in SI (rad, m/s) by its layout")
        blocks, total, site, ignored = _hdf5_blocks(path), None, None, {}
        site = _hdf5_site(path)
    else:
        blocks, total, ignored = _csv_blocks(path, unit_option(gyro_unit, "--gyro-unit"),
                                             unit_option(accel_unit, "--accel-unit"))
        site = None
    return _collect(path, "hdf5" if hdf5 else "csv", blocks, total, trim_s, progress, site, ignored)


# --------------------------------------------------------------------------------------------- sources
# each yields (time s (k,), values (k, 6) SI, is an increment (2,) per sensor) per block

def _hdf5_site(path: Path) -> dict | None:
    import h5py

    with h5py.File(path, "r") as f:
        s = f.get("site")
        if s is None or "latitude_deg" not in s.attrs:
            return None
        try:
            return {k: float(s.attrs[k]) for k in ("latitude_deg", "longitude_deg", "height_m")}
        except (KeyError, TypeError, ValueError):
            return None


def _hdf5_blocks(path: Path):
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError:
        raise DataError(f"{path}: not a readable HDF5 file (truncated or corrupt)") from None
    with f:
        fmt = f.attrs.get("format")
        fmt = fmt.decode(errors="replace") if isinstance(fmt, bytes) else fmt
        if fmt is not None and str(fmt) != IMU_FORMAT:
            raise DataError(f"{path}: not an insalign IMU log (format={shown(str(fmt))}, expected '{IMU_FORMAT}'; "
                            "see docs/imu-model.md §5, or give a CSV)")
        ds = {}
        for name, cols in (("time_s", None), ("dtheta_rad", 3), ("dv_mps", 3)):
            d = f.get(f"imu/{name}")
            if not isinstance(d, h5py.Dataset):
                raise DataError(f"{path}: imu/{name}: missing (not an insalign IMU log; see docs/imu-model.md §5)")
            want = 1 if cols is None else 2
            if d.dtype.kind not in "iuf" or d.ndim != want or (cols is not None and d.shape[1] != cols):
                raise DataError(f"{path}: imu/{name}: {d.dtype} of shape {d.shape}, expected numbers of shape "
                                f"{'(n,)' if cols is None else f'(n, {cols})'}")
            ds[name] = d
        n = ds["time_s"].shape[0]
        for name in ("dtheta_rad", "dv_mps"):
            if ds[name].shape[0] != n:
                raise DataError(f"{path}: imu/{name}: {ds[name].shape[0]} samples, imu/time_s has {n}")
        incr = np.array([True, True])
        yield n
        for j0 in range(0, n, ROWS):
            j1 = min(n, j0 + ROWS)
            values = np.concatenate([ds["dtheta_rad"][j0:j1], ds["dv_mps"][j0:j1]], axis=1).astype(float)
            yield np.asarray(ds["time_s"][j0:j1], float), values, incr


def _csv_blocks(path: Path, gyro_unit: str | None, accel_unit: str | None):
    lines = csv_lines(path)
    header = None
    for _n, text in lines:
        if text.strip() and not text.lstrip().startswith("#"):
            header = text
            break
    if header is None:
        raise DataError(f"{path}: empty CSV (no header line)")
    names, time_col, found, ignored = csv_columns(path, header, gyro_unit, accel_unit)
    cols = [found[q][a] for q in ("gyro", "accel") for a in "xyz"]
    extra = [names.index(c) for c in ignored]
    t_factor = TIME_UNITS[names[time_col[0]].split("_")[1]]
    incr = np.array([found["gyro"]["x"][4], found["accel"]["x"][4]])
    stats = {c: [math.inf, -math.inf] for c in ignored}
    size = os.path.getsize(path)

    def blocks():
        first = True
        while True:
            texts = [text for _n, text in itertools.islice(lines, ROWS)]
            if not texts:
                return
            if first:
                with open(path, "rb") as fh:
                    gz = fh.read(2) == b"\x1f\x8b"          # compressed: no estimate from the size
                yield None if gz else int(size / (sum(len(t) for t in texts) / len(texts)))
                first = False
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    data = np.loadtxt(texts, delimiter=",", ndmin=2, comments="#")
            except ValueError as e:
                raise DataError(f"{path}: not a table of numbers below the header "
                                f"({shown(' '.join(str(e).split()), 120)})") from None
            if data.size == 0:
                continue
            if data.shape[1] != len(names):
                raise DataError(f"{path}: {data.shape[1]} columns of numbers, the header names {len(names)}")
            for c, i in zip(ignored, extra, strict=True):
                with np.errstate(invalid="ignore"):
                    stats[c][0] = min(stats[c][0], float(np.nanmin(data[:, i])))
                    stats[c][1] = max(stats[c][1], float(np.nanmax(data[:, i])))
            t = data[:, time_col[0]] * t_factor
            values = np.column_stack([data[:, i] * k for i, _p, _u, k, _inc in cols])
            check_range(path, t[:, None], "time", [names[time_col[0]]])
            check_range(path, values[:, 0:3], "gyro", [names[c[0]] for c in cols[0:3]])
            check_range(path, values[:, 3:6], "accel", [names[c[0]] for c in cols[3:6]])
            yield t, values, incr

    return blocks(), None, stats


# --------------------------------------------------------------------------------------------- checks

def _collect(path: Path, kind: str, source, total, trim_s: float, progress: Progress | None, site,
             ignored) -> StaticRecord:
    """Check and keep the blocks of ``source`` (its first item: the rows expected, or None)."""
    where = str(path)
    total = next(source, None) if total is None else total
    dt = t_prev = None
    blocks: list[np.ndarray] = []
    offset = sums = None
    t0 = None
    done = dropped = 0
    to_trim = None                 # samples to drop at the start
    ref = None                     # the first window's mean (6,)
    carry = np.empty((0, 6))       # samples of an unfinished window
    for t, values, incr in source:
        if dt is None:
            if len(t) < 2:
                raise DataError(f"{where}: {len(t)} sample(s): not a log")
            dt = float(np.median(np.diff(t[: min(len(t), 10000)])))
            if not dt > 0:
                raise DataError(f"{where}: time stamps not increasing (median step {dt:g} s)")
        _check_block(where, t, values, t_prev, dt, done)
        t_prev = float(t[-1])
        rate = values.copy()
        rate[:, 0:3] /= dt if incr[0] else 1.0
        rate[:, 3:6] /= dt if incr[1] else 1.0
        done += len(t)
        if progress is not None:
            progress(done, total)
        if to_trim is None:
            to_trim = int(round(trim_s / dt))
        skip = min(len(rate), to_trim - dropped)
        dropped += skip
        if skip == len(rate):
            continue
        rate = rate[skip:]
        if offset is None:
            offset = rate.mean(axis=0)
            sums = np.zeros((4, 6))
            t0 = float(t[skip]) - dt
        dev = rate - offset
        tt = (np.arange(len(dev)) + 0.5) * dt + (sum(len(b) for b in blocks)) * dt
        sums += [np.full(6, len(dev)), np.full(6, tt.sum()), np.full(6, (tt * tt).sum()), tt @ dev]
        blocks.append(dev.astype(np.float32))
        ref, carry = _check_rest(where, np.concatenate([carry, rate]), ref, dt, float(t[-1]))
    if dt is None or offset is None:
        if dropped:
            raise DataError(f"{where}: --trim-s: drops all {dropped} samples of the log")
        raise DataError(f"{where}: no data below the header")
    rec = StaticRecord(path, kind, dt, t0, blocks, offset, sums, site=site,
                       ignored={k: tuple(v) for k, v in ignored.items()}, trimmed=dropped)
    if rec.n < MIN_SAMPLES:
        raise DataError(f"{where}: {rec.n} samples{' after --trim-s' if dropped else ''}: an Allan deviation needs "
                        f"at least {MIN_SAMPLES} (averaging times from 1 to n/10 samples)")
    g = float(np.linalg.norm(rec.mean[3:6]))
    if abs(g / units.STANDARD_GRAVITY - 1.0) > GRAVITY_BAND:
        raise DataError(f"{where}: mean specific force {g:.4g} m/s²: not at rest under gravity (9.8 m/s²); "
                        "a wrong accelerometer unit? (name the columns accel_*_g, accel_*_mps2 …, "
                        "or --accel-unit)")
    return rec


def _check_block(where: str, t: np.ndarray, values: np.ndarray, t_prev: float | None, dt: float,
                 before: int) -> None:
    bad = ~np.isfinite(values) | ~np.isfinite(t)[:, None]
    if bad.any():
        j, c = (int(v) for v in np.argwhere(bad)[0])
        what = "time" if not np.isfinite(t[j]) else CHANNELS[c]
        raise DataError(f"{where}: sample {before + j}: {what} is not a finite number")
    steps = np.diff(t) if t_prev is None else np.diff(np.concatenate([[t_prev], t]))
    first = before if t_prev is None else before - 1
    back = np.flatnonzero(steps <= 0)
    if back.size:
        j = first + int(back[0]) + 1
        raise DataError(f"{where}: time stamps not increasing at sample {j}: several runs concatenated? "
                        "give each run as a file of its own (align characterise A.csv B.csv …)")
    off = np.flatnonzero(np.abs(steps - dt) > STEP_TOLERANCE * dt)
    if off.size:
        j = int(off[0])
        step = float(steps[j])
        t_at = float(t_prev if (t_prev is not None and j == 0) else t[j - (0 if t_prev is None else 1)])
        if step > dt:
            raise DataError(f"{where}: gap in the time stamps: {step:.6g} s from t = {t_at:.9g} s "
                            f"(≈ {step / dt - 1:.0f} samples missing at {1 / dt:.6g} Hz); an Allan deviation "
                            "needs an unbroken record: cut the log at the gap and give both parts")
        raise DataError(f"{where}: irregular time stamps: a step of {step:.6g} s at t = {t_at:.9g} s, "
                        f"the log's step is {dt:.6g} s (more than {STEP_TOLERANCE:.0%} apart)")


def _check_rest(where: str, rate: np.ndarray, ref, dt: float, t_end: float):
    """Windows of :data:`WINDOW_S`: the mean specific force keeps its direction and the mean rate
    its value (a static log); returns the reference window and the samples left over."""
    w = max(WINDOW_MIN, int(round(WINDOW_S / dt)))
    k = len(rate) // w
    if k == 0:
        return ref, rate
    means = rate[:k * w].reshape(k, w, 6).mean(axis=1)
    if ref is None:
        ref = means[0]
    f0 = ref[3:6] / max(np.linalg.norm(ref[3:6]), 1e-12)
    fn = means[:, 3:6] / np.maximum(np.linalg.norm(means[:, 3:6], axis=1), 1e-12)[:, None]
    tilt = np.degrees(np.arccos(np.clip(fn @ f0, -1.0, 1.0)))
    turn = np.linalg.norm(means[:, 0:3] - ref[0:3], axis=1) / units.DEG
    bad = np.flatnonzero((tilt > MAX_TILT_DEG) | (turn > MAX_RATE_CHANGE_DPS))
    if bad.size:
        j = int(bad[0])
        at = t_end - (len(rate) - j * w) * dt
        why = (f"the specific force turned {tilt[j]:.3g}° (more than {MAX_TILT_DEG:g}°)" if tilt[j] > MAX_TILT_DEG
               else f"the mean rate changed by {turn[j]:.3g} °/s (more than {MAX_RATE_CHANGE_DPS:g} °/s)")
        raise DataError(f"{where}: not at rest from t ≈ {at:.6g} s: {why}; characterise a static log "
                        "(cut the moving part out)")
    return ref, rate[k * w:]
