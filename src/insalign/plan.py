"""The derived plan: a validated scenario turned into SI numbers the engine consumes.

Data flow: :mod:`config` (engineer units) → :class:`Plan` (SI, frames explicit) → engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import earth, units
from .config import Scenario
from .rotations import C_ned_from_body_euler, quat_from_C
from .states import LAYOUT, PSI, SECOND_ORDER, StateLayout, layout_for


def _sigmas_si(s) -> np.ndarray:
    """σ per state group in engineer units → 12-vector in SI (m/s, rad, m/s², rad/s)."""
    return np.concatenate([
        np.asarray(s.velocity_mps, float),
        np.asarray(s.misalignment_deg, float) * units.DEG,
        np.asarray(s.accel_bias_mg, float) * units.MILLI_G,
        np.asarray(s.gyro_drift_dph, float) * units.DEG_PER_HOUR,
    ])


@dataclass(frozen=True)
class Plan:
    """Everything the batched engine needs, in SI units.

    Attributes named ``C_a_from_b`` are DCMs ``v_a = C v_b``; ``*_ned`` vectors are resolved in
    the true local-level NED frame, ``*_body`` in body axes.
    """

    scenario: Scenario
    latitude_rad: float
    longitude_rad: float
    height_m: float
    gravity_mps2: float                     #: normal gravity magnitude γ, m/s²
    gravity_ned: np.ndarray                 #: (0, 0, γ), m/s²
    earth_rate_ned_rps: np.ndarray          #: Ω_NED, rad/s
    C_body_from_ned: np.ndarray             #: true attitude D_b^t
    q_ned_from_body: np.ndarray             #: quaternion of D_t^b = (D_b^t)ᵀ
    imu_dt_s: float                         #: T, increment period, s
    step_dt_s: float                        #: filter/INS output period, s (4 T)
    n_triad: int                            #: increments in the TRIAD window
    n_steps: int                            #: navigation steps after the window
    record_every: int
    accel_bias_body: np.ndarray             #: ∇_b, m/s²
    gyro_drift_body: np.ndarray             #: ε_b, rad/s
    accel_noise_mps2: np.ndarray            #: σ per sample, m/s²
    gyro_noise_rps: np.ndarray              #: σ per sample, rad/s
    initial_misalignment_rad: np.ndarray | None   #: ψ0 for alignment 'given'
    P0: np.ndarray                          #: nominal P(0) at the true attitude, SI, n×n (site/P0)
    qd_sigma: np.ndarray                    #: √diag Q_d per step, SI, n
    velocity_sigma_mps: float               #: measurement σ assumed by the filter (R)
    kind: str                               #: 'lkf' | 'ekf'
    velocity_noise_mps: float = 0.0         #: σ of white noise added to the measured INS velocity
    reset_every: int = 1                    #: EKF: reset after every n-th update
    zupt: bool = True                       #: EKF: velocity reset zeroes V_INS (else V_INS −= ΔV̂)
    magnetometer: bool = False
    mag_field_ned_nT: np.ndarray | None = None
    mag_sigma_nT: float = 0.0
    mag_info: dict = field(default_factory=dict)
    n_sub: int = 4                          #: increments per step (4-sample algorithm)
    layout: StateLayout = LAYOUT            #: the filter's states (insalign.states)
    jacobian: str = "current"               #: Φ's B(D) at the 'current' INS attitude or the 'first_estimate'

    accel_bias_sigma: np.ndarray | None = None   #: drawn-truth σ of ∇_b per run, m/s²
    gyro_drift_sigma: np.ndarray | None = None   #: drawn-truth σ of ε_b per run, rad/s

    @property
    def p0_per_run(self) -> bool:
        """P(0) depends on the run: TRIAD's error map is evaluated at each run's TRIAD attitude."""
        return self.scenario.filter.p0.from_ == "triad"

    def initial_covariance(self, C_body_from_ned: np.ndarray) -> np.ndarray:
        """P(0) (..., n, n) for a filter whose initial attitude is ``C_body_from_ned`` (..., 3, 3).

        ``filter.p0: diagonal`` does not depend on it; ``triad`` evaluates the TRIAD error map at
        that attitude. With ``second_order`` the block of c is ``E[ccᵀ]`` for Ψ ~ N(0, P_ψψ).
        """
        return initial_covariance(self.scenario, self.layout, C_body_from_ned)

    @property
    def p0_sigma(self) -> np.ndarray:
        """√diag P(0), SI."""
        return np.sqrt(np.diag(self.P0))

    @property
    def truth_mode(self) -> str:
        return "drawn" if self.accel_bias_sigma is not None or self.gyro_drift_sigma is not None else "fixed"

    @property
    def n_records(self) -> int:
        return self.n_steps // self.record_every + 1

    @property
    def record_steps(self) -> np.ndarray:
        """Indices k (0 = end of the TRIAD window) of the stored records."""
        return np.arange(self.n_records) * self.record_every

    @property
    def time_s(self) -> np.ndarray:
        return self.record_steps * self.step_dt_s

    @property
    def n_meas(self) -> int:
        return 6 if self.magnetometer else 3


def make_plan(scenario: Scenario) -> Plan:
    """Derive the SI plan from a validated scenario (geomagnetic model evaluated here)."""
    s = scenario
    lat = s.site.latitude_deg * units.DEG
    C_nb = C_ned_from_body_euler(s.attitude.roll_deg * units.DEG, s.attitude.pitch_deg * units.DEG,
                                 s.attitude.yaw_deg * units.DEG)
    imu_dt = 1.0 / s.imu.rate_hz
    step_dt = 1.0 / s.ins.output_rate_hz
    mag_kw = {}
    if s.magnetometer.enabled:
        mag_kw = _magnetometer_plan(s)
    psi0 = (None if s.ins.initial_misalignment_deg is None
            else np.asarray(s.ins.initial_misalignment_deg, float) * units.DEG)
    layout = layout_for(s.filter.second_order)
    qd = np.zeros(layout.n)
    qd[:LAYOUT.n] = _sigmas_si(s.filter.qd)          # c: a random constant
    return Plan(
        scenario=s,
        latitude_rad=lat,
        longitude_rad=s.site.longitude_deg * units.DEG,
        height_m=s.site.height_m,
        gravity_mps2=earth.normal_gravity(lat, s.site.height_m),
        gravity_ned=earth.gravity_ned(lat, s.site.height_m),
        earth_rate_ned_rps=earth.earth_rate_ned(lat),
        C_body_from_ned=C_nb.T.copy(),
        q_ned_from_body=quat_from_C(C_nb),
        imu_dt_s=imu_dt,
        step_dt_s=step_dt,
        n_triad=int(round(s.ins.triad_window_s * s.imu.rate_hz)),
        n_steps=int(round(s.duration_s * s.ins.output_rate_hz)),
        record_every=s.output.record_every,
        accel_bias_body=np.asarray(s.imu.accel_bias_mg, float) * units.MILLI_G,
        gyro_drift_body=np.asarray(s.imu.gyro_drift_dph, float) * units.DEG_PER_HOUR,
        accel_noise_mps2=np.asarray(s.imu.accel_noise_mg, float) * units.MILLI_G,
        gyro_noise_rps=np.asarray(s.imu.gyro_noise_dph, float) * units.DEG_PER_HOUR,
        initial_misalignment_rad=psi0,
        P0=initial_covariance(s, layout, C_nb.T),
        accel_bias_sigma=(None if s.imu.accel_bias_sigma_mg is None
                          else np.asarray(s.imu.accel_bias_sigma_mg, float) * units.MILLI_G),
        gyro_drift_sigma=(None if s.imu.gyro_drift_sigma_dph is None
                          else np.asarray(s.imu.gyro_drift_sigma_dph, float) * units.DEG_PER_HOUR),
        qd_sigma=qd,
        layout=layout,
        jacobian=s.filter.jacobian,
        velocity_sigma_mps=s.filter.velocity_sigma_mps,
        velocity_noise_mps=s.ins.velocity_noise_mps,
        kind=s.filter.kind,
        reset_every=s.filter.reset_every_n if s.filter.reset == "every_n" else 1,
        zupt=s.filter.velocity_reset == "zupt",
        **mag_kw,
    )


def initial_covariance(s: Scenario, layout: StateLayout, C_body_from_ned: np.ndarray) -> np.ndarray:
    """P(0) (..., n, n): diagonal from ``filter.p0``, or joint from the linearised TRIAD map
    (``from: triad``) evaluated at the attitude(s) ``C_body_from_ned`` (..., 3, 3)."""
    C_bn = np.asarray(C_body_from_ned, float)
    sig = _sigmas_si(s.filter.p0)
    lat = s.site.latitude_deg * units.DEG
    g_ned = earth.gravity_ned(lat, s.site.height_m)
    P = np.zeros(C_bn.shape[:-2] + (layout.n, layout.n))
    if s.filter.p0.from_ == "diagonal":
        P[..., :LAYOUT.n, :LAYOUT.n] = np.diag(sig**2)
    else:
        from .triad import error_jacobians
        from .triad import initial_covariance as triad_covariance

        J_f, J_w = error_jacobians(C_bn, g_ned, earth.earth_rate_ned(lat))
        P[..., :LAYOUT.n, :LAYOUT.n] = triad_covariance(
            J_f, J_w, bias_var=sig[6:9] ** 2, drift_var=sig[9:12] ** 2,
            accel_noise_var=(np.asarray(s.imu.accel_noise_mg) * units.MILLI_G) ** 2,
            gyro_noise_var=(np.asarray(s.imu.gyro_noise_dph) * units.DEG_PER_HOUR) ** 2,
            n_window=int(round(s.ins.triad_window_s * s.imu.rate_hz)), velocity_var=sig[0:3] ** 2)
    if layout.has(SECOND_ORDER):
        from .error_model import second_order_covariance

        c = layout.slice(SECOND_ORDER)
        P[..., c, c] = second_order_covariance(P[..., PSI, PSI], -g_ned)
    return 0.5 * (P + np.swapaxes(P, -1, -2))        # exactly symmetric (J Σ Jᵀ is to rounding)


def _magnetometer_plan(s: Scenario) -> dict:
    """True field (model or override) and the per-axis noise σ = H · σ_heading (nT)."""
    m = s.magnetometer
    if m.field_ned_nT is not None:
        ned = np.asarray(m.field_ned_nT, float)
        info = {"model": "user", "epoch": float("nan")}
    else:
        from .geomag import geomagnetic_field

        f = geomagnetic_field(s.site.latitude_deg, s.site.longitude_deg, s.site.height_m,
                              s.site.date, model=m.model)
        ned = np.asarray(f.ned_nT, float)
        info = {"model": f.model, "epoch": float(f.epoch)}
    horizontal = float(np.hypot(ned[0], ned[1]))
    return {
        "magnetometer": True,
        "mag_field_ned_nT": ned,
        "mag_sigma_nT": horizontal * m.heading_sigma_deg * units.DEG,
        "mag_info": info,
    }
