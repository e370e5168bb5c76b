"""Recorded IMU logs: reading an ``align imu`` HDF5 file or a CSV log into an :class:`ImuLog`.

The HDF5 layout is that of ``align imu`` (``docs/imu-model.md`` §5); a CSV has the header of
``docs/process.md`` (column names carry the unit, or ``--gyro-unit`` / ``--accel-unit`` declare
it). Everything is SI and body axes once read. The unit options, and the guess of a plausible
unit for a wrong one (:func:`unit_suggestion`, :func:`declare_hint`, for the data checks of
:mod:`insalign.io.log_checks`), are here too.

A log that cannot be read raises :class:`DataError` with one line ``<file>: <what>: <why>``.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from insalign.core import units
from insalign.core.errors import BadInputError

#: ``mode`` attribute of a results file written by ``align process``.
MODE = "recorded"
#: The ``align imu`` file format this reads.
IMU_FORMAT = "insalign-imu"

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


class DataError(BadInputError):
    """A log that cannot be processed as it is: one line, ``<file>: <what>: <why>``."""


@dataclass
class LogTruth:
    """The truth an ``align imu`` export carries (SI, body axes)."""

    q_ned_from_body: np.ndarray       #: (4,) true attitude
    euler_rad: np.ndarray             #: (3,) true roll, pitch, yaw
    gyro_bias_rps: np.ndarray         #: (3,) effective constant gyro error at rest
    accel_bias_mps2: np.ndarray       #: (3,)
    history: np.ndarray | None        #: (n, 6) [ε | ∇] of every sample, or None (constant)
    #: (n, 4) true ``q_ned_from_body`` at the end of every sample of a moving base (then
    #: :attr:`q_ned_from_body` is the mean attitude it sways about), or None: a still base
    q_history: np.ndarray | None = None
    #: (n, 3) true velocity of the IMU over the ground at the end of every sample, m/s NED, or None
    velocity_history_mps: np.ndarray | None = None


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
    #: :func:`~insalign.io.log_checks.check_log` knows the period (then increments = rate × T)
    rates_pending: bool = False
    #: the unit of the time column as the input named it (``s``, ``ms``, ``us``; HDF5: s)
    time_unit: str = "s"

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


#: The datasets of an IMU log file (``align imu``'s layout): name → components per sample (None: a vector).
IMU_DATASETS = (("time_s", None), ("dtheta_rad", 3), ("dv_mps", 3))
#: Most samples an HDF5 log may hold (30 days at 1 kHz): a larger shape is refused before reading.
MAX_SAMPLES = 30 * 86400 * 1000


def _read_hdf5(path: Path) -> ImuLog:
    """An ``align imu`` file, or any HDF5 file with its three ``imu/`` datasets (no ``format``
    attribute needed); every dataset and attribute read is checked for presence, kind and shape."""
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise DataError(f"{path}: not a readable HDF5 file (truncated or corrupt)") from None
    with f:
        fmt = f.attrs.get("format")
        has = [isinstance(f.get(f"imu/{name}"), h5py.Dataset) for name, _ in IMU_DATASETS]
        if fmt is not None and _text(fmt) != IMU_FORMAT:
            raise DataError(f"{path}: not an insalign IMU log (format={shown(_text(fmt))}, expected '{IMU_FORMAT}'; "
                            "see docs/imu-model.md §5, or give a CSV)")
        if fmt is None and not any(has):
            raise DataError(f"{path}: not an insalign IMU log (no format='{IMU_FORMAT}' attribute and no "
                            "imu/time_s, imu/dtheta_rad, imu/dv_mps datasets; see docs/imu-model.md §5, or give a CSV)")
        arrays = {name: _numbers(path, f, f"imu/{name}", cols) for name, cols in IMU_DATASETS}
        n = len(arrays["time_s"])
        for name in ("dtheta_rad", "dv_mps"):
            if len(arrays[name]) != n:
                raise DataError(f"{path}: imu/{name}: {len(arrays[name])} samples, imu/time_s has {n}")
        site = None
        if "site" in f and "latitude_deg" in f["site"].attrs:
            site = {k: _number_attr(path, f["site"], "site", k) for k in ("latitude_deg", "longitude_deg", "height_m")}
        truth = None
        if "truth" in f and "q_ned_from_body" in f["truth"]:
            t = f["truth"]
            hist = None
            if "gyro_bias_history_rps" in t or "accel_bias_history_mps2" in t:
                hist = np.concatenate([_numbers(path, f, "truth/gyro_bias_history_rps", 3),
                                       _numbers(path, f, "truth/accel_bias_history_mps2", 3)], axis=1)
                if len(hist) != n:
                    raise DataError(f"{path}: truth/gyro_bias_history_rps: {len(hist)} samples, imu/time_s has {n}")
            q_hist = v_hist = None
            if "q_ned_from_body_history" in t or "velocity_ned_history_mps" in t:     # a moving base
                q_hist = _numbers(path, f, "truth/q_ned_from_body_history", 4)
                v_hist = _numbers(path, f, "truth/velocity_ned_history_mps", 3)
                for name, arr in (("q_ned_from_body_history", q_hist), ("velocity_ned_history_mps", v_hist)):
                    if len(arr) != n:
                        raise DataError(f"{path}: truth/{name}: {len(arr)} samples, imu/time_s has {n}")
            truth = LogTruth(_numbers(path, f, "truth/q_ned_from_body", 4, vector=True),
                             np.array([_number_attr(path, t, "truth", k) for k in ("roll_deg", "pitch_deg", "yaw_deg")])
                             * units.DEG,
                             _numbers(path, f, "truth/gyro_bias_rps", 3, vector=True),
                             _numbers(path, f, "truth/accel_bias_mps2", 3, vector=True), hist, q_hist, v_hist)
    return ImuLog(path, "hdf5", arrays["time_s"], arrays["dtheta_rad"], arrays["dv_mps"],
                  "increments dtheta_rad, dv_mps", truth=truth, site=site)


def _text(value) -> str:
    return value.decode(errors="replace") if isinstance(value, bytes) else str(value)


def _numbers(path: Path, f, name: str, cols: int | None, vector: bool = False) -> np.ndarray:
    """Dataset ``name`` as floats: present, numeric, of shape (n,) (``cols`` None), (n, cols), or
    (cols,) with ``vector``; else a :class:`DataError` naming it."""
    ds = f.get(name)
    if ds is None:
        raise DataError(f"{path}: {name}: missing" + ("" if name.startswith("imu/") else
                        " (an align imu export has it; without a truth group the log is processed without a truth)"))
    if not isinstance(ds, h5py.Dataset):
        raise DataError(f"{path}: {name}: a group, expected a dataset of numbers")
    if ds.dtype.kind not in "iuf":
        raise DataError(f"{path}: {name}: values of type {ds.dtype}, expected numbers (float64)")
    want = (cols,) if vector else ((-1,) if cols is None else (-1, cols))
    if len(ds.shape) != len(want) or any(w != -1 and w != d for w, d in zip(want, ds.shape, strict=True)):
        shape = ", ".join("n" if w == -1 else str(w) for w in want)
        raise DataError(f"{path}: {name}: shape {ds.shape}, expected ({shape}{',' if len(want) == 1 else ''})")
    if ds.size > MAX_SAMPLES * 3:
        raise DataError(f"{path}: {name}: {ds.shape[0]} samples, more than an IMU log holds ({MAX_SAMPLES:.3g})")
    return np.asarray(ds[...], float)


def _number_attr(path: Path, group, where: str, key: str) -> float:
    if key not in group.attrs:
        raise DataError(f"{path}: {where}: attribute {key} missing")
    try:
        return float(group.attrs[key])
    except (TypeError, ValueError):
        raise DataError(f"{path}: {where}: attribute {key} is {shown(_text(group.attrs[key]))}, expected a number"
                        ) from None


_COLUMN = re.compile(r"^(dtheta|gyro|dv|accel)_([xyz])(?:_([a-z0-9]+))?$")


#: Longest line of a CSV log, bytes: a log line is ~200; a file without line breaks (binary
#: data, a sparse file of NULs) is refused after reading this much, not read whole.
MAX_LINE_BYTES = 1 << 16
#: Largest magnitude accepted in SI (rad/s or rad per sample, m/s² or m/s per sample, s): beyond
#: any IMU, and the overflow of 1e308 would reach the checks as ∞.
MAX_SI = {"gyro": 1e4, "accel": 1e5, "time": 1e10}
_BOM = b"\xef\xbb\xbf"
_GZIP = b"\x1f\x8b"


def shown(text: str, limit: int = 60) -> str:
    """Text from a file, safe to print on one line: quoted, control bytes escaped, cut to ``limit``."""
    text = repr(str(text))[1:-1]
    return "'" + (text if len(text) <= limit else text[:limit] + "…") + "'"


def _table_error(path: Path, numpy_text: str, n_names: int) -> str:
    """numpy's complaint about the numbers below the header in this module's terms: samples counted
    from 0 (as every other message here), the file's own line number, no advice about ``usecols``."""
    import re

    m = re.search(r"number of columns changed from (\d+) to (\d+) at row (\d+)", numpy_text)
    if m is None:
        return f"{path}: not a table of numbers below the header ({shown(' '.join(numpy_text.split()), 120)})"
    sample = int(m.group(3)) - 1                     # numpy counts the data rows from 1
    seen, line_no, header_seen = -1, None, False
    for n, text in _lines(path):                     # only on error: find the file line of that sample
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        if not header_seen:
            header_seen = True
            continue
        seen += 1
        if seen == sample:
            line_no = n
            break
    where = f"sample {sample}" + (f" (line {line_no} of the file)" if line_no is not None else "")
    return (f"{path}: {where} has {m.group(2)} comma-separated values, the header names {n_names} columns "
            "(a cut or merged line?)")


def _lines(path: Path):
    """``(line number, text)`` of a CSV log, read line by line (a gzip file through gzip), each
    line bounded by :data:`MAX_LINE_BYTES`; a NUL byte (binary data) or a byte that is not UTF-8
    outside a comment is a :class:`DataError` naming the line and the byte. A UTF-8 BOM is dropped."""
    import gzip

    with open(path, "rb") as raw:
        gz = raw.read(2) == _GZIP
    with (gzip.open(path, "rb") if gz else open(path, "rb")) as fh:
        n = 0
        while True:
            try:
                line = fh.readline(MAX_LINE_BYTES + 1)
            except (OSError, EOFError) as err:           # a gzip stream cut or corrupt
                raise DataError(f"{path}: gzip data unreadable after line {n} ({' '.join(str(err).split())})") from None
            if not line:
                return
            n += 1
            if n == 1 and line.startswith(_BOM):
                line = line[len(_BOM):]
            nul = line.find(b"\x00")
            if nul >= 0:
                raise DataError(f"{path}: line {n}, byte {nul + 1}: a NUL byte: binary data, neither HDF5 nor a "
                                "text CSV")
            if len(line) > MAX_LINE_BYTES:
                raise DataError(f"{path}: line {n} is longer than {MAX_LINE_BYTES} bytes: not a CSV log")
            if line.lstrip().startswith(b"#"):           # a comment: its text does not matter
                yield n, line.decode("utf-8", errors="replace")
                continue
            try:
                yield n, line.decode("utf-8")
            except UnicodeDecodeError as err:
                raise DataError(f"{path}: line {n}, byte {err.start + 1}: 0x{line[err.start]:02x} is not UTF-8 "
                                "(latin-1 or another code page? save the file as UTF-8)") from None


def csv_columns(path: Path, header: str, gyro_unit: str | None, accel_unit: str | None):
    """The columns of a CSV log's header line (``docs/process.md``): ``(names, [time column],
    found, ignored)`` with ``found[quantity][axis] = (index, prefix, unit, SI factor, is an
    increment)``; a header that cannot be read raises :class:`DataError`."""
    names = [c.strip().lower() for c in header.split(",")]
    time_col = [i for i, c in enumerate(names) if re.fullmatch(r"time_(s|ms|us)", c)]
    if len(time_col) != 1:
        raise DataError(f"{path}: header: expected one time column time_s (or time_ms, time_us), got "
                        f"{shown(', '.join(names), 120)}")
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
    return names, time_col, found, ignored


def _read_csv(path: Path, gyro_unit: str | None, accel_unit: str | None) -> ImuLog:
    """CSV: ``#`` comment lines, one header line of column names, then numbers (``docs/process.md``).
    Read as a stream (:func:`_lines`): memory is the numbers, not the text."""
    import warnings

    lines = _lines(path)
    header = None
    for _n, text in lines:
        if text.strip() and not text.lstrip().startswith("#"):
            header = text
            break
    if header is None:
        raise DataError(f"{path}: empty CSV (no header line)")
    names, time_col, found, ignored = csv_columns(path, header, gyro_unit, accel_unit)
    try:
        with warnings.catch_warnings():              # "input contained no data": said below, in one line
            warnings.simplefilter("ignore")
            data = np.loadtxt((text for _n, text in lines), delimiter=",", ndmin=2, comments="#")
    except DataError:                                 # the line reader's own one line (a NUL, a bad byte)
        raise
    except ValueError as e:
        raise DataError(_table_error(path, str(e), len(names))) from None
    if data.shape[0] == 0:
        raise DataError(f"{path}: no data below the header")
    if data.shape[1] != len(names):
        raise DataError(f"{path}: {data.shape[1]} columns of numbers, the header names {len(names)}")
    t = data[:, time_col[0]] * TIME_UNITS[names[time_col[0]].split("_")[1]]
    _check_range(path, t[:, None], "time", [names[time_col[0]]])
    out = {}
    for quantity in ("gyro", "accel"):
        cols = found[quantity]
        out[quantity] = np.column_stack([data[:, cols[a][0]] * cols[a][3] for a in "xyz"])
        _check_range(path, out[quantity], quantity, [names[cols[a][0]] for a in "xyz"])
        out[quantity + "_incr"] = next(iter(cols.values()))[4]
        out[quantity + "_unit"] = next(iter(cols.values()))[2]
    return ImuLog(path, "csv", t, out["gyro"], out["accel"],
                  f"gyro as {'increments' if out['gyro_incr'] else 'rates'} in {out['gyro_unit']}, accelerometer as "
                  f"{'increments' if out['accel_incr'] else 'specific force'} in {out['accel_unit']}"
                  + (f"; ignored columns {', '.join(ignored)}" if ignored else ""),
                  gyro_kind=found["gyro"]["x"][1], gyro_unit=out["gyro_unit"],
                  accel_kind=found["accel"]["x"][1], accel_unit=out["accel_unit"],
                  time_unit=names[time_col[0]].split("_")[1],
                  rates_pending=not (out["gyro_incr"] and out["accel_incr"]))


def csv_lines(path: Path):
    """``(line number, text)`` of a CSV log, line by line (gzip read through), each line checked as
    :func:`read_log` checks it (a NUL byte, a line too long, a byte that is not UTF-8)."""
    return _lines(Path(path))


def unit_option(text: str | None, option: str) -> str | None:
    """The unit suffix of a ``--gyro-unit`` / ``--accel-unit`` value (aliases resolved), or None."""
    return _unit_option(text, option)


def check_range(path: Path, si: np.ndarray, quantity: str, names: list[str]) -> None:
    """Refuse a finite value beyond :data:`MAX_SI` (``quantity`` gyro, accel or time), naming its sample."""
    _check_range(path, si, quantity, names)


def _check_range(path: Path, si: np.ndarray, quantity: str, names: list[str]) -> None:
    """Refuse a finite value beyond :data:`MAX_SI` (NaN is left to the data checks), naming its sample."""
    with np.errstate(invalid="ignore", over="ignore"):
        bad = np.abs(si) > MAX_SI[quantity]
    if bad.any():
        j, c = (int(v[0]) for v in np.nonzero(bad))
        raise DataError(f"{path}: sample {j}: {names[c]} is {si[j, c]:.3g} in SI: beyond any IMU "
                        f"(|value| ≤ {MAX_SI[quantity]:g}); a corrupt or mis-scaled column")


def to_increments(log: ImuLog, dt_s: float) -> None:
    """A CSV of rates / specific force: the increment of each interval is rate × dt."""
    if not log.rates_pending:
        return
    if log.gyro_kind == "gyro":
        log.dtheta_rad = log.dtheta_rad * dt_s
    if log.accel_kind == "accel":
        log.dv_mps = log.dv_mps * dt_s
    log.rates_pending = False


# --------------------------------------------------------------------------------------------- units

def unit_suggestion(value_si: float, kind: str, unit: str, ok) -> str | None:
    """The unit of this column kind under which a mean ``value_si`` (read as ``unit``) is plausible."""
    table = COLUMN_KINDS[kind][1]
    for name, k in table.items():
        if name != unit and ok(value_si / table[unit] * k):
            return name
    return None


def declare_hint(log: ImuLog, sensor: str, guess: str) -> str:
    kind = log.gyro_kind if sensor == "gyro" else log.accel_kind
    if log.kind == "hdf5":
        return f"the log's {kind} looks to be in {UNIT_LABELS[guess]}, not SI: convert it"
    return (f"the {'gyro' if sensor == 'gyro' else 'accelerometer'} looks to be in {UNIT_LABELS[guess]}: declare it "
            f"(a header column {kind}_x_{guess}, "
            f"or --{sensor}-unit {guess} with bare column names)")
