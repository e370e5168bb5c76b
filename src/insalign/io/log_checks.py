"""The data checks of ``align process`` (``docs/process.md``): what a scenario cannot honour
with a recording (:func:`check_scenario`), and a log's defects (:func:`check_log`: non-finite
values, time stamps, rate, length, site, stuck channels, units). The first defect raises
:class:`~insalign.io.logs.DataError` with one line ``<file>: <what>: <why>``.
"""

from __future__ import annotations

import math

import numpy as np

from insalign.core import units
from insalign.core.states import DRIFT
from insalign.io.logs import TIME_UNITS, DataError, ImuLog, declare_hint, to_increments, unit_suggestion
from insalign.physics.measurements import MEASUREMENTS
from insalign.scenario.config import ConfigError
from insalign.scenario.plan import Plan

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
#: A rocking base wanders about its mean attitude; beyond this the vehicle turned, deg.
MAX_WANDER_DEG = 20.0
#: TRIAD's window is still enough for TRIAD while the mean-rate error its wander can make stays
#: within this many σ of what TRIAD's error model holds (the drift's P(0) σ and the white noise).
MOTION_SIGMAS = 5.0


def check_scenario(plan: Plan) -> None:
    """The scenario keys a recording cannot honour."""
    s = plan.scenario
    for row in MEASUREMENTS:                    # a recording brings IMU samples only
        if row.section is not None and getattr(s, row.section).enabled:
            raise ConfigError(f"{row.section}.enabled: align process reads no {row.name} samples; set it to false")
    if s.ins.alignment == "given":
        raise ConfigError("ins.alignment: given needs the true attitude; align process aligns with triad or "
                          "inertial_frame (sway-tolerant)")
    # motion.sway / motion.disturbance stay: for a recording they describe the base to the filter (the
    # centre's oscillator states, the coarse window's motion term, R), nothing is simulated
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
        if dt[j] >= 1.5 * step:                     # at least one sample missing; shorter is a late sample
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
        for unit in TIME_UNITS:                     # the likelier cause: a time column in the wrong unit
            if log.time_unit != unit and abs(rate * TIME_UNITS[log.time_unit] / TIME_UNITS[unit] / want - 1.0) \
                    <= RATE_TOLERANCE:
                how = (f"the time column looks to be in {unit}, not {log.time_unit} (the log is then at {want:g} Hz): "
                       f"name it time_{unit}")
        raise DataError(f"{where}: sampled at {rate:.6g} Hz, the scenario's imu.rate_hz is {want:g} Hz "
                        f"(4 × ins.output_rate_hz = {p.scenario.ins.output_rate_hz:g} Hz): {how}")
    to_increments(log, p.imu_dt_s)
    if n < p.n_coarse + p.n_sub:
        ins = p.scenario.ins
        key, name = (("coarse_window_s", "inertial-frame coarse-alignment") if ins.alignment == "inertial_frame"
                     else ("triad_window_s", "TRIAD"))
        raise DataError(f"{where}: {n * p.imu_dt_s:g} s of data; the {name} window alone takes "
                        f"{p.n_coarse * p.imu_dt_s:g} s (ins.{key}), and the filter one step more")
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


def _check_units(log: ImuLog, p: Plan) -> None:
    """Mean |f| must be the site's g; mean |ω| the Earth rate within the spec's bias bound."""
    T = p.imu_dt_s
    f = float(np.linalg.norm(log.dv_mps.mean(axis=0))) / T
    g = p.gravity_mps2
    if abs(f / g - 1.0) > GRAVITY_TOLERANCE:
        guess = unit_suggestion(f, log.accel_kind, log.accel_unit, lambda v: abs(v / g - 1.0) <= GRAVITY_TOLERANCE)
        hint = (declare_hint(log, "accel", guess) if guess else
                "not a static accelerometer log in the declared unit (a vehicle at rest senses g)")
        raise DataError(f"{log.path}: mean |f| = {f:.6g} m/s², the site's g is {g:.6g} m/s²: {hint}")
    w = float(np.linalg.norm(log.dtheta_rad.mean(axis=0))) / T
    omega = float(np.linalg.norm(p.earth_rate_ned_rps))
    # a rocking vehicle's mean rate is the Earth rate plus its net rotation over the record: the
    # record's own wander about its mean rate (bounded when parked) says how much that can be
    wander = attitude_wander_rad(log.dtheta_rad)
    if wander > MAX_WANDER_DEG * units.DEG:
        raise DataError(f"{log.path}: the gyros say the attitude wandered by {wander / units.DEG:.3g}° about its "
                        f"mean over the log (more than {MAX_WANDER_DEG:g}°): the vehicle turned, or the gyro unit "
                        "is wrong; align process needs a vehicle at rest or rocking in place")
    sp = p.sensor_spec
    # what the spec and the filter's P(0) allow for the drift (5σ each), the scale factor at Ω
    bias = np.abs(sp.turn_on_mean[:3]) + 5 * np.maximum(sp.turn_on_sigma[:3], p.p0_sigma[DRIFT]) + 5 * sp.gm_sigma[
        :3] + np.abs(sp.scale_factor[:3] + 5 * sp.scale_factor_sigma[:3]) * omega
    bound = (GYRO_MARGIN * float(np.linalg.norm(bias)) + 5 * float(np.linalg.norm(p.gyro_noise_rps)) / math.sqrt(log.n)
             + wander / (log.n * T))
    lo, hi = max(0.0, omega - bound), omega + bound
    if not lo <= w <= hi:
        guess = unit_suggestion(w, log.gyro_kind, log.gyro_unit, lambda v: lo <= v <= hi)
        hint = declare_hint(log, "gyro", guess) if guess else "the vehicle turned, or the gyro unit is wrong"
        raise DataError(f"{log.path}: mean |ω| = {w / units.DEG_PER_HOUR:.6g} deg/h, the Earth rate is "
                        f"{omega / units.DEG_PER_HOUR:.4g} deg/h and the scenario's gyro bias bound "
                        f"{bound / units.DEG_PER_HOUR:.3g} deg/h: {hint}")


def triad_window_motion(log: ImuLog, plan: Plan) -> str | None:
    """Whether the base moves in TRIAD's window beyond what TRIAD tolerates: None when it is still
    enough, else a clause saying what the gyros saw.

    TRIAD takes the window's mean rate for the Earth rate plus the drift; its error model holds
    the drift's P(0) σ and the white noise's σ/√n. A base that turns by ``A`` about its mean
    attitude over a window of length ``T`` moves the mean rate by up to about ``A/T`` (a rocking
    vehicle, a ship's sway: the heading error is that rate over Ω cos λ); beyond
    :data:`MOTION_SIGMAS` of the model's σ the window is not still.

    Parameters
    ----------
    log : ImuLog
        The recorded increments (rad, body axes).
    plan : Plan
        The recorded plan (TRIAD's window ``n_coarse``, P(0)'s drift σ, the spec's white noise).
    """
    n = min(plan.n_coarse, log.n)
    T = n * plan.imu_dt_s
    wander = attitude_wander_rad(log.dtheta_rad[:n])
    drift = float(np.linalg.norm(plan.p0_sigma[DRIFT]))
    white = float(np.linalg.norm(plan.gyro_noise_rps)) / math.sqrt(max(n, 1))
    allowed = MOTION_SIGMAS * math.hypot(drift, white)
    if wander / T <= allowed:
        return None
    return (f"the gyros say the base turned by {wander / units.DEG:.3g}° about its mean attitude in TRIAD's "
            f"{T:g}-s window, a mean-rate error up to {wander / T / units.DEG_PER_HOUR:.3g} deg/h where TRIAD's error "
            f"model holds {allowed / units.DEG_PER_HOUR:.3g} deg/h ({MOTION_SIGMAS:g}σ of the drift's P(0) and the "
            "white noise): the base moves (or the gyro noise is far above the spec)")


def attitude_wander_rad(dtheta: np.ndarray) -> float:
    """The largest excursion (rad) of the integrated angular increments (n, 3) about their own
    linear trend (the trend is the Earth rate, the drift and a steady turn's mean): small angles,
    enough to tell a vehicle rocking in place (≲ 1°) from one that turned."""
    n = len(dtheta)
    if n < 3:
        return 0.0
    theta = np.cumsum(np.asarray(dtheta, float) - np.asarray(dtheta, float).mean(axis=0), axis=0)
    return float(np.max(np.linalg.norm(theta - theta.mean(axis=0), axis=1)))
