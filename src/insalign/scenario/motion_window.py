"""The motion of a scenario in SI (the turntable profile or the hand-placed poses, the base's sway
and rocking) and the coarse window against the base's motion: the window's
samples, the motion's part of the inertial-frame coarse σ and the plan-level rule that refuses a
window too short for the motion (issue 34; :mod:`insalign.physics.inertial_frame` does the physics).

Used by :mod:`insalign.scenario.plan` (P(0), ``make_plan``'s check) and ``align check``.
"""

from __future__ import annotations

import numpy as np

from insalign.core import earth, units
from insalign.core.rotations import C_ned_from_body_euler
from insalign.physics import inertial_frame
from insalign.physics.base_motion import DISTURBANCE_LOW, BaseMotionSpec
from insalign.physics.motion import Profile, poses_profile, slew_rotvec
from insalign.physics.triad import error_jacobians
from insalign.scenario.config import ConfigError, Scenario

#: The longest coarse window a scenario may give (``ins.coarse_window_s``), s.
MAX_WINDOW_S = 3600.0


def scenario_attitude(s: Scenario) -> np.ndarray:
    """The scenario's ``attitude`` as C_ned_from_body (3, 3)."""
    return C_ned_from_body_euler(*(getattr(s.attitude, k) * units.DEG for k in ("roll_deg", "pitch_deg", "yaw_deg")))


def motion_profile(s: Scenario, step_dt: float) -> Profile | None:
    """The turntable profile of ``motion.kind: positions``, the hand-placed sequence of ``poses``
    (its first pose the scenario's attitude, drawn from the seed), None when static."""
    if s.motion.kind == "poses":
        return poses_profile(s.motion.poses_si, scenario_attitude(s), s.monte_carlo.seed, step_dt)
    if s.motion.kind != "positions":
        return None
    Cs = [C_ned_from_body_euler(p.roll_deg * units.DEG, p.pitch_deg * units.DEG, p.yaw_deg * units.DEG)
          for p in s.motion.positions]
    dwell = [int(round(p.dwell_s / step_dt)) for p in s.motion.positions]
    slews = [None if p.slew is None else slew_rotvec(p.slew.model_dump()) for p in s.motion.positions]
    return Profile.build(Cs, dwell, s.motion.slew_rate_dps * units.DEG, step_dt, slews=slews)


def base_motion_spec(s: Scenario) -> BaseMotionSpec | None:
    """The SI base motion of ``motion.sway`` / ``motion.disturbance`` (None: the base is still)."""
    m = s.motion
    if not m.base_moves:
        return None
    sw, di = m.sway, m.disturbance
    zero = np.zeros(3)
    if sw is not None:
        amp = np.array([sw.roll_amplitude_deg, sw.pitch_amplitude_deg, sw.yaw_amplitude_deg]) * units.DEG
        rate = 2 * np.pi / np.array([sw.roll_period_s, sw.pitch_period_s, sw.yaw_period_s])
        lin, lin_rate = np.asarray(sw.linear_amplitude_m, float), 2 * np.pi / np.asarray(sw.linear_period_s, float)
    else:
        amp, rate, lin, lin_rate = zero, zero, zero, zero
    window = coarse_window_samples(s) / s.imu.rate_hz if s.ins.alignment != "given" else 0.0
    return BaseMotionSpec(np.where(amp > 0, amp, 0.0), np.where(amp > 0, rate, 0.0), lin,
                          np.where(lin > 0, lin_rate, 0.0), sw is not None and sw.phase == "random",
                          np.asarray(m.lever_arm_m, float),
                          0.0 if di is None else di.angular_rate_dps * units.DEG,
                          0.5 if di is None else di.bandwidth_hz, window,
                          linear_damping=0.0 if sw is None else sw.linear_damping_ratio,
                          centre_step_s=1.0 / s.ins.output_rate_hz)


def coarse_motion_covariance(s: Scenario, window_s: float | None = None) -> np.ndarray | None:
    """P_ψψ (3, 3), rad², the base's motion leaves in the inertial-frame alignment over
    ``window_s`` (default ``ins.coarse_window_s``) at the mean attitude
    (:func:`insalign.physics.inertial_frame.motion_covariance`); None on a still base or with
    another alignment."""
    bm = base_motion_spec(s)
    if bm is None or s.ins.alignment != "inertial_frame":
        return None
    n = coarse_window_samples(s) if window_s is None else int(round(window_s * s.imu.rate_hz))
    lat = s.site.latitude_deg * units.DEG
    euler = np.array([s.attitude.roll_deg, s.attitude.pitch_deg, s.attitude.yaw_deg]) * units.DEG
    return inertial_frame.motion_covariance(bm, euler, n, 1.0 / s.imu.rate_hz, earth.gravity_ned(lat, s.site.height_m),
                                            earth.earth_rate_ned(lat))


def shortest_motion_window_s(s: Scenario) -> float:
    """The shortest whole-second inertial-frame window, at least ``ins.coarse_window_s``, from
    which the motion's σ (every axis) stays within
    :data:`insalign.physics.inertial_frame.MOTION_SIGMA_LIMIT_RAD` for one longest period of the
    motion (the σ ripples with the window by the motion's periods), s; searched in steps of 1 s or
    1 % of the window, whichever is longer. :data:`MAX_WINDOW_S` when no window up to it will do."""
    bm = base_motion_spec(s)
    periods = [2 * np.pi / w for w in (*bm.angle_rate_rps, *bm.linear_rate_rps) if w > 0]
    if bm.disturbance_rate_rps > 0:
        periods.append(1.0 / (DISTURBANCE_LOW * bm.disturbance_bandwidth_hz))
    span = max(periods, default=1.0)
    limit = inertial_frame.MOTION_SIGMA_LIMIT_RAD
    w = float(np.ceil(s.ins.coarse_window_s))
    start = None
    while w < MAX_WINDOW_S:
        if np.sqrt(np.max(np.diag(coarse_motion_covariance(s, w)))) <= limit:
            start = w if start is None else start
            if w - start >= span:
                return start
        else:
            start = None
        w += max(1.0, float(np.floor(0.01 * w)))
    return MAX_WINDOW_S if start is None else start


def check_coarse_window(s: Scenario) -> None:
    """Refuse an inertial-frame window whose residual of the base's motion puts the coarse error
    beyond the fine alignment's small-angle model: the motion's σ of ψ must stay within
    :data:`insalign.physics.inertial_frame.MOTION_SIGMA_LIMIT_RAD` (3σ within 2°); raises
    :class:`~insalign.scenario.config.ConfigError` naming ``ins.coarse_window_s``, its value and the
    shortest window the motion allows."""
    P = coarse_motion_covariance(s)
    if P is None:
        return
    sigma = np.sqrt(np.diag(P))
    limit = inertial_frame.MOTION_SIGMA_LIMIT_RAD
    if np.max(sigma) <= limit:
        return
    axis = int(np.argmax(sigma))
    name = ("north tilt ψ_N", "east tilt ψ_E", "heading ψ_D")[axis]
    least = shortest_motion_window_s(s)
    allowed = (f"the shortest window this motion allows is {least:g} s" if least < MAX_WINDOW_S
               else f"no window up to {MAX_WINDOW_S:g} s is long enough for it")
    raise ConfigError(f"ins.coarse_window_s: {s.ins.coarse_window_s:g} s is too short for the base's motion: what "
                      f"the window does not average out leaves the inertial-frame alignment a "
                      f"{name} σ of {np.degrees(sigma[axis]):.3g}° (at most "
                      f"{np.degrees(limit):.3g}°, 3σ within the fine alignment's {np.degrees(3 * limit):.3g}° "
                      f"small-angle model); {allowed}")


def coarse_window_samples(s: Scenario) -> int:
    """IMU samples in the coarse-alignment window (``ins.triad_window_s``, or ``ins.coarse_window_s``
    for the inertial frame, at ``imu.rate_hz``): the one place the window's length is computed
    (the plan's ``n_coarse``, the coarse P(0))."""
    window = s.ins.coarse_window_s if s.ins.alignment == "inertial_frame" else s.ins.triad_window_s
    return int(round(window * s.imu.rate_hz))


def inertial_frame_map(s: Scenario, J_f, J_w, gyro_noise, accel_noise):
    """The inertial-frame alignment's error map from TRIAD's ``J_f``, ``J_w`` at the filter's own
    attitude(s): plus the difference the two maps have at the scenario's nominal attitude (the
    drift integrated over the window; the first-order maps of the constants otherwise agree,
    tests/test_inertial_frame.py), and the window noise's P_ψψ evaluated there (the attitude
    enters it only through the axis mapping, a second-order effect for a coarse error of < 1°), with
    the base's motion left in the window on a moving base (:func:`coarse_motion_covariance`)."""
    lat = s.site.latitude_deg * units.DEG
    g_ned, w_ned = earth.gravity_ned(lat, s.site.height_m), earth.earth_rate_ned(lat)
    C0 = C_ned_from_body_euler(s.attitude.roll_deg * units.DEG, s.attitude.pitch_deg * units.DEG,
                               s.attitude.yaw_deg * units.DEG).T
    Jf0, Jw0, N_f, N_w = inertial_frame.cached_error_model(C0, coarse_window_samples(s), 1.0 / s.imu.rate_hz,
                                                           g_ned, w_ned)
    Tf0, Tw0 = error_jacobians(C0, g_ned, w_ned)
    noise = inertial_frame.noise_covariance(N_f, N_w, accel_noise ** 2, gyro_noise ** 2)
    motion = coarse_motion_covariance(s)           # the sway's residual: independent of the sensor errors
    if motion is not None:
        noise = noise + motion
    return J_f + (Jf0 - Tf0), J_w + (Jw0 - Tw0), noise
