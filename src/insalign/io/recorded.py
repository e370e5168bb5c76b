"""``align process``: a recorded static IMU log through the Monte Carlo engine's own code path.

The log (the HDF5 layout of ``align imu``, ``docs/imu-model.md`` §5, or a CSV with the header of
``docs/process.md``) becomes an IMU *source* with the :class:`~insalign.physics.imu.ImuSimulator`
interface, :class:`RecordedImu`: the engine's IMU kernel computes each increment as
``(raw·σ + mean + var)·T``, and a recording is exactly ``σ = 0``, ``mean = 0``, ``var`` = the
recorded rates ``α/T, Δβ/T``. TRIAD on the first window, the INS and the filter are then those of
:func:`insalign.engine.batch.run_batch` (compiled, or ``INSALIGN_ENGINE=reference``), one run.

The filter never sees a truth: the plan's nominal attitude (where ``qd: from_imu`` evaluates Q_d)
is TRIAD's estimate from the first window, for an HDF5 file with a truth as for a CSV. A truth in
the file (an ``align imu`` export) is used only to record the errors as well.

Data checks (:func:`check_log`) raise :class:`DataError` with one line ``<file>: <what>: <why>``;
:func:`moved_spans` finds where the innovations say the vehicle moved (a warning).
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from insalign.core import units
from insalign.core.states import DRIFT
from insalign.scenario.plan import Plan, make_plan

#: ``mode`` attribute of a results file written by ``align process``.
MODE = "recorded"
#: The ``align imu`` file format this reads.
IMU_FORMAT = "insalign-imu"
#: A time step further than this fraction from the median step is irregular sampling or a gap.
STEP_TOLERANCE = 0.1
#: The measured rate must match ``imu.rate_hz`` to this fraction.
RATE_TOLERANCE = 1e-3
#: A channel repeating one value for this long is stuck (or clipped), s.
STUCK_S = 1.0
#: Mean |f| further than this fraction from the site's g: the accelerometer unit is wrong.
GRAVITY_TOLERANCE = 0.05
#: The gyro's mean |ω| may exceed the Earth rate by this many times the spec's bias bound.
GYRO_MARGIN = 3.0
#: Sliding window of the "vehicle moved" test, s, and its false-alarm probability per log.
MOVED_WINDOW_S = 10.0
MOVED_ALPHA = 1e-3

#: CSV column units: suffix → SI factor, per quantity.
ANGLE_UNITS = {"rad": 1.0, "mrad": 1e-3, "urad": 1e-6, "deg": units.DEG}
VELOCITY_UNITS = {"mps": 1.0, "ftps": 0.3048}
RATE_UNITS = {"rps": 1.0, "dps": units.DEG, "dph": units.DEG_PER_HOUR}
ACCEL_UNITS = {"mps2": 1.0, "g": units.STANDARD_GRAVITY, "mg": units.MILLI_G, "ftps2": 0.3048}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
#: What the options ``--gyro-unit`` / ``--accel-unit`` accept besides the suffixes.
UNIT_ALIASES = {"rad/s": "rps", "deg/s": "dps", "deg/h": "dph", "m/s^2": "mps2", "m/s2": "mps2", "ft/s^2": "ftps2",
                "ft/s2": "ftps2", "m/s": "mps", "ft/s": "ftps", "µrad": "urad"}
#: The column kinds of a CSV: name prefix → (quantity, units, is an increment).
COLUMN_KINDS = {"dtheta": ("gyro", ANGLE_UNITS, True), "gyro": ("gyro", RATE_UNITS, False),
                "dv": ("accel", VELOCITY_UNITS, True), "accel": ("accel", ACCEL_UNITS, False)}
UNIT_LABELS = {"rps": "rad/s", "dps": "deg/s", "dph": "deg/h", "mps2": "m/s²", "g": "g", "mg": "mg",
               "ftps2": "ft/s²", "rad": "rad", "mrad": "mrad", "urad": "µrad", "deg": "deg", "mps": "m/s",
               "ftps": "ft/s"}


class DataError(ValueError):
    """A log that cannot be processed as it is: one line, ``<file>: <what>: <why>``."""


@dataclass
class LogTruth:
    """The truth an ``align imu`` export carries (SI, body axes)."""

    q_ned_from_body: np.ndarray       #: (4,) true attitude
    euler_rad: np.ndarray             #: (3,) true roll, pitch, yaw
    gyro_bias_rps: np.ndarray         #: (3,) effective constant gyro error at rest
    accel_bias_mps2: np.ndarray       #: (3,)
    history: np.ndarray | None        #: (n, 6) [ε | ∇] of every sample, or None (constant)


@dataclass
class ImuLog:
    """A recorded log: increments at the end-of-interval times ``time_s`` (SI, body axes)."""

    path: Path
    kind: str                         #: "hdf5" | "csv"
    time_s: np.ndarray                #: (n,)
    dtheta_rad: np.ndarray            #: (n, 3)
    dv_mps: np.ndarray                #: (n, 3)
    columns: str                      #: how the input gave gyro and accelerometer (for messages and the file)
    truth: LogTruth | None = None
    site: dict | None = None          #: latitude_deg, longitude_deg, height_m of an HDF5 file
    #: the column kind (``dtheta``/``gyro``, ``dv``/``accel``) and unit suffix of each sensor
    gyro_kind: str = "dtheta"
    gyro_unit: str = "rad"
    accel_kind: str = "dv"
    accel_unit: str = "mps"
    #: a CSV of rates / specific force: ``dtheta_rad``/``dv_mps`` hold rad/s, m/s² until
    #: :func:`check_log` knows the period (then increments = rate × T)
    rates_pending: bool = False

    @property
    def n(self) -> int:
        return len(self.time_s)

    def sha256(self) -> str:
        return hashlib.sha256(self.path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------------------------- reading

def read_log(path: str | Path, gyro_unit: str | None = None, accel_unit: str | None = None) -> ImuLog:
    """Read an ``align imu`` HDF5 file or a CSV log (by content: HDF5's signature, else CSV)."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such file")
    with open(path, "rb") as fh:
        hdf5 = fh.read(8) == b"\x89HDF\r\n\x1a\n"
    if hdf5:
        if gyro_unit or accel_unit:
            raise DataError(f"{path}: --gyro-unit/--accel-unit: an HDF5 log is in SI (rad, m/s) by its layout")
        return _read_hdf5(path)
    return _read_csv(path, _unit_option(gyro_unit, "--gyro-unit"), _unit_option(accel_unit, "--accel-unit"))


def _unit_option(text: str | None, option: str) -> str | None:
    if text is None:
        return None
    u = UNIT_ALIASES.get(text.strip(), text.strip())
    known = set(ANGLE_UNITS) | set(RATE_UNITS) | set(ACCEL_UNITS) | set(VELOCITY_UNITS)
    if u not in known:
        raise DataError(f"{option} {text}: unknown unit (expected one of {', '.join(sorted(known))} "
                        "or rad/s, deg/s, deg/h, m/s^2, ft/s^2, m/s, ft/s)")
    return u


def _read_hdf5(path: Path) -> ImuLog:
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError:
        raise DataError(f"{path}: not a readable HDF5 file (truncated or corrupt)") from None
    with f:
        if f.attrs.get("format") != IMU_FORMAT:
            raise DataError(f"{path}: not an insalign IMU log (no format='{IMU_FORMAT}' attribute; "
                            "see docs/imu-model.md §5, or give a CSV)")
        arrays = {}
        for name, cols in (("time_s", None), ("dtheta_rad", 3), ("dv_mps", 3)):
            if f"imu/{name}" not in f:
                raise DataError(f"{path}: imu/{name}: missing")
            a = np.asarray(f[f"imu/{name}"][...], float)
            if (cols is None and a.ndim != 1) or (cols is not None and (a.ndim != 2 or a.shape[1] != cols)):
                raise DataError(f"{path}: imu/{name}: shape {a.shape}, expected (n,{'' if cols is None else ' 3'})")
            arrays[name] = a
        n = len(arrays["time_s"])
        for name in ("dtheta_rad", "dv_mps"):
            if len(arrays[name]) != n:
                raise DataError(f"{path}: imu/{name}: {len(arrays[name])} samples, imu/time_s has {n}")
        site = None
        if "site" in f and "latitude_deg" in f["site"].attrs:
            site = {k: float(f["site"].attrs[k]) for k in ("latitude_deg", "longitude_deg", "height_m")}
        truth = None
        if "truth" in f and "q_ned_from_body" in f["truth"]:
            t = f["truth"]
            hist = None
            if "gyro_bias_history_rps" in t:
                hist = np.concatenate([t["gyro_bias_history_rps"][...], t["accel_bias_history_mps2"][...]], axis=1)
            truth = LogTruth(np.asarray(t["q_ned_from_body"][...], float),
                             np.array([t.attrs["roll_deg"], t.attrs["pitch_deg"], t.attrs["yaw_deg"]], float)
                             * units.DEG,
                             np.asarray(t["gyro_bias_rps"][...], float), np.asarray(t["accel_bias_mps2"][...], float),
                             hist)
    return ImuLog(path, "hdf5", arrays["time_s"], arrays["dtheta_rad"], arrays["dv_mps"],
                  "increments dtheta_rad, dv_mps", truth=truth, site=site)


_COLUMN = re.compile(r"^(dtheta|gyro|dv|accel)_([xyz])(?:_([a-z0-9]+))?$")


def _read_csv(path: Path, gyro_unit: str | None, accel_unit: str | None) -> ImuLog:
    """CSV: ``#`` comment lines, one header line of column names, then numbers (``docs/process.md``)."""
    try:
        lines = path.read_text(encoding="utf-8", errors="strict").splitlines()
    except UnicodeDecodeError:
        raise DataError(f"{path}: neither HDF5 nor a text CSV file") from None
    skip = 0
    while skip < len(lines) and (not lines[skip].strip() or lines[skip].lstrip().startswith("#")):
        skip += 1
    if skip == len(lines):
        raise DataError(f"{path}: empty CSV (no header line)")
    names = [c.strip().lower() for c in lines[skip].split(",")]
    time_col = [i for i, c in enumerate(names) if re.fullmatch(r"time_(s|ms|us)", c)]
    if len(time_col) != 1:
        raise DataError(f"{path}: header: expected one time column time_s (or time_ms, time_us), got "
                        f"{', '.join(names)}")
    found: dict[str, dict] = {"gyro": {}, "accel": {}}
    ignored = []
    for i, c in enumerate(names):
        m = _COLUMN.match(c)
        if i == time_col[0] or not c:
            continue
        if m is None:                          # temperature, counters …: not ours
            ignored.append(c)
            continue
        prefix, axis, unit = m.groups()
        quantity, table, incr = COLUMN_KINDS[prefix]
        declared = gyro_unit if quantity == "gyro" else accel_unit
        option = "--gyro-unit" if quantity == "gyro" else "--accel-unit"
        if unit is not None and declared is not None and unit != declared:
            raise DataError(f"{path}: {option} {declared}: the header declares {c}")
        unit = unit or declared
        if unit is None:
            raise DataError(f"{path}: header: column {c} has no unit (name it {prefix}_{axis}_<unit> or pass {option})")
        if unit not in table:
            raise DataError(f"{path}: header: column {c}: unit {unit!r} is not one of {', '.join(table)} "
                            f"for {'increments' if incr else 'rates'} ({prefix}_*)")
        if axis in found[quantity]:
            raise DataError(f"{path}: header: two {quantity} columns for axis {axis}")
        found[quantity][axis] = (i, prefix, unit, table[unit], incr)
    for quantity in ("gyro", "accel"):
        cols = found[quantity]
        if sorted(cols) != ["x", "y", "z"]:
            raise DataError(f"{path}: header: {quantity} columns for axes {', '.join(sorted(cols)) or 'none'}; "
                            "expected x, y and z")
        if len({(c[1], c[2]) for c in cols.values()}) != 1:
            raise DataError(f"{path}: header: the three {quantity} columns must have the same kind and unit")
    try:
        data = np.loadtxt(lines[skip + 1:], delimiter=",", ndmin=2, comments="#")
    except ValueError as e:
        raise DataError(f"{path}: not a table of numbers below the header ({' '.join(str(e).split())})") from None
    if data.shape[0] == 0:
        raise DataError(f"{path}: no data below the header")
    if data.shape[1] != len(names):
        raise DataError(f"{path}: {data.shape[1]} columns of numbers, the header names {len(names)}")
    t = data[:, time_col[0]] * TIME_UNITS[names[time_col[0]].split("_")[1]]
    out = {}
    for quantity in ("gyro", "accel"):
        cols = found[quantity]
        out[quantity] = np.column_stack([data[:, cols[a][0]] * cols[a][3] for a in "xyz"])
        out[quantity + "_incr"] = next(iter(cols.values()))[4]
        out[quantity + "_unit"] = next(iter(cols.values()))[2]
    return ImuLog(path, "csv", t, out["gyro"], out["accel"],
                  f"gyro as {'increments' if out['gyro_incr'] else 'rates'} in {out['gyro_unit']}, accelerometer as "
                  f"{'increments' if out['accel_incr'] else 'specific force'} in {out['accel_unit']}"
                  + (f"; ignored columns {', '.join(ignored)}" if ignored else ""),
                  gyro_kind=found["gyro"]["x"][1], gyro_unit=out["gyro_unit"],
                  accel_kind=found["accel"]["x"][1], accel_unit=out["accel_unit"],
                  rates_pending=not (out["gyro_incr"] and out["accel_incr"]))


def _to_increments(log: ImuLog, dt_s: float) -> None:
    """A CSV of rates / specific force: the increment of each interval is rate × dt."""
    if not log.rates_pending:
        return
    if log.gyro_kind == "gyro":
        log.dtheta_rad = log.dtheta_rad * dt_s
    if log.accel_kind == "accel":
        log.dv_mps = log.dv_mps * dt_s
    log.rates_pending = False


# --------------------------------------------------------------------------------------------- checks

def check_scenario(plan: Plan) -> None:
    """The scenario keys a recording cannot honour."""
    from insalign.scenario.config import ConfigError

    s = plan.scenario
    if s.magnetometer.enabled:
        raise ConfigError("magnetometer.enabled: align process reads no magnetometer samples; set it to false")
    if s.ins.alignment != "triad":
        raise ConfigError("ins.alignment: given needs the true attitude; align process aligns with TRIAD")
    if plan.motion is not None:
        raise ConfigError(f"motion.kind: {s.motion.kind} simulates a turntable; align process takes a static log "
                          "(motion.kind: static)")
    if s.ins.velocity_noise_mps > 0:
        raise ConfigError("ins.velocity_noise_mps: simulates noise on the zero-velocity measurement; "
                          "a recording needs none (set 0)")


def check_log(log: ImuLog, plan: Plan) -> None:
    """The data checks of ``docs/process.md``; raises :class:`DataError` at the first defect."""
    p, where = plan, str(log.path)
    n = log.n
    every = np.concatenate([log.time_s[:, None], log.dtheta_rad, log.dv_mps], axis=1)
    bad = ~np.isfinite(every)
    if bad.any():
        j, c = np.argwhere(bad)[0]
        what = ("time", "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")[c]
        raise DataError(f"{where}: sample {j}: {what} is {every[j, c]}: every value must be a finite number")
    if n < 2:
        raise DataError(f"{where}: {n} sample(s): not a log")
    dt = np.diff(log.time_s)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        j = int(back[0]) + 1
        raise DataError(f"{where}: time stamps not increasing: sample {j} at t = {log.time_s[j]:.9g} s follows "
                        f"t = {log.time_s[j - 1]:.9g} s (sort the log, drop repeated samples)")
    step = float(np.median(dt))
    off = np.flatnonzero(np.abs(dt - step) > STEP_TOLERANCE * step)
    if off.size:
        j = int(off[0])
        if dt[j] > step:
            raise DataError(f"{where}: gap in the time stamps: {dt[j]:.6g} s from t = {log.time_s[j]:.9g} s "
                            f"(≈ {dt[j] / step - 1:.0f} samples missing at {1 / step:.6g} Hz); align process needs "
                            "an unbroken record: cut the log at the gap")
        raise DataError(f"{where}: irregular time stamps: a step of {dt[j]:.6g} s at t = {log.time_s[j]:.9g} s, "
                        f"the median is {step:.6g} s (more than {STEP_TOLERANCE:.0%} apart)")
    rate = 1.0 / step
    want = p.scenario.imu.rate_hz
    if abs(rate / want - 1.0) > RATE_TOLERANCE:
        ratio = rate / want
        if abs(ratio - round(ratio)) < 1e-3 and round(ratio) >= 2:
            k = int(round(ratio))
            how = (f"sum each {k} consecutive increments into one ({rate:g} Hz → {rate / k:g} Hz), or set "
                   f"imu.rate_hz: {rate:g} and ins.output_rate_hz: {rate / 4:g}")
        else:
            how = (f"set imu.rate_hz: {rate:.6g} and ins.output_rate_hz: {rate / 4:.6g} (the 4-sample algorithm "
                   f"needs the IMU at 4 × the output rate), or resample the log to {want:g} Hz")
        raise DataError(f"{where}: sampled at {rate:.6g} Hz, the scenario's imu.rate_hz is {want:g} Hz "
                        f"(4 × ins.output_rate_hz = {p.scenario.ins.output_rate_hz:g} Hz): {how}")
    _to_increments(log, p.imu_dt_s)
    if n < p.n_triad + p.n_sub:
        raise DataError(f"{where}: {n * p.imu_dt_s:g} s of data; the TRIAD window alone takes "
                        f"{p.scenario.ins.triad_window_s:g} s (ins.triad_window_s), and the filter one step more")
    if log.site is not None:
        s = p.scenario.site
        for key, tol in (("latitude_deg", 1e-6), ("longitude_deg", 1e-6), ("height_m", 1e-3)):
            mine, theirs = getattr(s, key), log.site[key]
            if abs(mine - theirs) > tol:
                raise DataError(f"{where}: site.{key}: the log was recorded at {theirs:g}, the scenario says "
                                f"{mine:g} (--set site.{key}={theirs:g})")
    _check_stuck(log, p)
    _check_units(log, p)


def _check_stuck(log: ImuLog, p: Plan) -> None:
    """A channel that repeats one value for :data:`STUCK_S` (a channel the spec gives noise)."""
    sigma = np.concatenate([p.gyro_noise_rps, p.accel_noise_mps2])
    run_min = max(2, int(round(STUCK_S / p.imu_dt_s)))
    data = np.concatenate([log.dtheta_rad, log.dv_mps], axis=1)
    names = ("gyro x", "gyro y", "gyro z", "accelerometer x", "accelerometer y", "accelerometer z")
    for c in range(6):
        if sigma[c] <= 0 or len(data) < run_min:
            continue
        x = data[:, c]
        change = np.flatnonzero(np.diff(x) != 0)
        starts = np.concatenate([[0], change + 1])
        ends = np.concatenate([change + 1, [len(x)]])
        longest = int(np.argmax(ends - starts))
        length = int(ends[longest] - starts[longest])
        if length >= run_min:
            j = int(starts[longest])
            value = x[j] / p.imu_dt_s
            unit, k = ("deg/s", 1 / units.DEG) if c < 3 else ("m/s²", 1.0)
            what = ("saturated" if x[j] in (x.max(), x.min()) and np.ptp(x) > 0 else "stuck")
            raise DataError(f"{log.path}: {names[c]} {what}: the same value {value * k:.6g} {unit} for "
                            f"{length} samples ({length * p.imu_dt_s:g} s) from t = {log.time_s[j]:.9g} s; "
                            "the white noise of the spec never repeats a value that long")


def _unit_suggestion(value_si: float, kind: str, unit: str, ok) -> str | None:
    """The unit of this column kind under which a mean ``value_si`` (read as ``unit``) is plausible."""
    table = COLUMN_KINDS[kind][1]
    for name, k in table.items():
        if name != unit and ok(value_si / table[unit] * k):
            return name
    return None


def _declare_hint(log: ImuLog, sensor: str, guess: str) -> str:
    kind = log.gyro_kind if sensor == "gyro" else log.accel_kind
    if log.kind == "hdf5":
        return f"the log's {kind} looks to be in {UNIT_LABELS[guess]}, not SI: convert it"
    return (f"the {'gyro' if sensor == 'gyro' else 'accelerometer'} looks to be in {UNIT_LABELS[guess]}: declare it "
            f"(a header column {kind}_x_{guess}, "
            f"or --{sensor}-unit {guess} with bare column names)")


def _check_units(log: ImuLog, p: Plan) -> None:
    """Mean |f| must be the site's g; mean |ω| the Earth rate within the spec's bias bound."""
    T = p.imu_dt_s
    f = float(np.linalg.norm(log.dv_mps.mean(axis=0))) / T
    g = p.gravity_mps2
    if abs(f / g - 1.0) > GRAVITY_TOLERANCE:
        guess = _unit_suggestion(f, log.accel_kind, log.accel_unit, lambda v: abs(v / g - 1.0) <= GRAVITY_TOLERANCE)
        hint = (_declare_hint(log, "accel", guess) if guess else
                "not a static accelerometer log in the declared unit (a vehicle at rest senses g)")
        raise DataError(f"{log.path}: mean |f| = {f:.6g} m/s², the site's g is {g:.6g} m/s²: {hint}")
    w = float(np.linalg.norm(log.dtheta_rad.mean(axis=0))) / T
    omega = float(np.linalg.norm(p.earth_rate_ned_rps))
    sp = p.sensor_spec
    # what the spec and the filter's P(0) allow for the drift (5σ each), the scale factor at Ω
    bias = np.abs(sp.turn_on_mean[:3]) + 5 * np.maximum(sp.turn_on_sigma[:3], p.p0_sigma[DRIFT]) + 5 * sp.gm_sigma[
        :3] + np.abs(sp.scale_factor[:3] + 5 * sp.scale_factor_sigma[:3]) * omega
    bound = GYRO_MARGIN * float(np.linalg.norm(bias)) + 5 * float(np.linalg.norm(p.gyro_noise_rps)) / math.sqrt(log.n)
    lo, hi = max(0.0, omega - bound), omega + bound
    if not lo <= w <= hi:
        guess = _unit_suggestion(w, log.gyro_kind, log.gyro_unit, lambda v: lo <= v <= hi)
        hint = _declare_hint(log, "gyro", guess) if guess else "the vehicle turned, or the gyro unit is wrong"
        raise DataError(f"{log.path}: mean |ω| = {w / units.DEG_PER_HOUR:.6g} deg/h, the Earth rate is "
                        f"{omega / units.DEG_PER_HOUR:.4g} deg/h and the scenario's gyro bias bound "
                        f"{bound / units.DEG_PER_HOUR:.3g} deg/h: {hint}")


# --------------------------------------------------------------------------------------------- the source

class RecordedImu:
    """A recorded log as an IMU source for :func:`insalign.engine.batch.run_batch` (one run, B = 1).

    :meth:`draw` gives zeros and ``sigma`` is 0 (no simulated noise), ``mean_rate`` is 0, and
    :meth:`variation` hands out the recorded rates ``[α/T | Δβ/T]`` of the next samples, so the
    compiled kernel's ``(raw·σ + mean + var)·T`` is the recorded increment (to rounding);
    :meth:`increments` gives the recorded increments themselves (TRIAD, the reference engine).
    With a truth, ``bias``/``drift`` and :meth:`step_sensor_errors` are the recorded ones.
    """

    def __init__(self, log: ImuLog, T: float):
        self.T = float(T)
        self.generators = [None]                       # one run; no random stream
        self.sigma = np.zeros(6)
        self.noisy = False
        self.scale_factor = None
        self._dtheta, self._dv = log.dtheta_rad[None], log.dv_mps[None]
        self._rate = np.concatenate([log.dtheta_rad, log.dv_mps], axis=1)[None] / self.T
        self._pos = 0
        self._chunk0 = 0
        self.last_variation = None
        t = log.truth
        self.has_truth = t is not None
        self.q_true_ned_from_body = None if t is None else t.q_ned_from_body
        self.bias = None if t is None else t.accel_bias_mps2[None]
        self.drift = None if t is None else t.gyro_bias_rps[None]
        self._history = None if t is None else t.history
        #: the recorder asks ``walk is None`` for constant sensor errors
        self.walk = None if self._history is None else "recorded"

    @property
    def mean_rate(self) -> np.ndarray:
        return np.zeros((1, 6))

    def draw(self, n: int) -> np.ndarray:
        return np.zeros((1, n, 6))

    def motion_delta(self, n: int) -> None:
        """No simulated motion: whatever the vehicle did is in the recording."""
        return None

    def _take(self, n: int) -> slice:
        if self._pos + n > self._rate.shape[1]:
            raise IndexError(f"the log has {self._rate.shape[1]} samples; asked for {self._pos + n}")
        sl = slice(self._pos, self._pos + n)
        self._chunk0 = self._pos
        self._pos += n
        self.last_variation = self._rate[:, sl]
        return sl

    def variation(self, n: int) -> np.ndarray:
        """The recorded rates of the next ``n`` samples (1, n, 6), rad/s and m/s²."""
        return self._rate[:, self._take(n)]

    def increments(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        sl = self._take(n)
        return self._dtheta[:, sl], self._dv[:, sl]

    def sensor_errors(self, variation=None) -> np.ndarray:
        return np.concatenate([self.drift, self.bias], axis=1)

    def step_sensor_errors(self, variation, rows) -> np.ndarray | None:
        """The recorded sensor errors (1, r, 6) at ``rows`` of the last chunk, None if constant."""
        if self._history is None or variation is None:
            return None
        idx = self._chunk0 + np.asarray(rows) % variation.shape[1]
        return self._history[None, np.atleast_1d(idx)]

    def current_sensor_errors(self) -> np.ndarray:
        if self._history is None:
            return self.sensor_errors()
        return self._history[None, max(self._pos - 1, 0)]


# --------------------------------------------------------------------------------------------- processing

@dataclass
class ProcessResult:
    path: Path
    plan: Plan
    log: ImuLog
    warnings: list[str]


def recorded_plan(log: ImuLog, scenario) -> Plan:
    """The plan of a log: the scenario with one run over the whole log (the samples after the
    TRIAD window, whole 4-sample steps; fewer than 4 left over are not used) and TRIAD's
    attitude of the first window as the nominal attitude. Runs the data checks."""
    from insalign.core.rotations import euler_from_C_ned_from_body
    from insalign.physics.triad import triad_from_increments
    from insalign.scenario.config import scenario_from_dict

    base = yaml.safe_load(scenario.to_yaml())
    plan0 = make_plan(scenario_from_dict(base, {"monte_carlo.runs": 1}, source="align process"))
    check_scenario(plan0)
    check_log(log, plan0)
    n_steps = (log.n - plan0.n_triad) // plan0.n_sub
    C0 = triad_from_increments(log.dtheta_rad[None, :plan0.n_triad], log.dv_mps[None, :plan0.n_triad],
                               plan0.imu_dt_s, plan0.gravity_ned, plan0.earth_rate_ned_rps)[0]
    roll, pitch, yaw = euler_from_C_ned_from_body(C0) / units.DEG
    over = {"monte_carlo.runs": 1, "duration_s": n_steps * plan0.step_dt_s, "attitude.roll_deg": float(roll),
            "attitude.pitch_deg": float(pitch), "attitude.yaw_deg": float(yaw)}
    return make_plan(scenario_from_dict(base, over, source="align process"))


def process(log: ImuLog, scenario, target: str | Path, engine: str | None = None) -> ProcessResult:
    """Align and calibrate from a log (:func:`recorded_plan`), write ``target`` (``mode = "recorded"``)."""
    from insalign.engine.batch import engine_id, run_batch
    from insalign.engine.health import NoUsableRuns, check_batch
    from insalign.io.store import ResultsWriter

    plan = recorded_plan(log, scenario)
    imu = RecordedImu(log, plan.imu_dt_s)
    res = run_batch(plan, np.array([0]), engine=engine, imu=imu)
    failures = check_batch(res, plan.record_steps, plan.step_dt_s, plan.layout.names)
    if failures:
        raise NoUsableRuns(target, 1, failures[0].where())
    t0 = float(log.time_s[plan.n_triad - 1])             # the log's time stamp of the plan's t = 0
    warnings = [moved_message(log.path, a + t0, b + t0, c, d) for a, b, c, d in
                moved_spans(plan.time_s, res.innovation[0], res.innovation_sigma[0])]
    header = {"input_path": str(log.path), "input_format": log.kind, "input_columns": log.columns,
              "input_sha256": log.sha256(), "input_samples": log.n,
              "samples_used": plan.n_triad + plan.n_sub * plan.n_steps,
              "has_truth": log.truth is not None, "warnings": "\n".join(warnings), "log_time_offset_s": t0,
              "nominal_attitude": "TRIAD's estimate of the first window (attitude in config_yaml)"}
    if log.truth is not None:
        header.update({f"true_{k}_deg": float(v / units.DEG) for k, v in zip(("roll", "pitch", "yaw"),
                                                                            log.truth.euler_rad, strict=True)})
    with ResultsWriter(target, plan, engine=engine_id(engine), mode=MODE, truth=log.truth is not None,
                       header=header) as w:
        w.write_batch(res)
        path = w.commit()
    return ProcessResult(path, plan, log, warnings)


# --------------------------------------------------------------------------------------------- innovations

def normalised_innovations(innovation: np.ndarray, innovation_sigma: np.ndarray) -> np.ndarray:
    """ν/√S (K, m) per record and component; NaN at record 0 (no update)."""
    return np.asarray(innovation, float) / np.asarray(innovation_sigma, float)


def innovation_test(innovation: np.ndarray, innovation_sigma: np.ndarray, level: float = 0.95) -> dict:
    """The χ² test of the normalised innovations over the whole log: under the filter's model
    the ``(ν_i/σ_i)²`` of every record after 0 and component are independent χ²(1) (the
    innovations of an optimal filter are white), so their sum is χ²(K m). Returns the mean of
    ``(ν/σ)²`` with its two-sided ``level`` band, per-component mean and RMS of ν/σ, and the verdict."""
    from scipy.stats import chi2

    z = normalised_innovations(innovation, innovation_sigma)[1:]
    z = z[np.all(np.isfinite(z), axis=1)]
    dof = z.size
    mean_sq = float(np.mean(z**2)) if dof else math.nan
    a = (1.0 - level) / 2.0
    lo, hi = (float(chi2.ppf(a, dof) / dof), float(chi2.ppf(1 - a, dof) / dof)) if dof else (math.nan, math.nan)
    verdict = ("consistent" if lo <= mean_sq <= hi else "too large (the data do not fit the model: noise above "
               "the spec, or motion)" if mean_sq > hi else
               "too small (S is pessimistic: R = filter.velocity_sigma_mps² or Q_d larger than the data need)")
    return {"records": int(z.shape[0]), "dof": int(dof), "mean_nis": mean_sq, "band": [lo, hi], "level": level,
            "mean": z.mean(axis=0).tolist() if dof else [], "rms": np.sqrt((z**2).mean(axis=0)).tolist() if dof else [],
            "verdict": verdict}


def moved_spans(time_s: np.ndarray, innovation: np.ndarray, innovation_sigma: np.ndarray,
                window_s: float = MOVED_WINDOW_S, alpha: float = MOVED_ALPHA) -> list[tuple]:
    """Where the vehicle seems to have moved: sliding windows of ``window_s`` whose sum of
    ``(ν/σ)²`` exceeds its χ²(W m) bound at ``alpha`` shared (Bonferroni) over the log's
    disjoint windows. Returns merged spans ``(t0, t1, largest window χ²/dof, bound/dof)``, s."""
    from scipy.stats import chi2

    z2 = normalised_innovations(innovation, innovation_sigma)[1:] ** 2
    t = np.asarray(time_s)[1:]
    if len(t) < 2:
        return []
    dt = float(t[1] - t[0])
    W = max(1, int(round(window_s / dt)))
    if len(t) < W:
        W = len(t)
    m = z2.shape[1]
    q = np.nan_to_num(z2, nan=0.0).sum(axis=1)
    c = np.concatenate([[0.0], np.cumsum(q)])
    win = c[W:] - c[:-W]                                   # window ending at record i + W − 1
    n_windows = max(1, len(t) // W)
    bound = float(chi2.ppf(1.0 - alpha / n_windows, W * m))
    hits = np.flatnonzero(win > bound)
    spans = []
    for i in hits:
        t0, t1 = float(t[i] - dt), float(t[i + W - 1])
        if spans and t0 <= spans[-1][1]:
            spans[-1] = (spans[-1][0], t1, max(spans[-1][2], float(win[i] / (W * m))), spans[-1][3])
        else:
            spans.append((t0, t1, float(win[i] / (W * m)), bound / (W * m)))
    return spans


def moved_message(path, t0: float, t1: float, ratio: float, bound: float) -> str:
    """The warning of one span; ``t0``, ``t1`` in the log's own time stamps, s."""
    return (f"{path}: the vehicle moved (or the data leave the model) between t = {t0:.6g} s and {t1:.6g} s "
            f"(log time): normalised innovation χ²/dof = {ratio:.3g} over {MOVED_WINDOW_S:g} s, "
            f"bound {bound:.3g} ({1 - MOVED_ALPHA:.1%}); the alignment assumes the vehicle at rest")


# --------------------------------------------------------------------------------------------- summary

def recorded_summary(f) -> dict:
    """The final estimates of a ``mode = "recorded"`` file (SI and engineer units), the innovation
    test and the moved spans; with a truth also the final errors."""
    from insalign.core.states import layout_from_names

    layout = layout_from_names(f.attrs["state_names"])
    r = f["runs"]
    t = f["time_s"][...]
    att, att_sig = r["attitude_post"][0, -1], r["attitude_sigma_post"][0, -1]
    est, sig = r["estimate_post"][0, -1], r["sigma_post"][0, -1]
    out = {"mode": MODE, "name": str(f.attrs["name"]), "filter_kind": str(f.attrs["filter_kind"]),
           "input": str(f.attrs.get("input_path", "")), "time_s": float(t[-1])}
    heading = float(np.degrees(att[2]) % 360.0)
    out["attitude"] = {k: {"value_deg": v, "sigma_deg": float(np.degrees(s)), "sigma_arcmin": float(s / units.ARCMIN)}
                       for k, v, s in (("roll", float(np.degrees(att[0])), att_sig[0]),
                                       ("pitch", float(np.degrees(att[1])), att_sig[1]),
                                       ("heading", heading, att_sig[2]))}
    out["states"] = []
    for g in layout.groups:
        for i in range(layout.n)[layout.slice(g)]:
            row = {"state": layout.names[i], "label": layout.labels[i], "estimate_si": float(est[i]),
                   "sigma_si": float(sig[i]), "unit": g.display_unit, "factor": g.display_factor}
            if "error_post" in r:
                row["error_si"] = float(r["error_post"][0, -1, i])
            out["states"].append(row)
    out["innovations"] = innovation_test(r["innovation"][0], r["innovation_sigma"][0])
    off = float(f.attrs.get("log_time_offset_s", 0.0))      # moved spans in the log's time stamps
    out["moved"] = [{"t0_s": a + off, "t1_s": b + off, "chi2_per_dof": c, "bound_per_dof": d}
                    for a, b, c, d in moved_spans(t, r["innovation"][0], r["innovation_sigma"][0])]
    if "true_roll_deg" in f.attrs:
        true = np.array([f.attrs["true_roll_deg"], f.attrs["true_pitch_deg"], f.attrs["true_yaw_deg"]]) * units.DEG
        err = (att - true + np.pi) % (2 * np.pi) - np.pi
        for k, e in zip(("roll", "pitch", "heading"), err, strict=True):
            out["attitude"][k]["error_arcmin"] = float(e / units.ARCMIN)
    return out


def print_recorded_summary(s: dict, console=None) -> None:
    """`align summary` / `align process` of a recording: attitude, sensor errors, innovations."""
    from rich.console import Console
    from rich.table import Table

    con = console or Console()
    truth = "error_arcmin" in s["attitude"]["roll"]
    t = Table(title=f"{s['name']} (recorded: {s['input']}): {s['filter_kind'].upper()} at t = {s['time_s']:g} s")
    for col in ("attitude", "estimate", "σ", "σ") + (("error", "|error|/σ") if truth else ()):
        t.add_column(col, justify="left" if col == "attitude" else "right")
    for k, a in s["attitude"].items():
        extra = ((f"{a['error_arcmin']:+.3g}′", f"{abs(a['error_arcmin']) / a['sigma_arcmin']:.2f}") if truth else ())
        t.add_row(k, f"{a['value_deg']:.4f}°", f"{a['sigma_deg']:.4f}°", f"{a['sigma_arcmin']:.3g}′", *extra)
    con.print(t)
    t = Table(title="states (sensor errors: the total estimate)")
    for col in ("state", "estimate", "σ", "unit") + (("error", "|error|/σ") if truth else ()):
        t.add_column(col, justify="left" if col == "state" else "right")
    for r in s["states"]:
        k = r["factor"]
        extra = ()
        if truth and "error_si" in r:
            extra = (f"{r['error_si'] * k:+.4g}", f"{abs(r['error_si']) / r['sigma_si']:.2f}")
        t.add_row(r["label"], f"{r['estimate_si'] * k:+.4g}", f"{r['sigma_si'] * k:.4g}", r["unit"], *extra)
    con.print(t)
    inn = s["innovations"]
    con.print(f"normalised innovations: mean (ν/σ)² = {inn['mean_nis']:.4g} over {inn['records']} records × "
              f"{len(inn['rms'])} components, {inn['level']:.0%} band [{inn['band'][0]:.4g}, {inn['band'][1]:.4g}]: "
              f"{inn['verdict']}; RMS ν/σ per component " + ", ".join(f"{v:.3g}" for v in inn["rms"]))
    for m in s["moved"]:
        con.print(f"moved: t = {m['t0_s']:.6g} … {m['t1_s']:.6g} s (χ²/dof {m['chi2_per_dof']:.3g} > "
                  f"{m['bound_per_dof']:.3g})")
