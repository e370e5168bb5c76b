"""The derived plan: a validated scenario turned into SI numbers the engine consumes.

Data flow: :mod:`config` (engineer units) → :class:`Plan` (SI, frames explicit) → engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import earth, units
from .config import ConfigError, Scenario
from .imu_spec import SensorSpec, bias_rates_rps, process_noise, spec_from_config
from .rotations import C_ned_from_body_euler, quat_from_C
from .states import BIAS, DRIFT, SENSOR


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
    P0: np.ndarray                          #: P(0), SI, 12×12 (diagonal or TRIAD-derived)
    qd_sigma: np.ndarray                    #: √diag Q_d per step, SI, 12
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

    accel_bias_sigma: np.ndarray | None = None   #: drawn-truth σ of ∇_b per run, m/s²
    gyro_drift_sigma: np.ndarray | None = None   #: drawn-truth σ of ε_b per run, rad/s
    sensor_spec: SensorSpec | None = None        #: the IMU error model (SI), :mod:`insalign.imu_spec`
    Qd_full: np.ndarray | None = None            #: Q_d per step (n×n) from the spec (``qd: from_imu``)
    bias_rate_rps: np.ndarray | None = None      #: 1/τ of [∇, ε] (``bias_model: gauss_markov``), 1/s

    @property
    def process_noise(self) -> np.ndarray:
        """Q_d per filter step (n×n, SI): from the spec, or ``diag(qd_sigma²)``."""
        return np.diag(self.qd_sigma**2) if self.Qd_full is None else self.Qd_full

    @property
    def general_process_model(self) -> bool:
        """The filter's process model has a full Q_d or Gauss–Markov sensor states (the engine's
        general predict); False keeps the original diagonal-Q_d random-constant path."""
        return self.Qd_full is not None or self.bias_rate_rps is not None

    @property
    def p0_sigma(self) -> np.ndarray:
        """√diag P(0), SI."""
        return np.sqrt(np.diag(self.P0))

    @property
    def truth_mode(self) -> str:
        """``drawn`` when a run's sensor errors are random (turn-on draws, drawn scale factors,
        Gauss–Markov or random-walk biases), else ``fixed``."""
        sp = self.sensor_spec
        random_sensor = sp is not None and (sp.varies or sp.drawn_scale_factor)
        drawn = self.accel_bias_sigma is not None or self.gyro_drift_sigma is not None
        return "drawn" if drawn or random_sensor else "fixed"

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
    spec = spec_from_config(s.imu, imu_dt)
    gyro_noise, accel_noise = _white_sigmas(s, spec, imu_dt)
    model = _process_model(s, spec, C_nb, lat, step_dt)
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
        accel_noise_mps2=accel_noise,
        gyro_noise_rps=gyro_noise,
        initial_misalignment_rad=psi0,
        P0=_initial_covariance(s, C_nb.T, lat, imu_dt, spec, gyro_noise, accel_noise),
        accel_bias_sigma=(None if s.imu.accel_bias_sigma_mg is None
                          else np.asarray(s.imu.accel_bias_sigma_mg, float) * units.MILLI_G),
        gyro_drift_sigma=(None if s.imu.gyro_drift_sigma_dph is None
                          else np.asarray(s.imu.gyro_drift_sigma_dph, float) * units.DEG_PER_HOUR),
        qd_sigma=_sigmas_si(s.filter.qd) if model["Qd_full"] is None else np.sqrt(np.diag(model["Qd_full"])),
        velocity_sigma_mps=s.filter.velocity_sigma_mps,
        velocity_noise_mps=s.ins.velocity_noise_mps,
        kind=s.filter.kind,
        reset_every=s.filter.reset_every_n if s.filter.reset == "every_n" else 1,
        zupt=s.filter.velocity_reset == "zupt",
        sensor_spec=spec,
        **model,
        **mag_kw,
    )


def _white_sigmas(s: Scenario, spec: SensorSpec, T: float) -> tuple[np.ndarray, np.ndarray]:
    """σ per sample of the white gyro (rad/s) and accelerometer (m/s²) noise: the per-sample keys
    as given (bit for bit the original computation), else N/√T of the densities."""
    g, a = s.imu.gyro_noise_per_sample_dph, s.imu.accel_noise_per_sample_mg
    white = spec.white_sigma(T)
    gyro = white[0:3] if g is None else np.asarray(g, float) * units.DEG_PER_HOUR
    accel = white[3:6] if a is None else np.asarray(a, float) * units.MILLI_G
    return gyro, accel


def _process_model(s: Scenario, spec: SensorSpec, C_ned_from_body: np.ndarray, lat: float, step_dt: float) -> dict:
    """``Qd_full`` (``qd: from_imu``) and ``bias_rate_rps`` (``bias_model: gauss_markov``); both
    None for the original typed diagonal Q_d and random-constant sensor states.

    Q_d is evaluated at the scenario's attitude, the filter's nominal one: it depends on the
    attitude only through unequal per-axis densities and the O(T²) bias-to-velocity terms, and
    the INS attitude differs from it by the alignment error (< 1°).
    """
    from .error_model import system_matrix

    gm = s.filter.bias_model == "gauss_markov"
    rates = bias_rates_rps(spec, s.filter.bias_model) if gm else None
    Qd = None
    if s.filter.qd.from_ == "imu":
        F = system_matrix(earth.earth_rate_ned(lat), earth.gravity_ned(lat, s.site.height_m), C_ned_from_body,
                          bias_rate_rps=rates)
        Qd = process_noise(spec, F, C_ned_from_body, step_dt, s.filter.bias_model)
    return {"Qd_full": Qd, "bias_rate_rps": rates}


def _initial_covariance(s: Scenario, C_body_from_ned: np.ndarray, lat: float, imu_dt: float,
                        spec: SensorSpec, gyro_noise: np.ndarray, accel_noise: np.ndarray) -> np.ndarray:
    """P(0): diagonal from ``filter.p0``, or joint from the linearised TRIAD map (``from: triad``);
    the bias and drift σ from ``filter.p0`` or, with ``biases: from_imu``, from the spec."""
    sig = _sigmas_si(s.filter.p0)
    if s.filter.p0.biases == "from_imu":
        sensed = np.concatenate([C_body_from_ned @ earth.earth_rate_ned(lat),
                                 C_body_from_ned @ -earth.gravity_ned(lat, s.site.height_m)])
        var = spec.sensor_error_variance(sensed)                  # [gyro | accel] order
        sig = sig.copy()
        sig[BIAS], sig[DRIFT] = np.sqrt(var[3:6]), np.sqrt(var[0:3])
        if min(sig[SENSOR]) <= 0:
            raise ConfigError("filter.p0.biases: from_imu: the IMU spec gives a zero σ for a bias or drift "
                              "(P(0) must be positive definite): set a turn-on σ or a bias instability")
    if s.filter.p0.from_ == "diagonal":
        return np.diag(sig**2)
    from .triad import error_jacobians, initial_covariance

    J_f, J_w = error_jacobians(C_body_from_ned, earth.gravity_ned(lat, s.site.height_m), earth.earth_rate_ned(lat))
    return initial_covariance(
        J_f, J_w, bias_var=sig[6:9] ** 2, drift_var=sig[9:12] ** 2,
        accel_noise_var=accel_noise ** 2,
        gyro_noise_var=gyro_noise ** 2,
        n_window=int(round(s.ins.triad_window_s * s.imu.rate_hz)), velocity_var=sig[0:3] ** 2)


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
