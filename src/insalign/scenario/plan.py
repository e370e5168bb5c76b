"""The derived plan: a validated scenario turned into SI numbers the engine consumes.

Data flow: :mod:`config` (engineer units) → :class:`Plan` (SI, frames explicit) → engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from insalign.core import earth, units
from insalign.core.rotations import quat_from_C, skew
from insalign.core.states import (
    ACCEL_INSTABILITY,
    ACCEL_K2,
    ACCEL_MISALIGNMENT,
    ACCEL_SCALE,
    BIAS,
    DRIFT,
    GYRO_MISALIGNMENT,
    GYRO_SCALE,
    HARD_IRON,
    LAYOUT,
    PSI,
    SECOND_ORDER,
    StateLayout,
    layout_for,
)
from insalign.physics.base_motion import BaseMotionSpec, nominal_motion
from insalign.physics.base_motion import linearisation_schedule as base_motion_schedule
from insalign.physics.calibration import UG_PER_G2
from insalign.physics.error_model import sensed_terms, system_matrix
from insalign.physics.imu import ImuSite, ImuTruth
from insalign.physics.imu_spec import (
    GAUSS_MARKOV_MODELS,
    SensorSpec,
    bias_rates_rps,
    instability_variance,
    process_noise,
    spec_from_config,
)
from insalign.physics.measurements import MEASUREMENTS, Aiding, AidingSpec, MagnetometerErrors, step_end_weights
from insalign.physics.motion import Profile
from insalign.physics.second_order import second_order_moments
from insalign.physics.triad import error_jacobians
from insalign.physics.triad import initial_covariance as triad_covariance
from insalign.scenario.config import AidingSection, Scenario
from insalign.scenario.magnetometer_plan import mag_errors_in, magnetometer_plan, magnetometer_prior
from insalign.scenario.motion_window import (  # noqa: F401  (the plan's names since they began)
    MAX_WINDOW_S,
    base_motion_spec,
    check_coarse_window,
    coarse_motion_covariance,
    coarse_window_samples,
    inertial_frame_map,
    motion_profile,
    scenario_attitude,
    shortest_motion_window_s,
)
from insalign.scenario.moving_base import centre_axes, centre_columns, centre_oscillators, centre_prior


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
    n_coarse: int                           #: increments in the coarse-alignment window (TRIAD or inertial frame)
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
    reset_covariance: str = "none"          #: EKF: ``jacobian``: P ← G P Gᵀ at each reset
    magnetometer: bool = False
    mag_field_ned_nT: np.ndarray | None = None
    mag_sigma_nT: float = 0.0
    mag_info: dict = field(default_factory=dict)
    mag_errors: MagnetometerErrors | None = None   #: hard/soft iron, δD (``model_errors: realistic``)
    n_sub: int = 4                          #: increments per step (4-sample algorithm)
    layout: StateLayout = LAYOUT            #: the filter's states (insalign.core.states)
    jacobian: str = "current"               #: Φ's B(D) at the 'current' INS attitude or the 'first_estimate'

    accel_bias_sigma: np.ndarray | None = None   #: drawn-truth σ of ∇_b per run, m/s²
    gyro_drift_sigma: np.ndarray | None = None   #: drawn-truth σ of ε_b per run, rad/s
    sensor_spec: SensorSpec | None = None        #: the IMU error model (SI), :mod:`insalign.physics.imu_spec`
    Qd_full: np.ndarray | None = None            #: Q_d per step (n×n) from the spec (``qd: from_imu``)
    #: 1/τ of the Gauss–Markov sensor states (``bias_model: gauss_markov``: ∇, ε themselves;
    #: ``turn_on_plus_instability``: the instability states), 1/s
    bias_rate_rps: np.ndarray | None = None
    motion: Profile | None = None                #: turntable profile (``motion.kind: positions``), None: static
    base_motion: BaseMotionSpec | None = None    #: sway / rocking of the base (``motion.sway``, ``.disturbance``)

    @property
    def imu_site(self) -> ImuSite:
        """What the IMU simulator needs of this plan (:class:`insalign.physics.imu.ImuSite`)."""
        before = self.n_coarse if self.scenario.ins.alignment != "given" else 0
        a = self.scenario.attitude
        return ImuSite(self.imu_dt_s, self.C_body_from_ned, self.gravity_ned, self.earth_rate_ned_rps,
                       np.concatenate([self.gyro_noise_rps, self.accel_noise_mps2]), self.motion, before,
                       self.base_motion, np.array([a.roll_deg, a.pitch_deg, a.yaw_deg]) * units.DEG)

    @property
    def imu_truth(self) -> ImuTruth:
        """The true constant sensor errors and their draws (:class:`insalign.physics.imu.ImuTruth`)."""
        return ImuTruth(self.accel_bias_body, self.gyro_drift_body, self.truth_mode == "drawn",
                        self.accel_bias_sigma, self.gyro_drift_sigma)

    @property
    def aiding_spec(self) -> AidingSpec:
        """What the aiding measurements need of this plan (:class:`insalign.physics.measurements.AidingSpec`;
        :meth:`insalign.physics.measurements.Aiding.of` builds them)."""
        bm, yaw = self.base_motion, self.scenario.attitude.yaw_deg * np.pi / 180.0
        return AidingSpec(
            velocity_sigma_mps=self.velocity_sigma_mps,
            earth_rate_ned_rps=self.earth_rate_ned_rps,
            C_body_from_ned=self.C_body_from_ned,
            n_states=self.layout.n,
            velocity_noise_mps=self.velocity_noise_mps,
            lever_arm_m=np.asarray(self.scenario.motion.lever_arm_m, float),
            centre_velocity_var_mps2=(None if bm is None else self.lever_noise_variance if self.moving_base_model
                                      else bm.centre_velocity_variance(yaw, peak=True)),
            centre_H=centre_columns(self.layout, yaw) if self.layout.centre_axes else None,
            mag_field_ned_nT=self.mag_field_ned_nT if self.magnetometer else None,
            mag_sigma_nT=self.mag_sigma_nT,
            mag_errors=None if self.mag_errors is None else mag_errors_in(self.mag_errors, self.layout),
            sections=self.aiding_sections,
        )

    @property
    def aiding_sections(self) -> tuple:
        """``(name, SI record)`` of each measurement of :data:`MEASUREMENTS` whose scenario section
        (an :class:`~insalign.scenario.config.AidingSection`) is enabled: the section's ``si()``."""
        out = []
        for row in MEASUREMENTS:
            sec = getattr(self.scenario, row.section) if row.section else None
            if isinstance(sec, AidingSection) and sec.enabled:
                out.append((row.name, sec.si(self.step_dt_s)))
        return tuple(out)

    @property
    def centre_oscillators(self) -> dict:
        """The centre oscillators' keywords of :meth:`Discretisation.build` (ω, ζ, σ² per level axis;
        empty without them: :func:`insalign.scenario.moving_base.centre_oscillators`)."""
        return centre_oscillators(self.layout, self.base_motion)

    @property
    def lever_noise_variance(self) -> np.ndarray:
        """(3,) per NED axis, m²/s²: the gyro noise in the lever-arm velocity ω̂ × r that R adds with
        the moving-base model — ω̂ is the step's samples weighted by
        :func:`insalign.physics.measurements.step_end_weights` (variance Σ w² σ²), each step its
        own samples (white), ``Cov = D [r×] Σ_ω [r×]ᵀ Dᵀ`` at the mean attitude."""
        w2 = float(np.sum(step_end_weights(self.n_sub) ** 2))
        rx = skew(np.asarray(self.scenario.motion.lever_arm_m, float))
        D = self.C_body_from_ned.T
        A = D @ rx
        return np.diag(A @ np.diag(w2 * self.gyro_noise_rps ** 2) @ A.T).copy()

    @property
    def moving_base_model(self) -> bool:
        """The filter carries a moving base's terms (:mod:`insalign.physics.centre_motion`): the
        base sways or rocks and ``motion.centre_model`` is ``oscillator`` (``white_peak``: the
        earlier model, the centre's peak velocity in R and the still-base couplings)."""
        return self.base_motion is not None and self.scenario.motion.centre_model == "oscillator"

    @property
    def moving(self) -> bool:
        """The true attitude changes during navigation (a turntable profile or a moving base)."""
        return self.motion is not None or self.base_motion is not None

    @property
    def process_noise(self) -> np.ndarray:
        """Q_d per filter step (n×n, SI): from the spec at the scenario's attitude, or ``diag(qd_sigma²)``."""
        return np.diag(self.qd_sigma**2) if self.Qd_full is None else self.Qd_full

    def process_noise_at(self, C_ned_from_body: np.ndarray) -> np.ndarray:
        """Q_d (B, n, n) of filters whose attitudes are ``C_ned_from_body`` (B, 3, 3): with ``qd: from_imu``
        each evaluated at its own attitude (a run's TRIAD attitude: what a real filter knows, as its
        P(0)), not at the true one; on a moving base, and with typed σ, the plan's Q_d for every run."""
        C = np.asarray(C_ned_from_body, float)
        if self.Qd_full is None or self.base_motion is not None:
            return np.broadcast_to(self.process_noise, (C.shape[0], self.layout.n, self.layout.n))
        return np.stack([spec_process_noise(self.scenario, self.sensor_spec, self.layout, c, self.step_dt_s,
                                            self.bias_rate_rps) for c in C])

    @property
    def general_process_model(self) -> bool:
        """The filter's process model has a full Q_d or Gauss–Markov sensor states (the engine's
        general predict); False keeps the original diagonal-Q_d random-constant path."""
        return self.Qd_full is not None or self.bias_rate_rps is not None

    def true_attitude_q(self, steps) -> np.ndarray:
        """True ``q_ned_from_body`` after navigation steps ``steps`` (r,) → (r, 4), or (4,) when
        the vehicle never turns (static)."""
        if self.motion is None:
            return self.q_ned_from_body
        return quat_from_C(self.motion.attitude(np.asarray(steps) * self.step_dt_s))

    def linearisation_schedule(self) -> list:
        """``(C_ned_from_body, n_steps)`` pieces of the true attitude over the run (covariance mode)."""
        if self.base_motion is not None:
            site = self.imu_site
            nominal = nominal_motion(self.base_motion, site.euler_mean_rad, self.earth_rate_ned_rps, self.gravity_ned)
            return base_motion_schedule(nominal, self.n_steps, self.step_dt_s)
        if self.motion is None:
            return [(self.C_body_from_ned.T, self.n_steps)]
        return self.motion.linearisation_schedule(self.imu_dt_s, self.earth_rate_ned_rps, self.gravity_ned)

    @property
    def p0_per_run(self) -> bool:
        """P(0) depends on the run: TRIAD's error map (and the scale-factor part of the bias σ
        from the IMU spec) is evaluated at each run's TRIAD attitude. Not on a moving base: the
        coarse window's errors are those of its *mean* attitude (the sensor errors resolved in NED
        over the sway), the nominal attitude, while the attitude at the window's end is off it by
        the sway — degrees, enough to break the near-deterministic heading–drift relation of P(0)."""
        if self.base_motion is not None:
            return False
        return self.scenario.filter.p0.from_ != "diagonal" or self.scenario.filter.p0.biases == "from_imu"

    def initial_covariance(self, C_body_from_ned: np.ndarray) -> np.ndarray:
        """P(0) (..., n, n) for a filter whose initial attitude is ``C_body_from_ned`` (..., 3, 3).

        ``filter.p0: diagonal`` does not depend on it; ``triad`` evaluates the TRIAD error map at
        that attitude. With ``second_order`` the block of c is ``Cov(c)`` for Ψ ~ N(0, P_ψψ) (and
        the estimate starts at ``E[c]``, :meth:`initial_estimate`).
        """
        return initial_covariance(self.scenario, self.layout, C_body_from_ned, self.sensor_spec)

    def initial_estimate(self, P0: np.ndarray) -> np.ndarray:
        """x̂(0) (..., n) for the P(0) ``P0`` (..., n, n): zero but for c and the hard iron, which start at
        their prior means (``E[c]``: :func:`insalign.physics.second_order.second_order_moments`)."""
        P0 = np.asarray(P0, float)
        x = np.zeros(P0.shape[:-1])
        if self.layout.has(SECOND_ORDER):
            x[..., self.layout.slice(SECOND_ORDER)] = second_order_moments(P0[..., PSI, PSI], -self.gravity_ned)[0]
        if self.layout.has(HARD_IRON):        # … and the hard iron at the mean of δD's second-order part
            x[..., self.layout.slice(HARD_IRON)] = magnetometer_prior(self.scenario, self.layout)[1]
        return x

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
        """m, the stacked aiding rows (:attr:`insalign.physics.measurements.Aiding.m`)."""
        return Aiding.of(self.aiding_spec).m


def make_plan(scenario: Scenario, *, check_window: bool = True) -> Plan:
    """Derive the SI plan from a validated scenario (geomagnetic model evaluated here).

    Parameters
    ----------
    scenario : Scenario
        A validated scenario (:func:`insalign.load_scenario`).
    check_window : bool
        Refuse an inertial-frame window too short for the base's motion
        (:func:`check_coarse_window`); off only for diagnostics that show what such a window does.

    Returns
    -------
    Plan
        Everything the engine needs in SI units (rad, m/s, s; NED navigation frame, body axes
        forward-right-down): site, truth, sensor and filter specification, aiding, run sizes."""
    s = scenario
    if check_window:
        check_coarse_window(s)
    lat = s.site.latitude_deg * units.DEG
    C_nb = scenario_attitude(s)
    imu_dt = 1.0 / s.imu.rate_hz
    step_dt = 1.0 / s.ins.output_rate_hz
    mag_kw = {}
    if s.magnetometer.enabled:
        mag_kw = magnetometer_plan(s)
    psi0 = (None if s.ins.initial_misalignment_deg is None
            else np.asarray(s.ins.initial_misalignment_deg, float) * units.DEG)
    mag_e = mag_kw.get("mag_errors")
    layout = layout_for(s.filter.second_order, s.filter.estimate_scale_factors,
                        s.filter.bias_model == "turn_on_plus_instability", s.filter.estimate_misalignment,
                        s.filter.estimate_k2,
                        declination=mag_e is not None and mag_e.declination_sigma_rad > 0,
                        hard_iron=s.mag_hard_iron_states, centre_axes=centre_axes(s))
    spec = spec_from_config(s.imu, imu_dt)
    gyro_noise, accel_noise = white_sigmas(s, spec)
    model = _process_model(s, spec, layout, C_nb, lat, step_dt)
    qd = np.zeros(layout.n)
    qd[:LAYOUT.n] = _sigmas_si(s.filter.qd)          # c: a random constant
    if layout.has(ACCEL_INSTABILITY):                # the exact AR(1) of each instability state
        qd[layout.gauss_markov] = np.sqrt(instability_variance(spec) * -np.expm1(-2.0 * model["bias_rate_rps"]
                                                                                 * step_dt))
    if model["Qd_full"] is not None:
        qd = np.sqrt(np.diag(model["Qd_full"]))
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
        n_coarse=coarse_window_samples(s),
        n_steps=int(round(s.duration_s * s.ins.output_rate_hz)),
        record_every=s.output.record_every,
        accel_bias_body=np.asarray(s.imu.accel_bias_mg, float) * units.MILLI_G,
        gyro_drift_body=np.asarray(s.imu.gyro_drift_dph, float) * units.DEG_PER_HOUR,
        accel_noise_mps2=accel_noise,
        gyro_noise_rps=gyro_noise,
        initial_misalignment_rad=psi0,
        P0=initial_covariance(s, layout, C_nb.T, spec),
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
        reset_covariance=s.filter.reset_covariance,
        sensor_spec=spec,
        **model,
        **mag_kw,
        motion=motion_profile(s, step_dt),
        base_motion=base_motion_spec(s),
    )


def white_sigmas(s: Scenario, spec: SensorSpec) -> tuple[np.ndarray, np.ndarray]:
    """σ per sample of the white gyro (rad/s) and accelerometer (m/s²) noise: the per-sample keys
    as given (bit for bit the original computation), else N/√T of the densities of ``spec`` (the
    plan's, built once)."""
    T = 1.0 / s.imu.rate_hz
    g, a = s.imu.gyro_noise_per_sample_dph, s.imu.accel_noise_per_sample_mg
    white = spec.white_sigma(T)
    gyro = white[0:3] if g is None else np.asarray(g, float) * units.DEG_PER_HOUR
    accel = white[3:6] if a is None else np.asarray(a, float) * units.MILLI_G
    return gyro, accel


def _process_model(s: Scenario, spec: SensorSpec, layout: StateLayout, C_ned_from_body: np.ndarray, lat: float,
                   step_dt: float) -> dict:
    """``Qd_full`` (``qd: from_imu``) and ``bias_rate_rps`` (``bias_model: gauss_markov``); both
    None for the original typed diagonal Q_d and random-constant sensor states.

    Q_d is evaluated at the scenario's attitude, the filter's nominal one: it depends on the
    attitude only through unequal per-axis densities and the O(T²) bias-to-velocity terms, and
    the INS attitude differs from it by the alignment error (< 1°). States beyond the 12 (c)
    are random constants without driving noise: their rows of Q_d are zero.
    """

    gm = s.filter.bias_model in GAUSS_MARKOV_MODELS
    rates = bias_rates_rps(spec, s.filter.bias_model) if gm else None
    Qd = None
    if s.filter.qd.from_ == "imu":
        Qd = spec_process_noise(s, spec, layout, C_ned_from_body, step_dt, rates)
    return {"Qd_full": Qd, "bias_rate_rps": rates}


def spec_process_noise(s: Scenario, spec: SensorSpec, layout: StateLayout, C_ned_from_body: np.ndarray,
                       step_dt: float, rates) -> np.ndarray:
    """Q_d (n×n) of ``qd: from_imu`` for a filter at the attitude ``C_ned_from_body`` (3, 3): Van Loan
    of F with the model's −1/τ terms and the spec's densities (:func:`insalign.physics.imu_spec.process_noise`)."""
    lat = s.site.latitude_deg * units.DEG
    w_ned, g_ned = earth.earth_rate_ned(lat), earth.gravity_ned(lat, s.site.height_m)
    if layout.has(ACCEL_INSTABILITY):        # the whole layout: the instability couples into ΔV, ψ
        F = system_matrix(w_ned, g_ned, C_ned_from_body, layout, bias_rate_rps=rates)
        return process_noise(spec, F, C_ned_from_body, step_dt, s.filter.bias_model, layout.gauss_markov)
    F = system_matrix(w_ned, g_ned, C_ned_from_body, bias_rate_rps=rates)
    Qd = np.zeros((layout.n, layout.n))
    Qd[:LAYOUT.n, :LAYOUT.n] = process_noise(spec, F, C_ned_from_body, step_dt, s.filter.bias_model)
    return Qd


def _bias_sigmas_from_imu(s: Scenario, C_bn: np.ndarray, spec: SensorSpec) -> np.ndarray:
    """σ of [∇, ε] (..., 6) from the IMU spec for a filter at the attitude(s) C_bn (..., 3, 3):
    the second moment of each channel's constant error, with the scale factor acting on what
    the sensor senses at that attitude (:meth:`SensorSpec.sensor_error_variance`)."""
    lat = s.site.latitude_deg * units.DEG
    sensed = np.concatenate([C_bn @ earth.earth_rate_ned(lat), C_bn @ -earth.gravity_ned(lat, s.site.height_m)],
                            axis=-1)
    var = spec.sensor_error_variance(sensed)                       # [gyro | accel] order
    return np.sqrt(np.concatenate([var[..., 3:6], var[..., 0:3]], axis=-1))


def initial_covariance(s: Scenario, layout: StateLayout, C_body_from_ned: np.ndarray, spec: SensorSpec) -> np.ndarray:
    """P(0) (..., n, n): diagonal from ``filter.p0``, or joint from the linearised TRIAD map
    (``from: triad``) evaluated at the attitude(s) ``C_body_from_ned`` (..., 3, 3); the σ of
    ∇ and ε from ``filter.p0`` or (``biases: from_imu``) from the IMU spec at that attitude."""
    C_bn = np.asarray(C_body_from_ned, float)
    sig = _sigmas_si(s.filter.p0)
    lat = s.site.latitude_deg * units.DEG
    g_ned = earth.gravity_ned(lat, s.site.height_m)
    P = np.zeros(C_bn.shape[:-2] + (layout.n, layout.n))
    gm_var = None
    if layout.has(ACCEL_INSTABILITY):               # σ_GM² in state order [accel | gyro]
        gm_var = instability_variance(spec)
    if s.filter.p0.biases == "from_imu":        # σ per attitude: (..., 12); with the instability in it
        sig = np.concatenate([np.broadcast_to(sig[:6], C_bn.shape[:-2] + (6,)), _bias_sigmas_from_imu(s, C_bn, spec)],
                             axis=-1)
    elif gm_var is not None:                    # the given σ are the turn-on bias's: TRIAD sees the sum
        sig = sig.copy()
        sig[6:12] = np.sqrt(sig[6:12] ** 2 + gm_var)
    if s.filter.p0.from_ == "diagonal":
        if sig.ndim == 1:
            P[..., :LAYOUT.n, :LAYOUT.n] = np.diag(sig**2)
        else:
            i = np.arange(LAYOUT.n)
            P[..., i, i] = sig**2
    else:
        gyro_noise, accel_noise = white_sigmas(s, spec)
        J_f, J_w = error_jacobians(C_bn, g_ned, earth.earth_rate_ned(lat))
        n_window = coarse_window_samples(s)
        noise = None
        if s.ins.alignment == "inertial_frame":
            J_f, J_w, noise = inertial_frame_map(s, J_f, J_w, gyro_noise, accel_noise)
        if sig.ndim == 1:
            P[..., :LAYOUT.n, :LAYOUT.n] = triad_covariance(
                J_f, J_w, bias_var=sig[BIAS] ** 2, drift_var=sig[DRIFT] ** 2,
                accel_noise_var=accel_noise ** 2, gyro_noise_var=gyro_noise ** 2,
                n_window=n_window, velocity_var=sig[0:3] ** 2, noise_psi=noise)
        else:                                    # per-attitude bias σ: one TRIAD map each
            for idx in np.ndindex(C_bn.shape[:-2]):
                P[idx + (slice(0, LAYOUT.n), slice(0, LAYOUT.n))] = triad_covariance(
                    J_f[idx], J_w[idx], bias_var=sig[idx][BIAS] ** 2, drift_var=sig[idx][DRIFT] ** 2,
                    accel_noise_var=accel_noise ** 2, gyro_noise_var=gyro_noise ** 2,
                    n_window=n_window, velocity_var=sig[idx][0:3] ** 2, noise_psi=noise)
    if layout.has(ACCEL_SCALE):
        # scale factors: random constants; TRIAD sees s ⊙ (true value) as more bias, so with
        # p0: triad ψ0 gains J_f diag(f_b) s_a + J_w diag(ω_b) s_g (at this attitude)
        p0 = s.filter.p0
        Sa = np.diag((np.asarray(p0.accel_scale_factor_ppm, float) * 1e-6) ** 2)
        Sg = np.diag((np.asarray(p0.gyro_scale_factor_ppm, float) * 1e-6) ** 2)
        sa, sg = layout.slice(ACCEL_SCALE), layout.slice(GYRO_SCALE)
        P[..., sa, sa] = Sa
        P[..., sg, sg] = Sg
        if s.filter.p0.from_ != "diagonal":
            f_b = C_bn @ -g_ned
            w_b = C_bn @ earth.earth_rate_ned(lat)
            A_f, A_w = J_f * f_b[..., None, :], J_w * w_b[..., None, :]      # J diag(v)
            P[..., PSI, PSI] += (A_f @ Sa @ np.swapaxes(A_f, -1, -2) + A_w @ Sg @ np.swapaxes(A_w, -1, -2))
            P[..., PSI, sa] = A_f @ Sa
            P[..., PSI, sg] = A_w @ Sg
            P[..., sa, PSI] = np.swapaxes(P[..., PSI, sa], -1, -2)
            P[..., sg, PSI] = np.swapaxes(P[..., PSI, sg], -1, -2)
    if len(sensed_terms(layout)):
        _calibration_term_covariance(P, s, spec, layout, C_bn, g_ned, lat,
                                     None if s.filter.p0.from_ == "diagonal" else (J_f, J_w))
    bm = base_motion_spec(s)
    if bm is not None:
        # the INS starts at rest but the IMU moves: its velocity then is part of the velocity error
        C_nb = np.swapaxes(C_bn, -1, -2)
        var = bm.centre_velocity_variance(s.attitude.yaw_deg * units.DEG) + bm.lever_arm_velocity_variance(C_nb)
        i = np.arange(3)
        P[..., i, i] += var
        if layout.centre_axes:
            centre_prior(P, s, layout, bm)
    if gm_var is not None:
        P = split_instability(P, layout, gm_var)
    var, _, cov = magnetometer_prior(s, layout)           # δD, hard iron: independent of the rest
    P[..., list(var), list(var)] = list(var.values())
    if cov is not None:
        P[..., layout.slice(HARD_IRON), layout.slice(HARD_IRON)] = cov
    if layout.has(SECOND_ORDER):
        c = layout.slice(SECOND_ORDER)
        P[..., c, c] = second_order_moments(P[..., PSI, PSI], -g_ned)[1]
    return 0.5 * (P + np.swapaxes(P, -1, -2))        # exactly symmetric (J Σ Jᵀ is to rounding)


def calibration_term_sigmas(s: Scenario, spec: SensorSpec) -> np.ndarray:
    """√diag P(0) (SI) of the misalignment and k₂ states, 12 values ``[m_g xy … zy | m_a yx, zx, zy |
    k₂ x, y, z]``: ``filter.p0``'s keys where given, else the IMU spec's √(fixed² + σ²)."""
    p0 = s.filter.p0
    out = np.concatenate([np.hypot(spec.misalignment, spec.misalignment_sigma), np.hypot(spec.k2, spec.k2_sigma)])
    for key, sl, factor in (("gyro_misalignment_arcsec", slice(0, 6), units.ARCSEC),
                            ("accel_misalignment_arcsec", slice(6, 9), units.ARCSEC),
                            ("accel_k2_ug_per_g2", slice(9, 12), UG_PER_G2)):
        if getattr(p0, key) is not None:
            out[sl] = np.asarray(getattr(p0, key), float) * factor
    return out


def _calibration_term_covariance(P, s: Scenario, spec: SensorSpec, layout: StateLayout, C_bn, g_ned, lat,
                                 jacobians) -> None:
    """The misalignment and k₂ block of P(0) in place: random constants with the σ of
    :func:`calibration_term_sigmas`; with a TRIAD-type P(0) (``jacobians`` = (J_f, J_w)) the coarse
    alignment sees each term's constant at rest (m_ij x_j, k₂_i f_i²) as more bias, so ψ0 gains
    ``J[:, b] x_j^p`` times it (:func:`insalign.physics.error_model.sensed_terms`; as for the scale factors)."""
    sig = calibration_term_sigmas(s, spec)
    var = np.zeros(layout.n)
    for group, first in ((GYRO_MISALIGNMENT, 0), (ACCEL_MISALIGNMENT, 6), (ACCEL_K2, 9)):
        if layout.has(group):
            var[layout.slice(group)] = sig[first:first + group.size] ** 2
    f_b = C_bn @ -g_ned
    w_b = C_bn @ earth.earth_rate_ned(lat)
    for state, base, j, p in sensed_terms(layout):
        v = var[state]
        P[..., state, state] = v
        if jacobians is None:
            continue
        J = jacobians[0][..., :, base] if base < 3 else jacobians[1][..., :, base - 3]
        A = J * ((f_b if base < 3 else w_b)[..., j] ** p)[..., None]          # (..., 3)
        P[..., PSI, PSI] += v * A[..., :, None] * A[..., None, :]
        P[..., PSI, state] = v * A
        P[..., state, PSI] = v * A


def split_instability(P: np.ndarray, layout: StateLayout, gm_var: np.ndarray) -> np.ndarray:
    """P(0) (..., n, n) with the total sensor error b = b₀ + g in the ∇, ε states split into the
    turn-on bias b₀ (there) and the instability g (the instability states, σ_GM² = ``gm_var`` (6,),
    state order): b₀ and g are independent, so with ``r = σ_GM²/Σ_bb`` (Σ_bb the total variance)
    ``g = r b + u``, ``b₀ = (1 − r) b − u``, u ~ N(0, r(1 − r) Σ_bb) independent of everything —
    whatever the coarse alignment correlated with b (ψ through TRIAD) it shares out in proportion."""
    n = layout.n
    b = np.arange(BIAS.start, DRIFT.stop)
    g = np.arange(layout.n)[layout.gauss_markov]
    total = np.diagonal(P, axis1=-2, axis2=-1)[..., b]                     # (..., 6)
    r = gm_var / total
    A = np.broadcast_to(np.eye(n), P.shape).copy()
    A[..., b, b] = 1.0 - r
    A[..., g, g] = 0.0
    A[..., g, b] = r
    Bu = np.zeros(P.shape[:-1] + (6,))
    Bu[..., b, np.arange(6)] = -1.0
    Bu[..., g, np.arange(6)] = 1.0
    U = (r * (1.0 - r) * total)[..., None, :] * Bu                            # B diag(var_u)
    return A @ P @ np.swapaxes(A, -1, -2) + U @ np.swapaxes(Bu, -1, -2)
