"""Inertial sensors from their datasheets: the error model, the presets, the spectral densities,
the Allan-variance theory and the discrete process noise the filter derives from them.

Sensor model per axis (body frame; at rest the true rate ω and specific force f are constant)::

    ω̃ = (1 + s_g) ω + ε0 + ε_GM(t) + ε_RW(t) + n_g         (gyro, rad/s)
    f̃ = (1 + s_a) f + ∇0 + ∇_GM(t) + ∇_RW(t) + n_a         (accelerometer, m/s²)

* ``n``: white noise of spectral density N² (angle / velocity random walk, ARW / VRW);
  sampled at the IMU period T it is a white sequence of σ = N/√T per sample.
* ``ε0``/``∇0``: turn-on bias — fixed (``imu.gyro_drift_dph``) plus, in drawn-truth mode, a
  Gaussian draw per run of σ = the turn-on repeatability (``imu.gyro_drift_sigma_dph``).
* ``_GM``: bias instability as a first-order Gauss–Markov process ``ḃ = −b/τ_c + w``,
  stationary variance σ_GM², driving density q = 2σ_GM²/τ_c. Simulated as the exact AR(1) at
  the IMU rate, ``b_{k+1} = φ b_k + σ_GM √(1 − φ²) w_k``, ``φ = e^{−T/τ_c}``, started from its
  stationary distribution.
* ``_RW``: rate random walk (RRW) ``ḃ = w``, density K², started at 0.
* ``s``: scale-factor error (fixed, plus a draw per run). At rest it adds the constant ``s ⊙ ω``
  (``s ⊙ f``) — to the filter indistinguishable from a bias; the recorded truth of the bias
  states is therefore the *effective* bias ``b + s ⊙ f`` (``ε + s ⊙ ω``).

Allan variance of each term (IEEE Std 952-1997, Annex C; El-Sheimy, Hou & Niu, IEEE TIM 57(1),
2008, "Analysis and modeling of inertial sensors using Allan variance")::

    white:  N²/τ          RRW:  K² τ/3
    GM:     (2 σ² τ_c/τ) [1 − (τ_c/2τ)(3 − 4 e^{−τ/τ_c} + e^{−2τ/τ_c})]

**The bias-instability ↔ σ_GM convention.** A datasheet's "bias instability" B is the IEEE 952
coefficient of the flicker floor, whose Allan deviation is ``√(2 ln 2/π) B = 0.664 B``. A
first-order GM has no floor but a bump: its Allan deviation peaks at ``τ = 1.893 τ_c`` with the
value ``0.6174 σ_GM`` (:data:`GM_PEAK_TAU_RATIO`, :data:`GM_PEAK_RATIO`, computed from the formula
above). insalign chooses σ_GM so that the bump's peak equals the floor:
``σ_GM = (0.664/0.6174) B = 1.076 B`` (:func:`gm_sigma_from_bias_instability`). A datasheet
that quotes the raw minimum of its Allan curve instead of B: enter ``minimum / 0.664``.

The presets (:data:`PRESETS`) are documented sets of such values per datasheet class
(``docs/imu-model.md``). Everything here is SI: N in rad/√s and (m/s)/√s, K in rad/s/√s and
(m/s²)/√s, σ_GM in rad/s and m/s².
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from insalign.core import units
from insalign.core.states import calibration_pairs
from insalign.physics.calibration import UG_PER_G2

#: Allan deviation of the flicker floor per unit bias-instability coefficient B: √(2 ln 2 / π).
FLICKER_FLOOR = math.sqrt(2.0 * math.log(2.0) / math.pi)


def gm_allan_variance(sigma, tau_c, tau):
    """Allan variance of a first-order Gauss–Markov rate of stationary σ and correlation time
    τ_c at averaging times τ (any consistent units; σ² units returned)."""
    sigma, tau_c, tau = np.asarray(sigma, float), np.asarray(tau_c, float), np.asarray(tau, float)
    x = tau / tau_c
    with np.errstate(over="ignore", invalid="ignore"):
        # the series x²/3 − x³/4 avoids the cancellation of the bracket for τ ≪ τ_c
        small = x < 1e-3
        bracket = np.where(small, x * x / 3.0 - x**3 / 4.0,
                           1.0 - (3.0 - 4.0 * np.exp(-x) + np.exp(-2.0 * x)) / (2.0 * np.where(small, 1.0, x)))
        return np.where(np.isfinite(tau_c), 2.0 * sigma**2 * tau_c / tau * bracket, 0.0)


#: τ/τ_c at the peak of a Gauss–Markov Allan deviation, and the peak value / σ_GM: the maximum of
#: :func:`gm_allan_variance` (σ = τ_c = 1), found numerically (checked in tests/test_imu_spec.py;
#: literal here so that importing the module does not import scipy.optimize).
GM_PEAK_TAU_RATIO = 1.892617680884225
GM_PEAK_RATIO = 0.6173642831444407


def gm_sigma_from_bias_instability(b):
    """σ_GM of the Gauss–Markov process whose Allan-deviation peak equals the flicker floor
    0.664 B of the bias-instability coefficient B (same units as B)."""
    return np.asarray(b, float) * (FLICKER_FLOOR / GM_PEAK_RATIO)


# --- unit conversions at the edge --------------------------------------------------------------

#: deg/√h → rad/√s (ARW)
DEG_RTHR = units.DEG / math.sqrt(units.HOUR)
#: (m/s)/√h → (m/s)/√s (VRW)
MPS_RTHR = 1.0 / math.sqrt(units.HOUR)
#: (deg/h)/√h → (rad/s)/√s (gyro RRW)
DPH_RTHR = units.DEG_PER_HOUR / math.sqrt(units.HOUR)
#: (m/s²)/√h → (m/s²)/√s (accelerometer RRW)
MPS2_RTHR = 1.0 / math.sqrt(units.HOUR)
#: ppm → 1
PPM = 1e-6


@dataclass(frozen=True)
class SensorSpec:
    """A resolved IMU error model in SI, per channel in the IMU sample order
    ``[gyro x, y, z | accel x, y, z]`` (rad/s first, then m/s²); every array is (6,).

    ``white``: N (rad/√s, (m/s)/√s); ``gm_sigma`` σ_GM and ``gm_tau_s`` τ_c (∞: no GM);
    ``rrw``: K; ``turn_on_mean`` / ``turn_on_sigma``: the fixed part and per-run σ of the
    turn-on bias; ``scale_factor`` / ``scale_factor_sigma``: fixed and per-run σ (1).

    ``misalignment`` / ``misalignment_sigma`` (9,): the off-diagonal terms ``[M_g xy, xz, yx, yz,
    zx, zy | M_a yx, zx, zy]`` (1, i.e. rad; docs/imu-model.md §1a); ``k2`` / ``k2_sigma`` (3,): the
    accelerometers' k₂ (1/(m/s²)). Zero unless the scenario sets them.
    """

    white: np.ndarray
    gm_sigma: np.ndarray
    gm_tau_s: np.ndarray
    rrw: np.ndarray
    turn_on_mean: np.ndarray
    turn_on_sigma: np.ndarray
    scale_factor: np.ndarray
    scale_factor_sigma: np.ndarray
    misalignment: np.ndarray = field(default_factory=lambda: np.zeros(9))
    misalignment_sigma: np.ndarray = field(default_factory=lambda: np.zeros(9))
    k2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    k2_sigma: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def has_calibration_terms(self) -> bool:
        """Axis misalignments or k₂ are set (fixed or drawn): the simulator draws them."""
        return bool(np.any(self.misalignment != 0) or np.any(self.misalignment_sigma > 0) or np.any(self.k2 != 0)
                    or np.any(self.k2_sigma > 0))

    @property
    def has_gm(self) -> bool:
        return bool(np.any((self.gm_sigma > 0) & np.isfinite(self.gm_tau_s)))

    @property
    def has_rrw(self) -> bool:
        return bool(np.any(self.rrw > 0))

    @property
    def varies(self) -> bool:
        """Sensor errors that change during a run (Gauss–Markov or random-walk biases)."""
        return self.has_gm or self.has_rrw

    @property
    def drawn_scale_factor(self) -> bool:
        """Per-run draws of the scale factors, misalignments or k₂."""
        return bool(np.any(self.scale_factor_sigma > 0) or np.any(self.misalignment_sigma > 0)
                    or np.any(self.k2_sigma > 0))

    def gm_phi(self, T: float) -> np.ndarray:
        """AR(1) coefficient e^{−T/τ_c} per channel (1 where there is no GM)."""
        return np.exp(-T / self.gm_tau_s)

    def white_sigma(self, T: float) -> np.ndarray:
        """σ per sample of the white noise, N/√T (rad/s, m/s²)."""
        return self.white / math.sqrt(T)

    def allan_variance(self, tau) -> np.ndarray:
        """Theoretical Allan variance of the *rate* (ω̃, f̃) at averaging times τ (s): (len τ, 6)."""
        tau = np.atleast_1d(np.asarray(tau, float))[:, None]
        return self.white**2 / tau + self.rrw**2 * tau / 3.0 + gm_allan_variance(self.gm_sigma, self.gm_tau_s, tau)

    def allan_deviation(self, tau) -> np.ndarray:
        return np.sqrt(self.allan_variance(tau))

    def gm_peak_tau_s(self) -> np.ndarray:
        """τ of each channel's Gauss–Markov bump (NaN without GM)."""
        return np.where(np.isfinite(self.gm_tau_s) & (self.gm_sigma > 0), GM_PEAK_TAU_RATIO * self.gm_tau_s, np.nan)

    def sensor_error_variance(self, true_rate: np.ndarray) -> np.ndarray:
        """Second moment at t = 0 of each channel's total constant error about 0 (what a
        zero-mean prior must cover): ``μ² + σ_0² + σ_GM² + (s² + σ_s²) x²`` for the true sensed
        value x (6,) (rad/s, m/s²). The RRW starts at zero."""
        x = np.asarray(true_rate, float)
        out = (self.turn_on_mean**2 + self.turn_on_sigma**2 + np.where(np.isfinite(self.gm_tau_s),
               self.gm_sigma**2, 0.0) + (self.scale_factor**2 + self.scale_factor_sigma**2) * x**2)
        if self.has_calibration_terms:     # + Σ_j m_ij² x_j² and k₂² f⁴ (independent terms)
            m2 = self.misalignment**2 + self.misalignment_sigma**2
            out = out.copy()
            for k, (row, col) in enumerate(calibration_pairs()):
                out[..., row] += m2[k] * x[..., col] ** 2
            out[..., 3:6] += (self.k2**2 + self.k2_sigma**2) * x[..., 3:6] ** 4
        return out


def spec_from_config(imu, T: float) -> SensorSpec:
    """The :class:`SensorSpec` of a validated ``imu`` section (:class:`insalign.scenario.config.Imu`),
    sampled at the period T (s): engineer units → SI."""
    def v(x, factor, default=0.0):
        return np.full(3, default) if x is None else np.asarray(x, float) * factor

    white_g = (v(imu.gyro_arw_deg_rthr, DEG_RTHR) if imu.gyro_arw_deg_rthr is not None
               else v(imu.gyro_noise_per_sample_dph, units.DEG_PER_HOUR) * math.sqrt(T))
    white_a = (v(imu.accel_vrw_mps_rthr, MPS_RTHR) if imu.accel_vrw_mps_rthr is not None
               else v(imu.accel_noise_per_sample_mg, units.MILLI_G) * math.sqrt(T))
    gm_g = gm_sigma_from_bias_instability(v(imu.gyro_bias_instability_dph, units.DEG_PER_HOUR))
    gm_a = gm_sigma_from_bias_instability(v(imu.accel_bias_instability_mg, units.MILLI_G))
    tau_g = v(imu.gyro_bias_correlation_s, 1.0, math.inf)
    tau_a = v(imu.accel_bias_correlation_s, 1.0, math.inf)
    return SensorSpec(
        white=np.concatenate([white_g, white_a]),
        gm_sigma=np.concatenate([gm_g, gm_a]),
        gm_tau_s=np.concatenate([tau_g, tau_a]),
        rrw=np.concatenate([v(imu.gyro_rrw_dph_rthr, DPH_RTHR), v(imu.accel_rrw_mps2_rthr, MPS2_RTHR)]),
        turn_on_mean=np.concatenate([v(imu.gyro_drift_dph, units.DEG_PER_HOUR), v(imu.accel_bias_mg, units.MILLI_G)]),
        turn_on_sigma=np.concatenate([v(imu.gyro_drift_sigma_dph, units.DEG_PER_HOUR),
                                      v(imu.accel_bias_sigma_mg, units.MILLI_G)]),
        scale_factor=np.concatenate([v(imu.gyro_scale_factor_ppm, PPM), v(imu.accel_scale_factor_ppm, PPM)]),
        scale_factor_sigma=np.concatenate([v(imu.gyro_scale_factor_sigma_ppm, PPM),
                                           v(imu.accel_scale_factor_sigma_ppm, PPM)]),
        misalignment=np.concatenate([np.asarray(imu.gyro_misalignment_arcsec, float) * units.ARCSEC,
                                     v(imu.accel_misalignment_arcsec, units.ARCSEC)]),
        misalignment_sigma=np.concatenate([np.zeros(6) if imu.gyro_misalignment_sigma_arcsec is None else
                                           np.asarray(imu.gyro_misalignment_sigma_arcsec, float) * units.ARCSEC,
                                           v(imu.accel_misalignment_sigma_arcsec, units.ARCSEC)]),
        k2=v(imu.accel_k2_ug_per_g2, UG_PER_G2),
        k2_sigma=v(imu.accel_k2_sigma_ug_per_g2, UG_PER_G2),
    )


# --- presets -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Preset:
    """A datasheet class: the ``imu`` keys it sets (engineer units) and where the numbers come from."""

    name: str
    datasheet_class: str
    keys: dict


#: Typical values per datasheet class (1σ; per axis). Turn-on biases and scale factors are drawn
#: per run (σ = repeatability, fixed part 0); see docs/imu-model.md for the sources.
PRESETS = {p.name: p for p in (
    Preset("consumer-mems",
           "consumer MEMS 6-axis IMU (smartphone/wearable parts: TDK InvenSense ICM-42688-P, "
           "Bosch BMI088/BMI270, ST LSM6DSO class)",
           {"gyro_arw_deg_rthr": 0.3, "accel_vrw_mps_rthr": 0.06,
            "gyro_bias_instability_dph": 5.0, "gyro_bias_correlation_s": 30.0,
            "accel_bias_instability_mg": 0.05, "accel_bias_correlation_s": 30.0,
            "gyro_rrw_dph_rthr": 10.0, "accel_rrw_mps2_rthr": 2e-3,
            "gyro_drift_dph": 0.0, "gyro_drift_sigma_dph": 360.0,
            "accel_bias_mg": 0.0, "accel_bias_sigma_mg": 20.0,
            "gyro_scale_factor_ppm": 0.0, "gyro_scale_factor_sigma_ppm": 5000.0,
            "accel_scale_factor_ppm": 0.0, "accel_scale_factor_sigma_ppm": 5000.0}),
    Preset("industrial-mems",
           "industrial MEMS IMU (Analog Devices ADIS16470/ADIS16500, Murata SCHA63T, Xsens MTi class)",
           {"gyro_arw_deg_rthr": 0.2, "accel_vrw_mps_rthr": 0.03,
            "gyro_bias_instability_dph": 3.0, "gyro_bias_correlation_s": 60.0,
            "accel_bias_instability_mg": 0.02, "accel_bias_correlation_s": 60.0,
            "gyro_rrw_dph_rthr": 3.0, "accel_rrw_mps2_rthr": 5e-4,
            "gyro_drift_dph": 0.0, "gyro_drift_sigma_dph": 30.0,
            "accel_bias_mg": 0.0, "accel_bias_sigma_mg": 2.0,
            "gyro_scale_factor_ppm": 0.0, "gyro_scale_factor_sigma_ppm": 1000.0,
            "accel_scale_factor_ppm": 0.0, "accel_scale_factor_sigma_ppm": 1000.0}),
    Preset("tactical",
           "tactical-grade IMU (Honeywell HG1700/HG1930, Sensonor STIM300, KVH 1750 class: "
           "FOG/RLG or high-end MEMS gyros, 1 °/h)",
           {"gyro_arw_deg_rthr": 0.1, "accel_vrw_mps_rthr": 0.03,
            "gyro_bias_instability_dph": 0.5, "gyro_bias_correlation_s": 100.0,
            "accel_bias_instability_mg": 0.05, "accel_bias_correlation_s": 100.0,
            "gyro_rrw_dph_rthr": 0.05, "accel_rrw_mps2_rthr": 0.0,
            "gyro_drift_dph": 0.0, "gyro_drift_sigma_dph": 1.0,
            "accel_bias_mg": 0.0, "accel_bias_sigma_mg": 1.0,
            "gyro_scale_factor_ppm": 0.0, "gyro_scale_factor_sigma_ppm": 150.0,
            "accel_scale_factor_ppm": 0.0, "accel_scale_factor_sigma_ppm": 300.0}),
    Preset("navigation",
           "navigation-grade IMU (Honeywell HG9900, Northrop Grumman LN-100, Safran/iXblue "
           "RLG/FOG class: 1 nmi/h, 0.003 °/h)",
           {"gyro_arw_deg_rthr": 0.002, "accel_vrw_mps_rthr": 0.002,
            "gyro_bias_instability_dph": 0.003, "gyro_bias_correlation_s": 300.0,
            "accel_bias_instability_mg": 0.005, "accel_bias_correlation_s": 300.0,
            "gyro_rrw_dph_rthr": 0.0, "accel_rrw_mps2_rthr": 0.0,
            "gyro_drift_dph": 0.0, "gyro_drift_sigma_dph": 0.005,
            "accel_bias_mg": 0.0, "accel_bias_sigma_mg": 0.025,
            "gyro_scale_factor_ppm": 0.0, "gyro_scale_factor_sigma_ppm": 5.0,
            "accel_scale_factor_ppm": 0.0, "accel_scale_factor_sigma_ppm": 100.0}),
)}
PRESET_NAMES = tuple(PRESETS)


# --- the filter's process model ----------------------------------------------------------------

def van_loan(F: np.ndarray, Qc: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of ``ẋ = F x + w``, E[w wᵀ] = Qc δ(t), over T (Van Loan, IEEE TAC 23(3),
    1978): with ``E = expm([[−F, Qc], [0, Fᵀ]] T)``, ``Φ = E22ᵀ`` and
    ``Q_d = ∫_0^T e^{F s} Qc e^{Fᵀ s} ds = Φ E12``. Returns (Φ, Q_d), Q_d symmetrised."""
    n = F.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F
    M[:n, n:] = Qc
    M[n:, n:] = F.T
    E = expm(M * T)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


#: The sensor-state models of ``filter.bias_model`` whose Gauss–Markov part is a state (the rates of
#: :func:`bias_rates_rps` are then not zero).
GAUSS_MARKOV_MODELS = ("gauss_markov", "turn_on_plus_instability")


def bias_rates_rps(spec: SensorSpec, model: str) -> np.ndarray:
    """1/τ_c of the filter's Gauss–Markov sensor states in *state* order ``[x, y, z (accel) | x, y,
    z (gyro)]`` (1/s): those of ∇, ε with ``gauss_markov``, of the instability states beside them
    with ``turn_on_plus_instability``; 0 for ``random_constant`` (and for channels without a
    Gauss–Markov term)."""
    gm = model in GAUSS_MARKOV_MODELS
    rate = np.where(np.isfinite(spec.gm_tau_s), 1.0 / spec.gm_tau_s, 0.0) if gm else np.zeros(6)
    return np.concatenate([rate[3:6], rate[0:3]])


def instability_variance(spec: SensorSpec) -> np.ndarray:
    """σ_GM² (SI²) per channel in state order ``[accel | gyro]``: the stationary variance of the
    Gauss–Markov bias instability (0 where there is none)."""
    v = np.where(np.isfinite(spec.gm_tau_s), spec.gm_sigma**2, 0.0)
    return np.concatenate([v[3:6], v[0:3]])


def instability_driving_density(spec: SensorSpec) -> np.ndarray:
    """2σ_GM²/τ_c (SI²/s) per channel in state order ``[accel | gyro]``: what keeps a first-order
    Gauss–Markov state at its stationary σ_GM."""
    return 2.0 * instability_variance(spec) * bias_rates_rps(spec, "gauss_markov")


def sensor_driving_density(spec: SensorSpec, model: str) -> np.ndarray:
    """Spectral density of the driving noise of ∇, ε in state order ``[∇ | ε]`` (SI²/s): the rate
    random walk K², plus 2σ_GM²/τ_c for ``gauss_markov`` (a GM plus a random walk in one state is a
    first-order approximation). With ``turn_on_plus_instability`` the instability is a state of its
    own (:func:`instability_driving_density`) and ∇, ε (the turn-on bias) carry the walk alone."""
    q = spec.rrw**2
    q = np.concatenate([q[3:6], q[0:3]])
    if model == "gauss_markov":
        q = q + instability_driving_density(spec)
    return q


def continuous_noise(spec: SensorSpec, C_ned_from_body: np.ndarray, model: str, n: int = 12,
                     instability: slice | None = None) -> np.ndarray:
    """``G Q Gᵀ`` (n×n, state order; the first 12 the assignment's) of the INS error model: the
    white accelerometer and gyro noise enter through ``G = blockdiag(D_p^b, −D_p^b)`` into
    [ΔV̇, ψ̇]; ∇, ε are driven by :func:`sensor_driving_density`, and the instability states at
    ``instability`` (six, ``[accel | gyro]``) by :func:`instability_driving_density`. States past
    the 12 otherwise (c, scale factors) are random constants: zero rows."""
    D = np.asarray(C_ned_from_body, float)
    Q = np.zeros((n, n))
    Q[0:3, 0:3] = D @ np.diag(spec.white[3:6] ** 2) @ D.T
    Q[3:6, 3:6] = D @ np.diag(spec.white[0:3] ** 2) @ D.T
    Q[6:12, 6:12] = np.diag(sensor_driving_density(spec, model))
    if instability is not None:
        Q[instability, instability] = np.diag(instability_driving_density(spec))
    return Q


def process_noise(spec: SensorSpec, F: np.ndarray, C_ned_from_body: np.ndarray, T: float, model: str,
                  instability: slice | None = None) -> np.ndarray:
    """Q_d (n×n, F's size) per filter step T by :func:`van_loan` of F (with the model's −1/τ terms)
    and :func:`continuous_noise` at the attitude ``C_ned_from_body``."""
    return van_loan(F, continuous_noise(spec, C_ned_from_body, model, F.shape[-1], instability), T)[1]
