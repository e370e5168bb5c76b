"""The catalogue of bad inputs: each gets exit 2 (3: a run without a usable run), one line naming
the field, option or file, no traceback, and leaves every existing file untouched.
``scripts/bad_inputs_table.py`` renders it into ``docs/bad-inputs.md``; ``tests/test_bad_inputs.py``
runs every row through the installed ``align`` console script."""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import h5py
import numpy as np
import yaml

GOOD = {"name": "t", "duration_s": 2.0, "monte_carlo": {"runs": 2, "n_jobs": 1}}
#: A case must finish within this many seconds (a FIFO read would hang forever).
TIMEOUT_S = 120


class Case(NamedTuple):
    id: str
    description: str
    text: str | None                    #: scenario YAML written to {cfg}, or None
    maker: Callable | None              #: makes the results file {res}, or None
    argv: list[str]                     #: placeholders {cfg} {out} {res} {dir} {fifo} {long}
    expected: str                       #: a part of the message
    code: int = 2                       #: exit code


def align_command() -> list[str]:
    """The installed console script beside this interpreter (the venv's), else the one on PATH."""
    exe = Path(sys.executable).with_name("align")
    found = str(exe) if exe.exists() else shutil.which("align")
    assert found, "the align console script is not installed (pip install -e .)"
    return [found]


def run_align(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``align ARGV`` (``-q`` added to a run) in ``cwd``, bounded in time."""
    argv = list(argv) + (["-q"] if argv[:1] == ["run"] else [])
    return subprocess.run(align_command() + argv, cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT_S,
                          stdin=subprocess.DEVNULL)


def scenario(**dotted) -> str:
    """GOOD with ``a__b__c=value`` overrides, as YAML text."""
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    for key, v in dotted.items():
        node = data
        *path, last = key.split("__")
        for k in path:
            node = node.setdefault(k, {})
        node[last] = v
    return yaml.safe_dump(data)


def _h5_other(path):
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)


def _h5_newer(path):
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "insalign-results"
        f.attrs["format_version"] = 99


@functools.cache
def _good_results() -> bytes:
    """The bytes of a real results file of GOOD (computed once per process)."""
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "good.yaml"
        cfg.write_text(yaml.safe_dump(GOOD))
        r = run_align(["run", str(cfg), "-o", str(Path(tmp) / "good.h5")], Path(tmp))
        assert r.returncode == 0, r.stderr
        return (Path(tmp) / "good.h5").read_bytes()


def _good(path):
    """A real results file of GOOD."""
    path.write_bytes(_good_results())


def _imu_log(path):
    """An `align imu` log of GOOD (not a results file)."""
    from insalign.io.imu_export import simulate_recording, write_recording
    from insalign.scenario.config import scenario_from_dict
    from insalign.scenario.plan import make_plan

    write_recording(path, simulate_recording(make_plan(scenario_from_dict(dict(GOOD))), 1.0))


def _with_nan(path):
    """A real results file with a NaN in a run that is not marked as failed."""
    path.write_bytes(_good_results())
    with h5py.File(path, "r+") as f:
        f["runs/error_post"][0, -1, 0] = np.nan


def _truncated(path):
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "insalign-results"
        f["x"] = np.zeros(10000)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


#: Lock files held by this process, standing for a run in progress (kept open: the lock lives with them).
_HELD: list[int] = []


def _in_use(path):
    """A real results file whose target lock is held, as by an ``align run`` in progress."""
    import fcntl

    path.write_bytes(_good_results())
    fd = os.open(path.with_name(path.name + ".lock"), os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    os.write(fd, f"{os.getpid()}\n".encode())
    _HELD.append(fd)


# --- IMU logs for `align process` (written to {log}) ---

#: 12 s at 100 Hz: the TRIAD window of GOOD (10 s) and a few filter steps
LOG_SECONDS = 12.0
RATE_HEADER = "time_s,gyro_x_rps,gyro_y_rps,gyro_z_rps,accel_x_mps2,accel_y_mps2,accel_z_mps2"


def _static_log(seconds: float = LOG_SECONDS, rate_hz: float = 100.0):
    """A level static log at GOOD's site (default −23.2°): time (s), rate (rad/s), specific force (m/s²)
    with GOOD's white noise (0.01 deg/h, 0.05 mg per sample)."""
    import math

    from insalign.core.seeds import run_streams

    rng = run_streams(99, 0)["imu"]
    n = int(round(seconds * rate_hz))
    lat, omega, g = math.radians(-23.2), 7.292115e-5, 9.7876
    w = np.array([omega * math.cos(lat), 0.0, -omega * math.sin(lat)]) + rng.standard_normal((n, 3)) * 4.85e-8
    f = np.array([0.0, 0.0, -g]) + rng.standard_normal((n, 3)) * 4.9e-4
    return np.arange(1, n + 1) / rate_hz, w, f


def _csv(path, t, w, f, header=RATE_HEADER):
    np.savetxt(path.with_name("log.csv"), np.column_stack([t, w, f]), delimiter=",", header=header, comments="",
               fmt="%.17g")


def _log_backwards(path):
    t, w, f = _static_log()
    t[600], t[601] = t[601], t[600]
    _csv(path, t, w, f)


def _log_gap(path):
    t, w, f = _static_log()
    keep = np.r_[0:500, 550:len(t)]
    _csv(path, t[keep], w[keep], f[keep])


def _log_gap_free(path):
    t, w, f = _static_log()
    _csv(path, t, w, f)


def _log_ragged(path):
    _log_gap_free(path)
    log = path.with_name("log.csv")
    lines = log.read_text().split("\n")
    lines[60] += ",1.0"                              # sample 59: line 61 of the file (the header is line 1)
    log.write_text("\n".join(lines))


def _log_late(path):
    t, w, f = _static_log()
    t[500:] += 0.15 / 100.0                          # one step 15 % long, every later one as before
    _csv(path, t, w, f)


def _log_200hz(path):
    t, w, f = _static_log(seconds=LOG_SECONDS, rate_hz=200.0)
    _csv(path, t, w, f)


def _log_stuck(path):
    t, w, f = _static_log()
    w[300:500, 0] = w[299, 0]
    _csv(path, t, w, f)


def _log_saturated(path):
    t, w, f = _static_log()
    f[300:500, 2] = f[:, 2].max() + 1e-3             # clipped: the channel's extreme, held
    _csv(path, t, w, f)


def _log_nan(path):
    t, w, f = _static_log()
    f[700, 1] = np.nan
    _csv(path, t, w, f)


def _log_in_g(path):
    t, w, f = _static_log()
    _csv(path, t, w, f / 9.80665)                    # the header still says m/s²


def _log_in_dps(path):
    t, w, f = _static_log()
    _csv(path, t, np.degrees(w), f)                 # the header still says rad/s


def _log_short(path):
    t, w, f = _static_log(seconds=5.0)
    _csv(path, t, w, f)


def _log_bad_unit(path):
    t, w, f = _static_log()
    _csv(path, t, w, f, header=RATE_HEADER.replace("gyro_y_rps", "gyro_y_furlongs"))


def _log_bare(path):
    t, w, f = _static_log()
    _csv(path, t, w, f, header=RATE_HEADER.replace("_rps", ""))


def _log_good(path):
    _csv(path, *_static_log())


def _log_fast_slew(path):
    """A static log with one 1-s turn at 300 °/s about y (3° a sample at 100 Hz)."""
    t, w, f = _static_log()
    w[500:600, 1] += np.radians(300.0)
    _csv(path, t, w, f)


def _log_clipped_slew(path):
    """A static log with a turn about x whose rate is held at the gyro's range, 50 °/s, for 1 s."""
    t, w, f = _static_log()
    w[400:450, 0] += np.radians(np.linspace(0.0, 49.0, 50))
    w[450:550, 0] = np.radians(50.0)
    _csv(path, t, w, f)


def _calibration_file(path, edit):
    """A good log and, beside it, ``cal.yaml``: a calibration file of align calibrate, edited by ``edit``."""
    from insalign.physics.calibration import Calibration, to_yaml

    _log_good(path)
    doc = yaml.safe_load(to_yaml(Calibration(sigma={k: np.zeros(6 if k == "gyro_misalignment" else 3) for k in (
        "accel_scale", "accel_misalignment", "accel_bias", "accel_k2", "gyro_scale", "gyro_misalignment",
        "gyro_bias")})))
    edit(doc)
    path.with_name("cal.yaml").write_text(yaml.safe_dump(doc))


def _cal_full_accel_matrix(path):
    """Another IMU layout: six accelerometer misalignments (a full M_a, not the accelerometer triad's frame)."""
    _calibration_file(path, lambda d: d.update(accel_misalignment_arcsec=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))


def _cal_misalignment(path):
    """A calibration that found a gyro misalignment of 30″ (the scenario's IMU has none: −30″ is left)."""
    _calibration_file(path, lambda d: d["gyro_misalignment_arcsec"].update(xy=30.0))


def _cal_missing_term(path):
    _calibration_file(path, lambda d: d.pop("gyro_bias_dph"))


def _export_elsewhere(path):
    """An `align imu` export of GOOD recorded at latitude 10° (the scenario says −23.2°)."""
    from insalign.io.imu_export import simulate_recording, write_recording
    from insalign.scenario.config import scenario_from_dict
    from insalign.scenario.plan import make_plan

    plan = make_plan(scenario_from_dict(dict(GOOD), {"site.latitude_deg": 10.0}))
    write_recording(path.with_name("log.csv"), simulate_recording(plan, LOG_SECONDS))


def _h5_log_other(path):
    _h5_other(path.with_name("log.csv"))


# --- issue 26: aliasing outputs, hostile logs and HDF5 files ---

def _hard_link_to_scenario(path):
    """``{res}`` as a hard link of the case's scenario file (one inode, two names)."""
    path.unlink(missing_ok=True)
    os.link(next(path.parent.glob("*.yaml")), path)


def _export(path, edit=None):
    """An `align imu` export of GOOD (12 s) at ``{log}``, then ``edit(h5py.File)`` applied to it."""
    from insalign.io.imu_export import simulate_recording, write_recording
    from insalign.scenario.config import scenario_from_dict
    from insalign.scenario.plan import make_plan

    log = path.with_name("log.csv")                      # {log}: read by content, not by its name
    write_recording(log, simulate_recording(make_plan(scenario_from_dict(dict(GOOD))), LOG_SECONDS))
    if edit is not None:
        with h5py.File(log, "r+") as f:
            edit(f)


def _string_times(f):
    n = len(f["imu/time_s"])
    del f["imu/time_s"]
    f["imu/time_s"] = np.array([b"%d" % i for i in range(n)])


def _log_h5_string_time(path):
    _export(path, _string_times)


def _log_h5_no_truth_dataset(path):
    _export(path, lambda f: f["truth"].__delitem__("gyro_bias_rps"))


def _log_h5_no_truth_attribute(path):
    _export(path, lambda f: f["truth"].attrs.__delitem__("roll_deg"))


def _log_h5_results_format(path):
    _export(path, lambda f: f.attrs.__setitem__("format", "insalign-results"))


def _csv_bytes(t, w, f, header=RATE_HEADER) -> bytes:
    import io

    buf = io.BytesIO()
    np.savetxt(buf, np.column_stack([t, w, f]), delimiter=",", header=header, comments="", fmt="%.17g")
    return buf.getvalue()


def _log_sparse(path):
    """A 2 GB sparse file of NUL bytes (no disk used) beside the others (not snapshotted: 2 GB)."""
    with open(path.with_name("sparse.csv"), "wb") as fh:
        fh.truncate(2 << 30)


def _log_binary(path):
    path.with_name("log.csv").write_bytes(_csv_bytes(*_static_log())[:200] + b"\x00\x01\x02" * 100)


def _log_latin1_header(path):
    path.with_name("log.csv").write_bytes(_csv_bytes(*_static_log()).replace(b"time_s", b"time_s\xe9", 1))


def _log_latin1_comment_in_g(path):
    """A latin-1 comment line (ignored) above a log in g under an m/s² header: the comment is read."""
    t, w, f = _static_log()
    path.with_name("log.csv").write_bytes("# Operator: José\n".encode("latin-1") + _csv_bytes(t, w, f / 9.80665))


def _log_bom_in_dps(path):
    """A UTF-8 BOM before a log in deg/s under a rad/s header: the BOM is dropped, the header read."""
    t, w, f = _static_log()
    path.with_name("log.csv").write_bytes(b"\xef\xbb\xbf" + _csv_bytes(t, np.degrees(w), f))


def _log_gzip_in_g(path):
    import gzip

    t, w, f = _static_log()
    path.with_name("log.csv").write_bytes(gzip.compress(_csv_bytes(t, w, f / 9.80665), mtime=0))


def _log_time_in_ms(path):
    t, w, f = _static_log()
    _csv(path, t * 1000.0, w, f)                     # the header still says time_s


def _log_huge_value(path):
    t, w, f = _static_log()
    f[500, 1] = 1e308
    _csv(path, t, w, f)


def _log_header_only(path):
    path.with_name("log.csv").write_text(RATE_HEADER + "\n")


@functools.cache
def _covariance_results() -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "good.yaml"
        cfg.write_text(yaml.safe_dump(GOOD))
        r = run_align(["covariance", str(cfg), "-o", str(Path(tmp) / "c.h5")], Path(tmp))
        assert r.returncode == 0, r.stderr
        return (Path(tmp) / "c.h5").read_bytes()


def _covariance_file(path):
    path.write_bytes(_covariance_results())


# --- makers of the results-file rows (issue 37) ---

def _format_only(path):
    """An HDF5 file with the results format attribute and nothing else."""
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "insalign-results"
        f.attrs["format_version"] = 1


def _good_truncated(path):
    """The first half of a real results file (a copy cut short)."""
    data = _good_results()
    path.write_bytes(data[: len(data) // 2])


def _good_damaged(path):
    """A real results file with 50 bytes of a runs/error_post chunk flipped (its checksum fails)."""
    path.write_bytes(_good_results())
    with h5py.File(path, "r") as f:
        offset = f["runs/error_post"].id.get_chunk_info(0).byte_offset
    data = bytearray(path.read_bytes())
    data[offset + 10:offset + 60] = bytes(b ^ 0xFF for b in data[offset + 10:offset + 60])
    path.write_bytes(bytes(data))


def _good_with_hard_link(path):
    """A real results file and a hard link to it, ``{dir}/link.h5`` (one inode, two names)."""
    path.write_bytes(_good_results())
    (path.parent / "adir").mkdir(exist_ok=True)
    os.link(path, path.parent / "adir" / "link.h5")


def _good_with_figure(path):
    """A real results file and one of its figures already drawn in ``{dir}`` (GOOD's name is ``t``)."""
    path.write_bytes(_good_results())
    (path.parent / "adir").mkdir(exist_ok=True)
    (path.parent / "adir" / "t_velocity.png").write_bytes(b"an existing figure")


TURNS = [{"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "dwell_s": 2.0},
         {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 360.0, "dwell_s": 2.0}]


RUN = ["run", "{cfg}", "-o", "{out}", "--force"]
#: a scenario with the priors the filter stage of align calibrate needs
CAL_PRIORS = scenario(imu__accel_scale_factor_sigma_ppm=300.0,
                        imu__gyro_scale_factor_sigma_ppm=300.0,
                        imu__accel_misalignment_sigma_arcsec=60.0,
                        imu__gyro_misalignment_sigma_arcsec=60.0,
                        filter__estimate_scale_factors=True,
                        filter__estimate_misalignment=True)
PROCESS = ["process", "{log}", "--scenario", "{cfg}", "--out", "{out}", "--force"]

# argv placeholders: {cfg} scenario file, {out} an existing results file, {res} the bad results file,
# {dir} a directory, {fifo} a named pipe, {long} a file name of 300 characters, {log} the IMU log a maker wrote,
# {png} an existing figure
CASES = [Case(*c) for c in [
    (
        "yaml-syntax",
        "malformed YAML",
        "imu:\n  rate_hz: [1, 2\n",
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "YAML syntax error",
    ),
    ("empty", "empty scenario file", "", None, ["run", "{cfg}", "-o", "{out}", "--force"], "empty"),
    (
        "not-mapping",
        "top level is a list",
        "- a\n- b\n",
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "top level must be a mapping",
    ),
    (
        "unknown-key",
        "misspelt key",
        scenario(imu__gyro_drfit_dph=0.1),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "imu.gyro_drfit_dph: unknown key",
    ),
    (
        "wrong-type",
        "text where a number is expected",
        scenario(filter__velocity_sigma_mps="fast"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "filter.velocity_sigma_mps",
    ),
    (
        "vector-length",
        "two values for a 3-vector",
        scenario(imu__accel_bias_mg=[1, 2]),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "imu.accel_bias_mg",
    ),
    (
        "negative-noise",
        "negative noise σ",
        scenario(imu__gyro_noise_dph=-0.1),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "imu.gyro_noise_dph",
    ),
    (
        "rates",
        "IMU rate not 4 × output rate",
        scenario(imu__rate_hz=120),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "imu.rate_hz must be 4 × ins.output_rate_hz",
    ),
    (
        "latitude",
        "latitude too close to a pole",
        scenario(site__latitude_deg=89.5),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "site.latitude_deg",
    ),
    (
        "pitch",
        "pitch of 90°",
        scenario(attitude__pitch_deg=90.0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "attitude.pitch_deg",
    ),
    (
        "runs",
        "zero runs",
        scenario(monte_carlo__runs=0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "monte_carlo.runs",
    ),
    (
        "n-jobs",
        "n_jobs = 0",
        scenario(monte_carlo__n_jobs=0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "monte_carlo.n_jobs",
    ),
    (
        "filter-kind",
        "unknown filter kind",
        scenario(filter__kind="ukf"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "filter.kind",
    ),
    (
        "p0-zero",
        "zero σ in P(0)",
        scenario(filter__p0__velocity_mps=0.0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "p0.velocity_mps",
    ),
    (
        "given-no-psi",
        "alignment: given without ψ0",
        scenario(ins__alignment="given"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "initial_misalignment_deg is required",
    ),
    (
        "duration",
        "duration not a whole number of steps",
        scenario(duration_s=1.01),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "duration_s must be a whole number",
    ),
    (
        "record-every",
        "record_every = 0",
        scenario(output__record_every=0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "output.record_every",
    ),
    (
        "format-version",
        "scenario from a newer format",
        scenario(format_version=2),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "format_version",
    ),
    (
        "lkf-reset",
        "EKF reset options on an LKF",
        scenario(filter__reset="every_n", filter__reset_every_n=5),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "apply only to kind: ekf",
    ),
    (
        "profile-length",
        "duration_s that is not the motion profile's length",
        scenario(duration_s=100.0, motion__kind="positions", motion__positions=[
            {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 300.0},
            {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 150.0, "dwell_s": 300.0}]),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "differs from the motion profile's length",
    ),
    (
        "profile-first-estimate",
        "first-estimate Jacobians on a turning profile",
        scenario(filter__jacobian="first_estimate", duration_s=300.0, motion__kind="positions", motion__positions=[
            {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 300.0}]),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "first_estimate assumes one attitude",
    ),
    (
        "profile-scale-factor",
        "IMU scale factors on a turning profile without scale-factor states",
        scenario(duration_s=300.0, imu__accel_scale_factor_ppm=50.0, motion__kind="positions", motion__positions=[
            {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 300.0}]),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "need filter.estimate_scale_factors",
    ),
    (
        "lkf-reset-covariance",
        "a reset covariance for the LKF (which never resets)",
        scenario(filter__reset_covariance="jacobian"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "reset, reset_every_n, ekf_reset, velocity_reset and reset_covariance apply only to kind: ekf",
    ),
    (
        "instability-without-spec",
        "turn-on bias plus instability states without a bias instability in the IMU spec",
        scenario(filter__bias_model="turn_on_plus_instability", imu__gyro_bias_instability_dph=0.003,
                 imu__gyro_bias_correlation_s=300.0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "turn_on_plus_instability needs a bias instability on every axis: imu.accel_bias_instability_mg",
    ),
    (
        "reset-covariance-unknown",
        "an unknown reset covariance",
        scenario(filter__kind="ekf", filter__reset_covariance="joseph"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "filter.reset_covariance: Input should be 'none' or 'jacobian'",
    ),
    (
        "jacobian-unknown",
        "an unknown Jacobian choice",
        scenario(filter__jacobian="last"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "jacobian",
    ),
    (
        "mag-date",
        "date outside the geomagnetic model",
        scenario(magnetometer__enabled=True, site__date="2035-06-01"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "outside",
    ),
    (
        "missing-config",
        "scenario file does not exist",
        None,
        None,
        ["run", "{cfg}.nope", "-o", "{out}", "--force"],
        "no such file",
    ),
    (
        "config-dir",
        "scenario path is a directory",
        None,
        None,
        ["run", "{dir}", "-o", "{out}", "--force"],
        "is a directory",
    ),
    ("out-exists", "results file exists, no --force", scenario(), None, ["run", "{cfg}", "-o", "{out}"], "--force"),
    (
        "out-parent-file",
        "output directory is a file",
        scenario(),
        None,
        ["run", "{cfg}", "-o", "{out}/x.h5"],
        "is not a directory",
    ),
    (
        "bad-set",
        "--set without '='",
        scenario(),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force", "--set", "runs"],
        "expected KEY=VALUE",
    ),
    (
        "bad-backend",
        "unknown backend",
        scenario(),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force", "--backend", "mpi"],
        "--backend",
    ),
    ("summary-missing", "results file does not exist", None, None, ["summary", "{res}.nope"], "no such file"),
    (
        "summary-not-hdf5",
        "results file is not HDF5",
        None,
        lambda p: p.write_text("hello"),
        ["summary", "{res}"],
        "not an HDF5 file",
    ),
    (
        "summary-other-h5",
        "HDF5 file from another program",
        None,
        _h5_other,
        ["summary", "{res}"],
        "not an insalign results file",
    ),
    ("summary-truncated", "truncated results file", None, _truncated, ["summary", "{res}"], "{res}"),
    ("summary-newer", "results from a newer format", None, _h5_newer, ["summary", "{res}"], "newer"),
    (
        "plot-other-h5",
        "plot of a non-insalign file",
        None,
        _h5_other,
        ["plot", "{res}", "--out", "{dir}"],
        "not an insalign results file",
    ),
    # usage errors: the command line itself does not parse
    ("usage-no-command", "no command at all (the help goes to stdout)", None, None, [], "a command is required"),
    ("usage-missing-argument", "`align run` without a scenario", None, None, ["run"], "Missing argument"),
    ("usage-unknown-option", "unknown option", scenario(), None, [*RUN, "--frobnicate"], "No such option"),
    ("usage-unknown-command", "unknown command", None, None, ["frob"], "No such command 'frob'"),
    ("usage-not-a-number", "text for an integer option", scenario(), None, [*RUN, "--runs", "abc"], "'--runs'"),
    # options obey the rules of their scenario keys
    ("opt-batch-size", "--batch-size -1", scenario(), None, [*RUN, "--batch-size", "-1"],
     "--batch-size -1: monte_carlo.batch_size"),
    ("opt-n-jobs-zero", "--n-jobs 0", scenario(), None, [*RUN, "--n-jobs", "0"], "--n-jobs 0: monte_carlo.n_jobs"),
    ("opt-n-jobs-negative", "--n-jobs -5", scenario(), None, [*RUN, "--n-jobs", "-5"],
     "--n-jobs -5: monte_carlo.n_jobs"),
    ("opt-runs", "--runs 0", scenario(), None, [*RUN, "--runs", "0"], "--runs 0: monte_carlo.runs"),
    ("opt-dask-unreachable", "a Dask scheduler nobody listens on", scenario(), None,
     [*RUN, "--backend", "dask", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
    ("opt-set-rule", "--set breaking a key's rule", scenario(), None, [*RUN, "--set", "filter.kind=ukf"],
     "--set filter.kind=ukf: filter.kind"),
    # scenario files that would crash, hang or exhaust memory
    ("yaml-deep", "YAML nested 400 deep", scenario() + "x: " + "[" * 400 + "]" * 400 + "\n", None, RUN,
     "nested more than"),
    ("yaml-deeper", "YAML nested 100 000 deep", "x: " + "[" * 100_000 + "\n", None, RUN, "nested more than"),
    ("yaml-huge", "scenario file over 1 MiB", scenario() + "#" + "x" * (1 << 20) + "\n", None, RUN, "larger than"),
    ("config-fifo", "scenario is a FIFO (`align check`)", None, None, ["check", "{fifo}"], "is a FIFO"),
    ("config-device", "scenario is a device", None, None, ["check", "/dev/zero"], "is a character device"),
    ("not-finite", "`.nan` for a number", scenario(duration_s=float("nan")), None, RUN,
     "duration_s: Input should be a finite number"),
    ("date-number", "a bare number as date", scenario(site__date=2026), None, RUN, "expects a date YYYY-MM-DD"),
    ("seed-range", "seed ≥ 2⁶⁴", scenario(monte_carlo__seed=2**64), None, RUN, "monte_carlo.seed: must be ≤ 2**64 − 1"),
    # physics that cannot work: refused at validation with the reason
    ("r-tiny", "velocity σ of 1e-300 m/s (singular S)", scenario(filter__velocity_sigma_mps=1e-300), None, RUN,
     "velocity_sigma_mps"),
    ("r-huge", "velocity σ of 1e300 m/s (overflow)", scenario(filter__velocity_sigma_mps=1e300), None, RUN,
     "filter.velocity_sigma_mps: must be ≤ 1000 m/s"),
    ("p0-overflow", "P(0) σ of 1e300", scenario(filter__p0__accel_bias_mg=1e300), None, RUN, "σ² overflows"),
    ("mag-field-zero", "magnetometer field of zero", scenario(magnetometer__enabled=True,
                                                              magnetometer__field_ned_nT=0.0), None, RUN,
     "magnetometer.field_ned_nT: horizontal intensity H = 0 nT"),
    ("mag-field-vertical", "purely vertical magnetometer field",
     scenario(magnetometer__enabled=True, magnetometer__field_ned_nT=[0.0, 0.0, 50000.0]), None, RUN,
     "horizontal intensity H = 0 nT"),
    ("mag-blackout", "site at the south magnetic dip pole",
     scenario(magnetometer__enabled=True, site__latitude_deg=-64.0, site__longitude_deg=136.0), None, RUN,
     "blackout zone"),
    ("mag-heading-sigma", "magnetometer heading σ of 1e-300°",
     scenario(magnetometer__enabled=True, magnetometer__heading_sigma_deg=1e-300), None, RUN,
     "magnetometer.heading_sigma_deg"),
    # the magnetometer's real errors (model_errors: realistic)
    ("mag-errors-assignment", "hard iron with the assignment's white-noise model",
     scenario(magnetometer__enabled=True, magnetometer__hard_iron_sigma_nT=300.0), None, RUN,
     "magnetometer: model_errors: assignment is white noise only; hard_iron_sigma_nT needs model_errors: realistic"),
    ("mag-hard-iron-negative", "negative hard-iron σ",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__hard_iron_sigma_nT=-1.0), None, RUN,
     "magnetometer.hard_iron_sigma_nT: Input should be greater than or equal to 0"),
    ("mag-hard-iron-huge", "hard iron of 1e9 nT",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__hard_iron_nT=[1e9, 0.0, 0.0]), None, RUN,
     "magnetometer.hard_iron_nT: each axis must be within ±100000 nT"),
    ("mag-noise-nan", "magnetometer noise NaN nT",
     scenario(magnetometer__enabled=True, magnetometer__noise_nT=float("nan")), None, RUN,
     "magnetometer.noise_nT: Input should be a finite number"),
    ("mag-noise-tiny", "magnetometer noise 1e-300 nT",
     scenario(magnetometer__enabled=True, magnetometer__noise_nT=1e-300), None, RUN,
     "magnetometer.noise_nT: must be ≥ 0.001 nT"),
    ("mag-declination-huge", "declination σ of 45°",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__declination_sigma_deg=45.0), None, RUN,
     "magnetometer.declination_sigma_deg: must be within [0, 5]°"),
    ("mag-soft-iron-singular", "soft iron I + S singular",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__soft_iron_ppm=[[-1e6, 0, 0], [0, 0, 0], [0, 0, 0]]), None, RUN,
     "magnetometer.soft_iron_ppm: each element must be within ±500000 ppm"),
    ("mag-soft-iron-flat", "soft iron that maps the field onto a plane (det(I + S) = 0)",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__soft_iron_ppm=[[-5e5, 5e5, 0], [5e5, -5e5, 0], [0, 0, 0]]), None, RUN,
     "magnetometer.soft_iron_ppm: I + S is singular or reflecting"),
    ("mag-soft-iron-sigma-huge", "soft-iron σ of 1e7 ppm",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__soft_iron_sigma_ppm=1e7), None, RUN,
     "magnetometer.soft_iron_sigma_ppm: Input should be less than or equal to 500000"),
    ("mag-hard-iron-not-estimated", "hard iron simulated, estimate_hard_iron: false",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__hard_iron_sigma_nT=300.0, magnetometer__estimate_hard_iron=False), None, RUN,
     "estimate_hard_iron: false with hard or soft iron simulated"),
    ("mag-hard-iron-turning", "hard iron on a two-position turntable",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__hard_iron_sigma_nT=300.0, duration_s=None, motion__kind="positions",
              motion__positions=[{"yaw_deg": 0, "dwell_s": 1}, {"yaw_deg": 90, "dwell_s": 1}]),
     None, RUN, "magnetometer: hard or soft iron on a turning or moving body is not modelled"),
    ("mag-declination-user-field", "σ_D from the WMM with a given field",
     scenario(magnetometer__enabled=True, magnetometer__model_errors="realistic",
              magnetometer__field_ned_nT=[20000.0, 0.0, 40000.0]), None, RUN,
     "magnetometer.declination_sigma_deg: a given field_ned_nT has no model error"),
    ("heading-fix-sigma", "heading fix σ of 0°", scenario(heading_fix__enabled=True, heading_fix__sigma_deg=0.0),
     None, RUN, "heading_fix.sigma_deg: Input should be greater than or equal to 0.000001"),
    ("heading-fix-every", "heading fix every −1 s", scenario(heading_fix__enabled=True, heading_fix__every_s=-1.0),
     None, RUN, "heading_fix.every_s: Input should be greater than 0"),
    ("heading-fix-pitch", "heading fix up to pitch 90°", scenario(heading_fix__enabled=True,
                                                                  heading_fix__max_pitch_deg=90.0),
     None, RUN, "heading_fix.max_pitch_deg: Input should be less than 90"),
    ("mag-date-far", "year 9999 with the magnetometer on",
     scenario(magnetometer__enabled=True, site__date="9999-12-31"), None, RUN, "WMM2025 is valid 2025.0 to 2030.0"),
    ("mag-date-check", "date outside the model, `align check`",
     scenario(magnetometer__enabled=True, site__date="2035-06-01"), None, ["check", "{cfg}"], "site.date: date 2035"),
    # the IMU datasheet keys and `align imu`
    ("imu-two-noise-keys", "white noise given twice (per sample and as ARW)",
     scenario(imu__gyro_noise_dph=0.01, imu__gyro_arw_deg_rthr=0.1), None, RUN,
     "imu: gyro_noise_dph and gyro_arw_deg_rthr both set the white noise"),
    ("imu-gm-no-time", "bias instability without its correlation time", scenario(imu__accel_bias_instability_mg=0.05),
     None, RUN, "accel_bias_instability_mg and accel_bias_correlation_s go together"),
    ("imu-preset-unknown", "unknown IMU preset", scenario(imu__preset="military"), None, RUN,
     "imu.preset: Input should be 'consumer-mems', 'industrial-mems', 'tactical' or 'navigation'"),
    ("imu-gm-correlation-zero", "Gauss–Markov correlation time 0 s",
     scenario(imu__gyro_bias_instability_dph=0.1, imu__gyro_bias_correlation_s=0), None, RUN,
     "imu.gyro_bias_correlation_s: each value: Input should be greater than 0"),
    ("filter-gm-no-times", "bias_model: gauss_markov without correlation times",
     scenario(filter__bias_model="gauss_markov"), None, RUN, "filter.bias_model: gauss_markov needs"),
    ("filter-qd-unknown", "`qd: from_datasheet` (not a source)", scenario(filter__qd="from_datasheet"), None, RUN,
     "filter.qd: expects from_imu or a mapping of σ per state group"),
    ("p0-biases-zero", "P(0) biases from an IMU spec without any bias term",
     scenario(imu__gyro_drift_dph=0, imu__accel_bias_mg=0, filter__p0__biases="from_imu"), None, RUN,
     "p0-biases-zero.yaml: filter.p0.biases: from_imu: the IMU spec gives gyro axis x no bias term"),
    ("imu-duration-zero", "`align imu --duration-s 0`", scenario(), None,
     ["imu", "{cfg}", "--duration-s", "0", "--out", "{out}"], "--duration-s 0: expected 0 < T"),
    ("imu-duration-fraction", "`align imu` length not a whole number of samples", scenario(), None,
     ["imu", "{cfg}", "--duration-s", "1.005", "--out", "{out}"], "must be a whole number (≥ 2) of samples"),
    ("imu-allan-suffix", "`align imu --allan` with an unknown figure format", scenario(), None,
     ["imu", "{cfg}", "--duration-s", "1", "--out", "{out}", "--allan", "{dir}/a.gif"],
     "expected a .png, .pdf or .svg"),
    ("imu-out-exists", "`align imu` onto an existing file without --force", scenario(), _h5_other,
     ["imu", "{cfg}", "--duration-s", "1", "--out", "{res}"], "exists; pass --force"),
    # results paths that cannot be written
    ("out-proc", "output under /proc", scenario(), None, ["run", "{cfg}", "-o", "/proc/insalign-nope/r.h5"],
     "cannot create files in /proc"),
    ("out-long-name", "300-character file name", scenario(), None, ["run", "{cfg}", "-o", "{long}"],
     "the file system allows"),
    ("out-fifo", "output is a FIFO, with --force", scenario(), None, ["run", "{cfg}", "-o", "{fifo}", "--force"],
     "results go to a regular file"),
    ("out-no-space", "file estimated larger than the free disk space (10⁶ runs × 1 day, every step)",
     scenario(monte_carlo__runs=1_000_000, duration_s=86400.0, output__record_every=1), None, RUN,
     "the results file would take about"),
    # another run writes to the same target (its <target>.lock is held)
    ("out-in-use", "target being written by another run, with --force", scenario(), _in_use,
     ["run", "{cfg}", "-o", "{res}", "--force"], "{res}: in use by another run (pid"),
    ("out-in-use-resume", "--resume of a target another run is writing", scenario(), _in_use,
     ["run", "{cfg}", "-o", "{res}", "--resume", "--force"], "{res}: in use by another run (pid"),
    # results files that would crash or hang the readers
    ("summary-fifo", "results file is a FIFO", None, None, ["summary", "{fifo}"], "is a FIFO"),
    ("summary-dir", "results path is a directory", None, None, ["summary", "{dir}"], "is a directory"),
    ("summary-nan", "NaN in a run not marked as failed", None, _with_nan, ["summary", "{res}"],
     "not marked as failed"),
    ("plot-fifo", "plot of a FIFO", None, None, ["plot", "{fifo}", "--out", "{dir}"], "is a FIFO"),
    # `align export`: tables and netCDF of a results file
    ("export-missing", "`align export` of a file that does not exist", None, None,
     ["export", "{dir}/nope.h5", "--to", "csv"], "{dir}/nope.h5: no such file"),
    ("export-not-results", "`align export` of an HDF5 file that is not a results file", None, _h5_other,
     ["export", "{res}", "--to", "csv", "-o", "{dir}/t.csv"], "not an insalign results file"),
    ("export-imu-log", "`align export` of an `align imu` log", None, _imu_log,
     ["export", "{res}", "--to", "netcdf", "-o", "{dir}/t.nc"], "an IMU log of align imu, not a results file"),
    ("export-to", "`align export --to xlsx`", None, _good, ["export", "{res}", "--to", "xlsx"],
     "--to xlsx: expected one of parquet, csv, netcdf"),
    ("export-what", "`align export --what` of a table that does not exist", None, _good,
     ["export", "{res}", "--to", "csv", "--what", "everything"], "--what everything: expected one of history"),
    ("export-out-exists", "`align export` onto an existing file without --force", None, _good,
     ["export", "{res}", "--to", "csv", "-o", "{out}"], "{out}: exists; pass --force"),
    ("export-out-proc", "`align export` under /proc", None, _good,
     ["export", "{res}", "--to", "parquet", "-o", "/proc/insalign-nope/t.parquet"], "cannot create files in /proc"),
    ("export-onto-input", "`align export` onto its own results file, with --force", None, _good,
     ["export", "{res}", "--to", "netcdf", "-o", "{res}", "--force"], "is the results file itself"),
    # the assignment report
    ("report-empty", "report of a directory without results", None, None, ["report", "{dir}"], "no results files"),
    ("report-configs-file", "report --configs names a file", None, None,
     ["report", "{dir}", "--configs", "{out}"], "--configs is not a directory"),
    ("report-configs-empty", "report --configs of a folder without scenario files", None, None,
     ["report", "{dir}", "--configs", "{dir}"], "no scenario files"),
    # `align process`: recorded logs that cannot be aligned as they are
    ("process-time-backwards", "log time stamps not increasing", scenario(), _log_backwards, PROCESS,
     "{log}: time stamps not increasing: sample 601"),
    ("process-gap", "50 samples missing from a log", scenario(), _log_gap, PROCESS,
     "{log}: gap in the time stamps: 0.51 s from t = 5 s (≈ 50 samples missing"),
    ("process-rate", "log at 200 Hz, scenario at 100 Hz", scenario(), _log_200hz, PROCESS,
     "sampled at 200 Hz, the scenario's imu.rate_hz is 100 Hz (4 × ins.output_rate_hz = 25 Hz): sum each 2 "
     "consecutive increments"),
    ("process-stuck", "a gyro channel stuck for 2 s", scenario(), _log_stuck, PROCESS,
     "{log}: gyro x stuck: the same value"),
    ("process-saturated", "an accelerometer channel clipped for 2 s", scenario(), _log_saturated, PROCESS,
     "{log}: accelerometer z saturated: the same value"),
    ("process-nan", "a NaN in a log", scenario(), _log_nan, PROCESS,
     "{log}: sample 700: accel y is nan: every value must be a finite number"),
    ("process-accel-in-g", "specific force in g under a m/s² header", scenario(), _log_in_g, PROCESS,
     "the accelerometer looks to be in g: declare it (a header column accel_x_g"),
    ("process-gyro-in-dps", "rates in deg/s under a rad/s header", scenario(), _log_in_dps, PROCESS,
     "the gyro looks to be in deg/s: declare it (a header column gyro_x_dps"),
    ("process-short", "a log shorter than the TRIAD window", scenario(), _log_short, PROCESS,
     "{log}: 5 s of data; the TRIAD window alone takes 10 s"),
    ("process-column-unit", "a CSV column with an unknown unit", scenario(), _log_bad_unit, PROCESS,
     "header: column gyro_y_furlongs: unit 'furlongs' is not one of rps, dps, dph"),
    ("process-column-no-unit", "bare CSV column names without --gyro-unit", scenario(), _log_bare, PROCESS,
     "header: column gyro_x has no unit (name it gyro_x_<unit> or pass --gyro-unit)"),
    ("process-unit-option", "`--gyro-unit furlong`", scenario(), _log_good, PROCESS + ["--gyro-unit", "furlong"],
     "--gyro-unit furlong: unknown unit"),
    ("process-site", "an `align imu` export from another site", scenario(), _export_elsewhere, PROCESS,
     "site.latitude_deg: the log was recorded at 10, the scenario says -23.2 (--set site.latitude_deg=10)"),
    ("process-magnetometer", "`align process` with the magnetometer on", scenario(magnetometer__enabled=True),
     _log_good, PROCESS, "magnetometer.enabled: align process reads no magnetometer samples"),
    ("process-heading-fix", "`align process` with the heading fix on", scenario(heading_fix__enabled=True),
     _log_good, PROCESS, "heading_fix.enabled: align process reads no heading_fix samples"),
    ("process-motion", "`align process` with a turntable motion profile",
     scenario(duration_s=2.0, motion__kind="positions",
              motion__positions=[{"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 2.0}]),
     _log_good, PROCESS, "motion.kind: positions simulates a turntable; align process takes a static log"),
    ("process-not-a-log", "an HDF5 file that is not an `align imu` log", scenario(), _h5_log_other, PROCESS,
     "{log}: not an insalign IMU log (no format='insalign-imu' attribute"),
    # issue 26: an output that is an input or another output, with --force
    ("alias-run-scenario", "`align run` whose --out is its own scenario file", scenario(), None,
     ["run", "{cfg}", "--out", "{cfg}", "--force"], "{cfg}: the results file is also the scenario (the same file)"),
    ("alias-run-hard-link", "--out a hard link of the scenario file (another name, one inode)", scenario(),
     _hard_link_to_scenario, ["run", "{cfg}", "--out", "{res}", "--force"],
     "{res}: the results file is also the scenario (the same file); nothing was written"),
    ("alias-run-base", "--out the scenario's `base:` file", "base: results.h5\nname: t\n",
     lambda p: p.write_text(yaml.safe_dump(GOOD)), ["run", "{cfg}", "--out", "{res}", "--force"],
     "{res}: the results file is also the scenario's base file (the same file)"),
    ("alias-process-log", "`align process` whose --out is the log itself", scenario(), _log_good,
     ["process", "{log}", "--scenario", "{cfg}", "--out", "{log}", "--force"],
     "{log}: the results file is also the IMU log (the same file)"),
    ("alias-covariance-scenario", "`align covariance` whose --out is its scenario", scenario(), None,
     ["covariance", "{cfg}", "--out", "{cfg}", "--force"], "a covariance file is also the scenario"),
    ("alias-imu-csv", "`align imu --out x.csv --csv`: HDF5 and CSV into one path", scenario(), _log_good,
     ["imu", "{cfg}", "--duration-s", "1", "--out", "{log}", "--csv", "--force"],
     "{log}: the --csv file is also --out (the same file)"),
    ("alias-imu-allan", "`align imu --out same.png --allan same.png`", scenario(), None,
     ["imu", "{cfg}", "--duration-s", "1", "--out", "{png}", "--allan", "{png}", "--force"],
     "{png}: --allan is also --out (the same file)"),
    ("imu-outputs-checked-first", "`align imu --force` with a figure path under /proc: the HDF5 is not replaced",
     scenario(), None, ["imu", "{cfg}", "--duration-s", "1", "--out", "{out}", "--force", "--allan",
                        "/proc/insalign-nope/a.png"], "cannot create files in /proc"),
    ("imu-allan-short", "`align imu --duration-s 0.02 --allan`: too few samples for an Allan deviation", scenario(),
     None, ["imu", "{cfg}", "--duration-s", "0.02", "--out", "{out}", "--force", "--allan", "{png}"],
     "an Allan deviation needs at least 100 samples (--duration-s 1 at 100 Hz); --duration-s 0.02 gives 2"),
    # issue 26: motion profiles and datasheet keys
    ("motion-slew-zero", "`motion.slew_rate_dps: 0`",
     scenario(duration_s=4.0, motion__kind="positions", motion__slew_rate_dps=0,
              motion__positions=[TURNS[0], {**TURNS[1], "yaw_deg": 90.0}]),
     None, RUN, "motion.slew_rate_dps: Input should be greater than or equal to 0.01"),
    ("motion-full-turn", "a 360° yaw step between two positions (a slew is the shortest rotation)",
     scenario(duration_s=None, motion__kind="positions", motion__positions=TURNS), None, RUN,
     "motion.positions.1.yaw_deg: 360 is 360° from the previous position's 0; a slew takes the shortest rotation"),
    ("imu-arw-huge", "an ARW of 1e6 deg/√h", scenario(imu__gyro_arw_deg_rthr=1e6), None, RUN,
     "imu.gyro_arw_deg_rthr: each value ≤ 10 deg/√h"),
    ("imu-instability-huge", "a bias instability of 1e9 mg", scenario(imu__accel_bias_instability_mg=1e9,
                                                                     imu__accel_bias_correlation_s=100.0),
     None, RUN, "imu.accel_bias_instability_mg: each value ≤ 100 mg"),
    # issue 26: logs that would hang, exhaust memory, echo raw bytes or mislead
    ("process-sparse-2g", "a 2 GB sparse file of NUL bytes (refused from its first line)", scenario(), _log_sparse,
     ["process", "{dir}/../sparse.csv", "--scenario", "{cfg}", "--out", "{out}", "--force"],
     "sparse.csv: line 1, byte 1: a NUL byte: binary data, neither HDF5 nor a text CSV"),
    ("process-binary", "binary bytes after a CSV header", scenario(), _log_binary, PROCESS,
     "a NUL byte: binary data"),
    ("process-latin1-header", "a latin-1 byte in the header", scenario(), _log_latin1_header, PROCESS,
     "{log}: line 1, byte 7: 0xe9 is not UTF-8"),
    ("process-latin1-comment", "a latin-1 comment (ignored) above a log in g: the log is read", scenario(),
     _log_latin1_comment_in_g, PROCESS, "the accelerometer looks to be in g"),
    ("process-bom", "a UTF-8 BOM before a log in deg/s: the header is read", scenario(), _log_bom_in_dps, PROCESS,
     "the gyro looks to be in deg/s"),
    ("process-gzip", "a gzip'd CSV log in g: read through gzip", scenario(), _log_gzip_in_g, PROCESS,
     "the accelerometer looks to be in g"),
    ("process-time-ms", "times in ms under a time_s header", scenario(), _log_time_in_ms, PROCESS,
     "the time column looks to be in ms, not s (the log is then at 100 Hz): name it time_ms"),
    ("process-huge-value", "1e308 in an accelerometer column", scenario(), _log_huge_value, PROCESS,
     "{log}: sample 500: accel_y_mps2 is 1e+308 in SI: beyond any IMU"),
    ("process-header-only", "a CSV with a header and no data", scenario(), _log_header_only, PROCESS,
     "{log}: no data below the header"),
    ("process-h5-string-time", "an `align imu` file whose imu/time_s holds strings", scenario(),
     _log_h5_string_time, PROCESS, "{log}: imu/time_s: values of type |S"),
    ("process-h5-no-truth-dataset", "an `align imu` file without truth/gyro_bias_rps", scenario(),
     _log_h5_no_truth_dataset, PROCESS, "{log}: truth/gyro_bias_rps: missing"),
    ("process-h5-no-truth-attribute", "an `align imu` file without the truth's roll_deg", scenario(),
     _log_h5_no_truth_attribute, PROCESS, "{log}: truth: attribute roll_deg missing"),
    ("process-h5-results", "a results file given as the IMU log", scenario(), _log_h5_results_format, PROCESS,
     "not an insalign IMU log (format='insalign-results', expected 'insalign-imu'"),
    # issue 26: a report of a folder without Monte Carlo results says why for each file
    ("report-covariance-only", "`align report` of a folder of covariance results", None, _covariance_file,
     ["report", "{dir}/..", "-q"], "results.h5: a covariance results file, not a Monte Carlo run"),
    # align design: the search's options (each refused before anything is computed, but --strict)
    ("design-no-target", "`align design` without a target", scenario(), None,
     ["design", "--scenario", "{cfg}"], "--target: at least one target is needed"),
    ("design-target-name", "an unknown target name", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "speed_mps=1"],
     "--target speed_mps=1: unknown target 'speed_mps' (one of heading_deg"),
    ("design-target-value", "a target σ that is not a positive number", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=-1"],
     "--target heading_deg=-1: expects a finite σ > 0"),
    ("design-strict", "`--strict` with a target no case meets", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=1e-6", "--max-time-s", "2", "--strict", "-q"],
     "--strict: heading_deg=1e-06: met by no case within 2 s (1 case)"),
    ("design-empty-space", "an empty list of procedures", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=0.1", "--procedure", ","],
     "--procedure ',': empty value in the list"),
    ("design-procedure", "an unknown procedure", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=0.1", "--procedure", "carousel"],
     "--procedure carousel: unknown procedure (one of static, two-position, magnetometer)"),
    ("design-latitude", "a latitude beyond the model's ±85°", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=0.1", "--latitude-deg", "0,89"],
     "--latitude-deg 89: site.latitude_deg: Input should be less than or equal to 85"),
    ("design-imu-preset", "an unknown IMU preset", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=0.1", "--imu", "preset:military"],
     "--imu preset:military: unknown preset 'military' (one of consumer-mems"),
    ("design-imu-file", "an IMU file with a bad key", scenario(imu__gyro_noise_furlongs=1.0), None,
     ["design", "--target", "heading_deg=0.1", "--imu", "{cfg}"],
     "--imu {cfg}: imu.gyro_noise_furlongs: unknown key"),
    ("design-switch", "two-position switch after the budget", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=0.1", "--procedure", "two-position",
      "--max-time-s", "30", "--switch-s", "60"], "--switch-s 60: the first position must end inside the budget"),
    ("design-plot-suffix", "`--plot` to a file that is not an image", scenario(), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=0.1", "--plot", "{out}"],
     "--plot {out}: expected a .png, .pdf or .svg file name"),
    # a run that finishes without a usable run: exit 3, nothing replaced
    ("no-usable-run", "every run fails numerically (P(0) σ 1e100 mg)", scenario(filter__p0__accel_bias_mg=1e100),
     None, RUN, "no usable run: all 2 runs failed numerically (first: run 0", 3),
    # --- results-file readers, exports and figure writers (issue 37) ---
    ("export-format-only", "`align export` of a file with the results format attribute and no content", None,
     _format_only, ["export", "{res}", "--to", "csv", "-o", "{dir}/t.csv"],
     "{res}: incomplete results file: no state_names attribute"),
    ("netcdf-format-only", "`align export --to netcdf` of a file with the format attribute and no content", None,
     _format_only, ["export", "{res}", "--to", "netcdf", "-o", "{dir}/t.nc"],
     "{res}: incomplete results file: no state_names attribute"),
    ("plot-format-only", "`align plot` of a file with the format attribute and no content", None, _format_only,
     ["plot", "{res}", "--out", "{dir}"], "{res}: incomplete results file: no state_names attribute"),
    ("summary-format-only", "`align summary` of a file with the format attribute and no content", None,
     _format_only, ["summary", "{res}"], "{res}: incomplete results file: no state_names attribute"),
    ("export-truncated", "`align export` of a results file cut in half", None, _good_truncated,
     ["export", "{res}", "--to", "csv", "-o", "{dir}/t.csv"], "{res}: truncated HDF5 file"),
    ("export-damaged", "`align export` of a results file whose run chunk fails its checksum", None, _good_damaged,
     ["export", "{res}", "--to", "csv", "-o", "{dir}/t.csv"],
     "{res}: cannot read runs/error_post (file truncated or corrupt"),
    ("netcdf-damaged", "`align export --to netcdf` of a results file whose run chunk fails its checksum", None,
     _good_damaged, ["export", "{res}", "--to", "netcdf", "-o", "{dir}/t.nc"],
     "{res}: cannot read runs/error_post (file truncated or corrupt"),
    ("export-directory", "`align export` of a directory", None, None, ["export", "{dir}", "--to", "csv"],
     "{dir}: is a directory, expected a results file"),
    ("export-hard-link", "`align export --force` onto a hard link of its own results file", None,
     _good_with_hard_link, ["export", "{res}", "--to", "csv", "-o", "{dir}/link.h5", "--force"],
     "{dir}/link.h5: is the results file itself (a hard link to it)"),
    ("export-suffix", "`align export --to csv -o x.parquet` (the suffix contradicts --to)", None, _good,
     ["export", "{res}", "--to", "csv", "-o", "{dir}/t.parquet"],
     "--out {dir}/t.parquet: --to csv writes CSV, expected a file name ending in .csv"),
    ("export-suffix-netcdf", "`align export --to netcdf -o x.csv`", None, _good,
     ["export", "{res}", "--to", "netcdf", "-o", "{dir}/t.csv", "--force"],
     "--out {dir}/t.csv: --to netcdf writes netCDF-4, expected a file name ending in .nc or .nc4"),
    ("plot-exists", "`align plot` onto an existing figure without --force", None, _good_with_figure,
     ["plot", "{res}", "--out", "{dir}", "--format", "png"], "{dir}/t_velocity.png: exists; pass --force"),
    # --- end of results-file rows ---
    # --- characterise (issue 36) ---
    ("characterise-short", "`align characterise` of a log of 90 samples", None,
     lambda path: _csv(path, *_static_log(seconds=0.9)), ["characterise", "{log}", "--out", "{dir}/c.h5"],
     "{log}: 90 samples: an Allan deviation needs at least 100"),
    ("characterise-moving", "`align characterise` of a log that turns at 0.5 rad/s for 1 s", None,
     lambda path: _csv(path, *(lambda t, w, f: (t, w + np.where(((t > 6) & (t <= 7))[:, None], [0, 0, 0.5], 0.0), f))(
         *_static_log())), ["characterise", "{log}", "--out", "{dir}/c.h5"],
     "{log}: not at rest from t ≈ 6 s: the mean rate changed by"),
    ("characterise-gap", "`align characterise` of a log with 50 samples missing", None, _log_gap,
     ["characterise", "{log}", "--out", "{dir}/c.h5"],
     "{log}: gap in the time stamps: 0.51 s from t = 5 s (≈ 50 samples missing at 100 Hz); an Allan deviation"),
    ("characterise-out-is-log", "`align characterise` whose --out is the log itself", None, _log_good,
     ["characterise", "{log}", "--out", "{log}", "--force"], "{log}: --out is also the IMU log (the same file)"),
    # --- end of characterise rows ---
    # --- numerical edges, interrupts, messages (issue 37) ---
    ("p0-scale-factor-zero", "P(0) σ 0 for scale factors that are states (singular P(0))",
     yaml.safe_dump(yaml.safe_load(scenario(filter__estimate_scale_factors=True,
                                            imu__accel_scale_factor_sigma_ppm=100.0,
                                            imu__gyro_scale_factor_sigma_ppm=100.0,
                                            filter__p0__accel_scale_factor_ppm=0.0))),
     None, RUN, "p0.accel_scale_factor_ppm: every σ must be > 0"),
    ("gm-tau-below-sample", "Gauss–Markov correlation time far below one sample (1e-9 s)",
     scenario(imu__gyro_bias_instability_dph=0.01, imu__gyro_bias_correlation_s=1e-9), None, RUN,
     "gyro_bias_correlation_s: 1e-09 s is shorter than one sample"),
    ("gm-tau-huge", "Gauss–Markov correlation time beyond 30 days",
     scenario(imu__accel_bias_instability_mg=0.01, imu__accel_bias_correlation_s=1e9), None, RUN,
     "(30 days): a bias correlated for longer is a constant"),
    ("sway-linear-period-huge", "sway linear period 1e6 s (no upper bound before)",
     scenario(motion__sway__linear_amplitude_m=[0.5, 0.5, 0.1], motion__sway__linear_period_s=1e6), None, RUN,
     "linear_period_s.0: 1e+06 s is longer than 3600 s"),
    ("sway-damping-overdamped", "sway centre damping ratio 1.5 (the oscillator's step is the underdamped one)",
     scenario(motion__sway__linear_amplitude_m=[0.5, 0.5, 0.1], motion__sway__linear_damping_ratio=1.5), None, RUN,
     "linear_damping_ratio: 1.5 is no narrow-band sea motion (at most 0.9"),
    ("pitch-plus-sway-past-90", "pitch 80° with a 30° pitch sway reaches 90°",
     scenario(attitude__pitch_deg=80.0, motion__sway__pitch_amplitude_deg=30.0), None, RUN,
     "reaches 90°, where the 3-2-1 angles are singular"),
    ("rocking-angle-huge", "10 °/s of rocking at 0.01 Hz (≈ 500° RMS)",
     scenario(motion__disturbance__angular_rate_dps=10.0, motion__disturbance__bandwidth_hz=0.01), None, RUN,
     "rocks the vehicle by 503° RMS per axis"),
    ("rocking-bandwidth-tiny", "rocking bandwidth 1e-300 Hz",
     scenario(motion__disturbance__angular_rate_dps=0.0, motion__disturbance__bandwidth_hz=1e-300), None, RUN,
     "bandwidth_hz: 1e-300 Hz is below"),
    ("coarse-window-too-short", "inertial-frame window 0.01 s (NaN before)",
     scenario(ins__alignment="inertial_frame", ins__coarse_window_s=0.01), None, RUN,
     "coarse_window_s: 0.01 s is shorter than the 7 s"),
    ("coarse-window-short-for-sway", "inertial-frame window of 60 s on the shipped sway (ψ_D 60× its σ before)",
     scenario(ins__alignment="inertial_frame", ins__coarse_window_s=60.0, site__latitude_deg=34.0,
              motion__sway=dict(roll_amplitude_deg=5.0, roll_period_s=15.0, pitch_amplitude_deg=3.0,
                                pitch_period_s=12.0, yaw_amplitude_deg=2.0, yaw_period_s=30.0,
                                linear_amplitude_m=[1.0, 1.0, 0.5], linear_period_s=[8.0, 9.0, 10.0]),
              motion__lever_arm_m=[1.0, 0.5, -2.0]), None, ["check", "{cfg}"],
     "ins.coarse_window_s: 60 s is too short for the base's motion"),
    ("coarse-window-short-for-rocking", "inertial-frame window of 30 s on the shipped rocking, at `align run`",
     scenario(ins__alignment="inertial_frame", ins__coarse_window_s=30.0, site__latitude_deg=34.0,
              motion__disturbance=dict(angular_rate_dps=0.05, bandwidth_hz=0.5), motion__lever_arm_m=[0.3, 0.0, -1.2]),
     None, RUN, "the shortest window this motion allows is"),
    ("triad-window-below-a-sample", "TRIAD window of 5e-324 s (zero samples)",
     scenario(ins__triad_window_s=5e-324), None, RUN, "ins.triad_window_s: 4.94066e-324 s is less than one sample"),
    ("slew-rate-tiny", "a turntable slew at 5e-324 °/s (divided by zero)",
     scenario(motion__slew_rate_dps=5e-324), None, RUN, "motion.slew_rate_dps: Input should be greater than or "
                                                        "equal to 0.01"),
    ("check-key-unknown", "align check --key naming no key", scenario(), None,
     ["check", "{cfg}", "--key", "motion.nope"], "--key motion.nope: motion has no key 'nope'"),
    ("log-short-for-inertial-window", "a 12 s log with the inertial-frame window of 120 s (named its own key)",
     scenario(ins__alignment="inertial_frame", ins__coarse_window_s=120.0), _log_gap_free, PROCESS,
     "the inertial-frame coarse-alignment window alone takes 120 s (ins.coarse_window_s)"),
    ("log-ragged-row", "one CSV row with a value too many: samples counted from 0, the file's line, no numpy advice",
     scenario(), _log_ragged, PROCESS, "sample 59 (line 61 of the file) has 8 comma-separated values, the header "
                                      "names 7 columns"),
    ("log-late-sample", "one interval 15 % long: a late sample, not a gap", scenario(), _log_late, PROCESS,
     "irregular time stamps"),
    # --- end of numerical-edge rows ---
    # --- calibrate, precompile, design on a moving base (issues 34, 35, 38) ---
    ("calibrate-one-pose", "`align calibrate` of a log that never moves (one pose)", None, _log_good,
     ["calibrate", "{log}", "--calibration-out", "{dir}/cal.yaml"],
     "{log}: 1 static pose(s) of at least 1 s found: a calibration needs 20–40 poses"),
    ("calibrate-out-is-log", "`align calibrate` whose calibration output is the log itself", None, _log_good,
     ["calibrate", "{log}", "--calibration-out", "{log}", "--force"],
     "{log}: --calibration-out is also the IMU log (the same file)"),
    ("process-calibration-not-one", "`align process --calibration` given a CSV log instead of a calibration file",
     scenario(), _log_good, ["process", "{log}", "--scenario", "{cfg}", "-o", "{out}", "--force",
                             "--calibration", "{log}"],
     "expected a mapping of calibration terms (an align calibrate output)"),
    ("precompile-jobs-zero", "`align precompile -j 0`", None, None, ["precompile", "-j", "0"],
     "Invalid value for '--jobs' / '-j': Input should be greater than or equal to 1"),
    ("centre-model-unknown", "`motion.centre_model` not one of its names",
     scenario(motion__centre_model="states"), None, ["check", "{cfg}"],
     "motion.centre_model: Input should be 'oscillator' or 'white_peak'"),
    ("design-moving-base", "`align design` of a scenario with a lever arm (the procedures are still-base ones)",
     scenario(motion__lever_arm_m=[0.0, 0.0, 2.0]), None,
     ["design", "--scenario", "{cfg}", "--target", "heading_deg=0.1"],
     "motion.lever_arm_m: align design evaluates procedures on a still base and would drop the base motion"),
    # --- the filter stage of align calibrate (issue 35) ---
    ("calibrate-filter-no-priors", "`align calibrate --filter` with a scenario that gives no σ of the calibration "
     "terms (P(0) of the filter stage)", scenario(), _log_good,
     ["calibrate", "{log}", "--scenario", "{cfg}", "--filter", "--calibration-out", "{dir}/cal.yaml"],
     "imu.accel_misalignment_sigma_arcsec: the filter stage of align calibrate takes its prior"),
    ("calibrate-slew-too-fast", "`align calibrate --filter` of a log turning 300 °/s at 100 Hz (3° a sample)",
     CAL_PRIORS, _log_fast_slew,
     ["calibrate", "{log}", "--scenario", "{cfg}", "--filter", "--calibration-out", "{dir}/cal.yaml"],
     "rotations too fast for the sample rate"),
    ("calibrate-slew-saturated", "`align calibrate --filter` of a log whose gyro is clipped at its range in a slew",
     CAL_PRIORS, _log_clipped_slew,
     ["calibrate", "{log}", "--scenario", "{cfg}", "--filter", "--calibration-out", "{dir}/cal.yaml"],
     "gyro x saturated: 100 consecutive samples at +50 °/s"),
    ("calibrate-filter-other-site", "`align calibrate --filter` of an export recorded at latitude 10°, the "
     "scenario's −23.2° (another Earth rate and g)", CAL_PRIORS, _export_elsewhere,
     ["calibrate", "{log}", "--scenario", "{cfg}", "--filter", "--calibration-out", "{dir}/cal.yaml"],
     "site.latitude_deg: the log was recorded at 10, the scenario says -23.2"),
    ("calibrate-filter-other-rate", "`align calibrate --filter` of a 100 Hz log with a 200 Hz scenario",
     scenario(imu__rate_hz=200.0, ins__output_rate_hz=50.0, imu__accel_scale_factor_sigma_ppm=300.0,
              imu__gyro_scale_factor_sigma_ppm=300.0, imu__accel_misalignment_sigma_arcsec=60.0,
              imu__gyro_misalignment_sigma_arcsec=60.0, filter__estimate_scale_factors=True,
              filter__estimate_misalignment=True), _log_good,
     ["calibrate", "{log}", "--scenario", "{cfg}", "--filter", "--calibration-out", "{dir}/cal.yaml"],
     "sampled at 100 Hz, the scenario's imu.rate_hz is 200 Hz"),
    ("calibrate-out-is-calibration-out", "`align calibrate --filter` whose results file is its calibration file",
     CAL_PRIORS, _log_good, ["calibrate", "{log}", "--scenario", "{cfg}", "--filter", "-o", "{dir}/c.yaml",
                             "--calibration-out", "{dir}/c.yaml"],
     "--out is also --calibration-out (the same file)"),
    ("calibrate-out-without-filter", "`align calibrate --out` without the filter stage (the results file is its)",
     None, _log_good, ["calibrate", "{log}", "-o", "{dir}/r.h5"], "add --filter"),
    ("calibration-other-layout", "`align process --calibration` of a file for another IMU layout (six "
     "accelerometer misalignments: a full M_a)", scenario(), _cal_full_accel_matrix, PROCESS + [
         "--calibration", "{dir}/../cal.yaml"], "accel_misalignment_arcsec: 6 values, expected a list of 3 numbers"),
    ("calibration-missing-term", "`align process --calibration` of a file without the gyro bias", scenario(),
     _cal_missing_term, PROCESS + ["--calibration", "{dir}/../cal.yaml"], "gyro_bias_dph: missing"),
    ("calibration-is-its-output", "`align process` whose results file is its calibration file", scenario(),
     _cal_missing_term, ["process", "{log}", "--scenario", "{cfg}", "--out", "{dir}/../cal.yaml", "--force",
                         "--calibration", "{dir}/../cal.yaml"],
     "the results file is also the calibration file (the same file)"),
    # --- end of calibrate rows ---
    # --- axis misalignment and k₂ (issue 35) ---
    ("misalignment-gyro-length", "five gyro misalignments (the gyro triad has six: xy xz yx yz zx zy)",
     scenario(imu__gyro_misalignment_arcsec=[1.0, 2.0, 3.0, 4.0, 5.0]), None, RUN,
     "imu.gyro_misalignment_arcsec: expects one number or a list of 6 numbers [xy, xz, yx, yz, zx, zy]"),
    ("misalignment-accel-length", "six accelerometer misalignments (M_a is lower-triangular: yx zx zy)",
     scenario(imu__accel_misalignment_arcsec=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), None, RUN,
     "imu.accel_misalignment_arcsec: expects one number or a list of 3 numbers [yx, zx, zy]"),
    ("misalignment-nan", "a NaN gyro misalignment σ",
     scenario(imu__gyro_misalignment_sigma_arcsec=[60.0, float("nan"), 60.0, 60.0, 60.0, 60.0]), None, RUN,
     "imu.gyro_misalignment_sigma_arcsec: each value: Input should be a finite number"),
    ("misalignment-huge", "a misalignment of 1e6″ (≈ 5 rad)",
     scenario(imu__accel_misalignment_arcsec=[1e6, 0.0, 0.0]), None, RUN,
     "imu.accel_misalignment_arcsec: each |value| ≤ 20000 arcsec"),
    ("k2-huge", "a k₂ of 1e5 µg/g²", scenario(imu__accel_k2_ug_per_g2=1e5), None, RUN,
     "imu.accel_k2_ug_per_g2: each |value| ≤ 10000 µg/g²"),
    ("misalignment-states-without-scale", "misalignment states without the scale-factor states",
     scenario(filter__estimate_misalignment=True), None, RUN,
     "filter: estimate_misalignment needs estimate_scale_factors: true"),
    ("k2-states-zero-prior", "k₂ states with no imu k₂ and no filter.p0 σ (singular P(0))",
     scenario(filter__estimate_scale_factors=True, filter__estimate_k2=True), None, RUN,
     "filter.p0.accel_k2_ug_per_g2 is not given and imu.accel_k2_ug_per_g2 and its σ leave a component at 0"),
    ("misalignment-on-profile-without-states", "IMU misalignments on a turning profile without misalignment states",
     scenario(duration_s=300.0, imu__gyro_misalignment_arcsec=30.0, motion__kind="positions", motion__positions=[
         {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 300.0}]), None, RUN,
     "need filter.estimate_misalignment: true"),
    ("misalignment-on-moving-base", "IMU misalignments with a swaying base",
     scenario(imu__gyro_misalignment_arcsec=30.0, motion__sway__pitch_amplitude_deg=1.0), None, RUN,
     "imu misalignments and k₂ with motion.sway or motion.disturbance are not modelled yet"),
    # --- end of misalignment rows ---
    # --- the hand-placed poses motion and raw counts (issue 35) ---
    ("poses-run", "`align run` of a hand-placed pose sequence (`motion.kind: poses`, a log for align imu)",
     scenario(duration_s=None, motion__kind="poses", motion__poses={"count": 4, "dwell_range_s": [1.0, 2.0]}),
     None, RUN, "motion.kind: poses: a hand-placed pose log for align imu (then align calibrate); align run cannot"),
    ("poses-duration", "`duration_s` other than the drawn pose sequence's length",
     scenario(duration_s=5.0, motion__kind="poses", motion__poses={"count": 4, "dwell_range_s": [1.0, 2.0]}),
     None, ["check", "{cfg}"], "duration_s: 5 s differs from the drawn pose sequence's length"),
    ("poses-without-kind", "`motion.poses` with `motion.kind: static`",
     scenario(motion__poses={"count": 4}), None, ["check", "{cfg}"], "motion: poses apply only to "
                                                                     "kind: poses"),
    ("poses-dwell-range", "a pose dwell range whose shortest exceeds its longest",
     scenario(duration_s=None, motion__kind="poses", motion__poses={"count": 4, "dwell_range_s": [5.0, 3.0]}),
     None, ["check", "{cfg}"], "dwell_range_s: [5, 3]: expected 0 < shortest ≤ longest ≤ 3600 s"),
    ("lsb-run", "`align run` with raw counts (`imu.gyro_lsb_dps`: a log's resolution, for align imu)",
     scenario(imu__gyro_lsb_dps=0.01), None, RUN, "imu.gyro_lsb_dps: the resolution of a log align imu writes"),
    ("run-calibration-leaves-misalignment", "`align run --calibration` whose file leaves misalignments on a "
     "turntable profile without misalignment states",
     scenario(duration_s=None, motion__kind="positions",
              motion__positions=[{"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 2.0}]),
     _cal_misalignment, RUN + ["--calibration", "{dir}/../cal.yaml"],
     "cal.yaml: the scenario compensated with it: imu misalignments with motion.kind: positions need "
     "filter.estimate_misalignment: true"),
    ("run-calibration-is-results", "`align run` whose results file is its calibration file", scenario(),
     _cal_misalignment, ["run", "{cfg}", "--calibration", "{dir}/../cal.yaml", "-o", "{dir}/../cal.yaml", "--force"],
     "the results file is also the calibration file (the same file)"),
    ("calibrate-calibration-is-output", "`align calibrate --calibration` whose output is that calibration file",
     None, _cal_misalignment, ["calibrate", "{log}", "--calibration", "{dir}/../cal.yaml", "--calibration-out",
                               "{dir}/../cal.yaml", "--force"],
     "--calibration-out is also the calibration file (the same file)"),
    ("slew-disagrees", "a position giving a named slew and angles it does not reach",
     scenario(duration_s=None, motion__kind="positions", motion__positions=[
         {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "dwell_s": 1.0},
         {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 45.0, "dwell_s": 1.0, "slew": {"axis": "z", "angle_deg": 90}}]),
     None, ["check", "{cfg}"], "motion.positions.1: slew z 90° from the previous position ends at roll 0°, pitch 0°, "
                               "yaw 90°, 45° from the angles given: give one of the two"),
    ("slew-first-position", "a named slew on the first position (nothing to turn from)",
     scenario(duration_s=None, motion__kind="positions", motion__positions=[
         {"dwell_s": 1.0, "slew": {"axis": "x", "angle_deg": 90}}]),
     None, ["check", "{cfg}"], "motion.positions.0.slew: the first position has no previous attitude"),
    ("slew-axis", "a named slew about an axis that is not x, y or z",
     scenario(duration_s=2.0, motion__kind="positions", motion__positions=[
         {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 1.0},
         {"dwell_s": 1.0, "slew": {"axis": "w", "angle_deg": 90}}]),
     None, ["check", "{cfg}"], "motion.positions.slew.axis: each value: Input should be 'x', 'y' or 'z'"),
    # --- end of poses rows ---
]]


def materialise(case: Case, tmp_path: Path):
    """Write the case's files under tmp_path; return (argv, expected, files that must not change:
    regular files by content, the FIFO by kind)."""
    cfg = tmp_path / f"{case.id}.yaml"
    if case.text is not None:
        cfg.write_text(case.text)
    out = tmp_path / "existing.h5"
    out.write_bytes(b"an existing result")
    res = tmp_path / "results.h5"
    if case.maker is not None:
        case.maker(res)
    d = tmp_path / "adir"
    d.mkdir(exist_ok=True)
    fifo = tmp_path / "fifo"
    if not fifo.exists():
        os.mkfifo(fifo)
    log = tmp_path / "log.csv"                       # a maker may write an IMU log there instead
    png = tmp_path / "figure.png"
    png.write_bytes(b"an existing figure")
    fill = {"cfg": str(cfg), "out": str(out), "res": str(res), "dir": str(d), "fifo": str(fifo),
            "long": str(tmp_path / ("x" * 300 + ".h5")), "log": str(log), "png": str(png)}
    argv = [a.format(**fill) for a in case.argv]
    protected = [p for p in (out, res, cfg, log, png) if p.exists()] + [fifo]
    return argv, case.expected.format(**fill), protected


def snapshot(paths: list[Path]) -> dict:
    """Content of regular files, kind of the others (a FIFO is never read: it would block)."""
    return {p: p.read_bytes() if p.is_file() else os.stat(p).st_mode for p in paths}


__all__ = ["CASES", "Case", "GOOD", "materialise", "run_align", "scenario", "snapshot", "textwrap"]
