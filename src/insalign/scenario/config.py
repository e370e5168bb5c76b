"""Scenario files: YAML → validated pydantic model, in the units engineers use.

Long because: it is the scenario file's schema, one pydantic model per section with the rule
and message of each key (the bad-input catalogue's source); splitting it would scatter one contract.

Every numeric field carries its unit in its name (``_deg``, ``_dph`` = deg/h, ``_mg``,
``_mps``, ``_hz``, ``_s``, ``_m``, ``_nT``). Conversion to SI happens once, in
:mod:`insalign.scenario.plan`. Unknown keys are rejected (``extra="forbid"``).
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import stat
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from insalign.core.errors import BadInputError
from insalign.core.files import file_kind

if TYPE_CHECKING:
    from insalign.physics.measurements import HeadingFixSpec

#: Newest scenario format this version reads.
FORMAT_VERSION = 1
#: Largest scenario file, bytes: real ones are a few kB; a huge file would only exhaust memory.
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of a scenario (sections, lists, a vector inside a list): real ones go 4 deep.
MAX_DEPTH = 16
#: Largest root seed: SeedSequence takes any size, but the file stores it as an HDF5 uint64.
MAX_SEED = 2**64 - 1
#: Horizontal field below which a magnetometer gives no heading: the WMM's "blackout zone", nT.
MIN_HORIZONTAL_NT = 2000.0
#: Largest hard iron (fixed or σ) and magnetometer noise, nT: a magnetometer saturates long before 100 µT.
MAX_MAG_NT = 100_000.0
#: Smallest magnetometer noise σ, nT: below it R = σ² heads for a singular S.
MIN_MAG_NOISE_NT = 1e-3
#: Largest soft-iron element (fixed or σ), ppm (50 %).
MAX_SOFT_IRON_PPM = 500_000.0
#: Smallest det(I + S) of a fixed soft iron: near zero the sensor maps the field onto a plane.
MIN_SOFT_IRON_DET = 0.05
#: Largest declination σ, deg: the filter's model is linear in δD (second-order term δD²/2 · H).
MAX_DECLINATION_SIGMA_DEG = 5.0
#: R may not be smaller than this fraction of the prior velocity σ: below ~1e-8 the update
#: P − K S Kᵀ cancels P's velocity variance to rounding and P loses positive definiteness.
MIN_R_TO_PRIOR_SIGMA = 1e-6
#: Largest σ of P(0) or Q_d in any unit: its square (in SI) must not overflow a double.
MAX_SIGMA = 1e150


class ConfigError(BadInputError):
    """A scenario that cannot be used; ``str(err)`` is one line naming the field and the rule."""


def _scalar_to(n: int):
    """A before-validator accepting a scalar (the same value on all ``n`` components) or a list of
    ``n`` numbers.

    YAML 1.1 reads ``1e-6`` (no dot) as a string; such numeric strings are accepted as numbers.
    """
    def widen(v):
        if isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                return v
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return (float(v),) * n
        return v
    return widen


_to_vec3 = _scalar_to(3)

Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_to_vec3)]
NonNegVec3 = Annotated[
    tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]],
    BeforeValidator(_to_vec3),
]


_scalar_to_vec6 = _scalar_to(6)          # the gyro misalignments


Vec6 = Annotated[tuple[float, float, float, float, float, float], BeforeValidator(_scalar_to_vec6)]
NonNegVec6 = Annotated[tuple[(Annotated[float, Field(ge=0)],) * 6], BeforeValidator(_scalar_to_vec6)]


PosVec3 = Annotated[
    tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]],
    BeforeValidator(_to_vec3),
]


class _Strict(BaseModel):
    # NaN or ∞ is never a valid setting; without this `.nan` is told it breaks a bound
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _date_not_number(v):
    """A bare YAML number (``2026``) is not a date; pydantic would read it as a Unix timestamp."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        raise ValueError(f"expects a date YYYY-MM-DD, got the number {v!r}")
    return v


class Site(_Strict):
    """Known position of the stationary vehicle (WGS-84 geodetic) and the date of the run."""

    latitude_deg: float = Field(-23.2, ge=-85.0, le=85.0,
                                description="geodetic latitude; |λ| ≤ 85° (gyrocompassing needs cos λ ≫ 0)")
    longitude_deg: float = Field(-45.86, ge=-180.0, le=360.0)
    height_m: float = Field(600.0, ge=-500.0, le=20000.0, description="height above the ellipsoid")
    date: Annotated[_dt.date, BeforeValidator(_date_not_number)] = Field(
        _dt.date(2026, 12, 1), description="date for the geomagnetic model")


class Attitude(_Strict):
    """True attitude D_b^t: body axes turned from NED by yaw, pitch, roll (3-2-1)."""

    roll_deg: float = Field(2.0, ge=-180.0, le=180.0)
    pitch_deg: float = Field(-3.0, gt=-90.0, lt=90.0)
    yaw_deg: float = Field(60.0, ge=-360.0, le=360.0)


class Imu(_Strict):
    """Inertial sensors: the datasheet error model of :mod:`insalign.physics.imu_spec`.

    Noise either as σ of the white sequence added to each sample (``*_noise_*``, the original
    keys) or as a spectral density (``gyro_arw_deg_rthr``, ``accel_vrw_mps_rthr``); bias
    instability (first-order Gauss–Markov), rate random walk and scale factor are optional.
    ``preset`` fills every key it names unless the key is given explicitly.
    """

    preset: Literal["consumer-mems", "industrial-mems", "tactical", "navigation"] | None = Field(
        None, description="datasheet class whose values fill the keys not given (docs/imu-model.md)")
    rate_hz: float = Field(100.0, gt=0)
    gyro_noise_dph: NonNegVec3 | None = Field(
        None, description="σ of the white rate noise per sample, deg/h (default 0.01 unless gyro_arw_deg_rthr)")
    gyro_drift_dph: Vec3 = (0.01, -0.01, 0.005)
    accel_noise_mg: NonNegVec3 | None = Field(
        None, description="σ of the white specific-force noise per sample, mg (default 0.05 unless accel_vrw)")
    accel_bias_mg: Vec3 = (1.0, -0.5, 0.8)
    accel_bias_sigma_mg: NonNegVec3 | None = Field(
        None, description="draw each run's bias from N(accel_bias_mg, σ²) (drawn-truth mode)")
    gyro_drift_sigma_dph: NonNegVec3 | None = Field(
        None, description="draw each run's drift from N(gyro_drift_dph, σ²) (drawn-truth mode)")
    gyro_arw_deg_rthr: NonNegVec3 | None = Field(None, description="angle random walk N, deg/√h")
    accel_vrw_mps_rthr: NonNegVec3 | None = Field(None, description="velocity random walk N, (m/s)/√h")
    gyro_bias_instability_dph: NonNegVec3 | None = Field(
        None, description="bias-instability coefficient B (IEEE 952), deg/h: Gauss–Markov σ = 1.076 B")
    gyro_bias_correlation_s: PosVec3 | None = Field(None, description="Gauss–Markov correlation time τ_c, s")
    accel_bias_instability_mg: NonNegVec3 | None = Field(None, description="bias-instability coefficient B, mg")
    accel_bias_correlation_s: PosVec3 | None = Field(None, description="Gauss–Markov correlation time τ_c, s")
    gyro_rrw_dph_rthr: NonNegVec3 = Field((0.0,) * 3, description="rate random walk K, (deg/h)/√h")
    accel_rrw_mps2_rthr: NonNegVec3 = Field((0.0,) * 3, description="acceleration random walk K, (m/s²)/√h")
    gyro_scale_factor_ppm: Vec3 = Field((0.0,) * 3, description="fixed scale-factor error, ppm")
    gyro_scale_factor_sigma_ppm: NonNegVec3 | None = Field(None, description="per-run draw N(fixed, σ²), ppm")
    accel_scale_factor_ppm: Vec3 = Field((0.0,) * 3, description="fixed scale-factor error, ppm")
    accel_scale_factor_sigma_ppm: NonNegVec3 | None = Field(None, description="per-run draw N(fixed, σ²), ppm")
    # axis misalignments and k₂ (docs/imu-model.md §1a: M[i, j] = sensor i's sensitivity to axis j;
    # the body frame is the accelerometer triad's, so M_a is lower-triangular)
    gyro_misalignment_arcsec: Vec6 = Field(
        (0.0,) * 6, description="fixed gyro misalignments M_g[i, j], order xy, xz, yx, yz, zx, zy, arcsec")
    gyro_misalignment_sigma_arcsec: NonNegVec6 | None = Field(
        None, description="per-run draw N(fixed, σ²) of each gyro misalignment, arcsec")
    accel_misalignment_arcsec: Vec3 = Field(
        (0.0,) * 3, description="fixed accelerometer misalignments M_a[i, j], order yx, zx, zy, arcsec")
    accel_misalignment_sigma_arcsec: NonNegVec3 | None = Field(
        None, description="per-run draw N(fixed, σ²) of each accelerometer misalignment, arcsec")
    accel_k2_ug_per_g2: Vec3 = Field((0.0,) * 3, description="fixed second-order coefficient k₂ (f̃ += k₂ f²), µg/g²")
    accel_k2_sigma_ug_per_g2: NonNegVec3 | None = Field(None, description="per-run draw N(fixed, σ²) of k₂, µg/g²")
    # raw counts: the exported log's resolution (align imu only; the filter commands refuse them)
    gyro_lsb_dps: float | None = Field(None, gt=0, le=10.0, description="one gyro count, deg/s: align imu rounds "
                                                                        "each sample's mean rate to whole counts")
    accel_lsb_mg: float | None = Field(None, gt=0, le=100.0, description="one accelerometer count, mg: align imu "
                                                                         "rounds each sample's mean specific force")

    #: the per-sample σ the original keys default to (deg/h, mg)
    DEFAULT_GYRO_NOISE_DPH: ClassVar[float] = 0.01
    DEFAULT_ACCEL_NOISE_MG: ClassVar[float] = 0.05

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data):
        """A preset's values under the keys given explicitly; a per-sample noise key given
        explicitly replaces the preset's density of that sensor."""
        if not isinstance(data, dict) or not isinstance(data.get("preset"), str):
            return data
        from insalign.physics.imu_spec import PRESETS  # start-up: scipy.linalg (0.2 s), only with a preset

        preset = PRESETS.get(data["preset"])
        if preset is None:
            return data                                     # the Literal names the choices
        values = dict(preset.keys)
        for legacy, density in (("gyro_noise_dph", "gyro_arw_deg_rthr"), ("accel_noise_mg", "accel_vrw_mps_rthr")):
            if data.get(legacy) is not None:
                values.pop(density, None)
        return {**values, **{k: v for k, v in data.items() if v is not None or k not in values}}

    @field_validator("gyro_drift_dph", "accel_bias_mg")
    @classmethod
    def _small_enough(cls, v, info):
        # beyond 100 deg/h or 100 mg the small-misalignment error model fails within seconds
        if max(abs(x) for x in v) > 100.0:
            unit = "deg/h" if info.field_name == "gyro_drift_dph" else "mg"
            raise ValueError(f"each |value| ≤ 100 {unit} (beyond that the linear error model fails)")
        return v

    #: the largest value of each datasheet key, in its unit: ≈ 10× the consumer-MEMS preset (no
    #: part sold as an IMU is worse; beyond it the small-angle error model fails within the window)
    DATASHEET_BOUNDS: ClassVar[dict[str, tuple[float, str]]] = {
        "gyro_noise_dph": (1e4, "deg/h"), "accel_noise_mg": (100.0, "mg"),
        "gyro_arw_deg_rthr": (10.0, "deg/√h"), "accel_vrw_mps_rthr": (5.0, "(m/s)/√h"),
        "gyro_bias_instability_dph": (1000.0, "deg/h"), "accel_bias_instability_mg": (100.0, "mg"),
        "gyro_rrw_dph_rthr": (1000.0, "(deg/h)/√h"), "accel_rrw_mps2_rthr": (1.0, "(m/s²)/√h"),
        "gyro_drift_sigma_dph": (3600.0, "deg/h"), "accel_bias_sigma_mg": (500.0, "mg"),
        "gyro_scale_factor_sigma_ppm": (1e5, "ppm"), "accel_scale_factor_sigma_ppm": (1e5, "ppm"),
        "gyro_bias_correlation_s": (30 * 86400.0, "s"), "accel_bias_correlation_s": (30 * 86400.0, "s")}

    @field_validator(*DATASHEET_BOUNDS)
    @classmethod
    def _datasheet_bounds(cls, v, info):
        top, unit = cls.DATASHEET_BOUNDS[info.field_name]
        if v is not None and max(v) > top and info.field_name.endswith("_correlation_s"):
            raise ValueError(f"each value ≤ {top:g} s (30 days): a bias correlated for longer is a constant over "
                             "any alignment; give it as the turn-on bias instead")
        if v is not None and max(v) > top:
            raise ValueError(f"each value ≤ {top:g} {unit} (about 10× a consumer-MEMS part; beyond that the "
                             "linear error model fails)")
        return v

    @field_validator("gyro_scale_factor_ppm", "accel_scale_factor_ppm")
    @classmethod
    def _scale_factor_small(cls, v):
        if max(abs(x) for x in v) > 1e5:
            raise ValueError("each |value| ≤ 1e5 ppm (10 %)")
        return v

    #: the largest |value| of the misalignment and k₂ keys (fixed part and σ): 20 000″ ≈ 0.1, the
    #: scale factors' 10 %; 10 000 µg/g² = 10 mg at 1 g (beyond either the linear error model fails)
    CALIBRATION_BOUNDS: ClassVar[dict[str, tuple[float, str]]] = {
        "gyro_misalignment_arcsec": (2e4, "arcsec"), "gyro_misalignment_sigma_arcsec": (2e4, "arcsec"),
        "accel_misalignment_arcsec": (2e4, "arcsec"), "accel_misalignment_sigma_arcsec": (2e4, "arcsec"),
        "accel_k2_ug_per_g2": (1e4, "µg/g²"), "accel_k2_sigma_ug_per_g2": (1e4, "µg/g²")}

    @field_validator(*CALIBRATION_BOUNDS)
    @classmethod
    def _calibration_bounds(cls, v, info):
        top, unit = cls.CALIBRATION_BOUNDS[info.field_name]
        if v is not None and max(abs(x) for x in v) > top:
            raise ValueError(f"each |value| ≤ {top:g} {unit} (≈ 10 % of the sensed value; beyond that the linear "
                             "error model fails)")
        return v

    @property
    def has_misalignment(self) -> bool:
        """The truth has axis misalignments (fixed or drawn)."""
        return bool(any(self.gyro_misalignment_arcsec) or any(self.accel_misalignment_arcsec)
                    or any(self.gyro_misalignment_sigma_arcsec or ())
                    or any(self.accel_misalignment_sigma_arcsec or ()))

    @property
    def has_k2(self) -> bool:
        """The truth has a k₂ term (fixed or drawn)."""
        return bool(any(self.accel_k2_ug_per_g2) or any(self.accel_k2_sigma_ug_per_g2 or ()))

    @model_validator(mode="after")
    def _one_noise_key(self):
        for legacy, density in (("gyro_noise_dph", "gyro_arw_deg_rthr"), ("accel_noise_mg", "accel_vrw_mps_rthr")):
            if getattr(self, legacy) is not None and getattr(self, density) is not None:
                raise ValueError(f"{legacy} and {density} both set the white noise: give one of them")
        for sensor, unit in (("gyro", "dph"), ("accel", "mg")):
            b, tau = getattr(self, f"{sensor}_bias_instability_{unit}"), getattr(self, f"{sensor}_bias_correlation_s")
            if (b is None) != (tau is None):
                raise ValueError(f"{sensor}_bias_instability_{unit} and {sensor}_bias_correlation_s go together "
                                 "(a Gauss–Markov bias needs its σ and its correlation time)")
            # below one sample the process is white noise, not a bias instability (and exp(T/τ_c) of the
            # discretisation overflows once T/τ_c passes ≈ 700)
            if tau is not None and min(tau) < 1.0 / self.rate_hz:
                raise ValueError(f"{sensor}_bias_correlation_s: {min(tau):g} s is shorter than one sample "
                                 f"(1/rate_hz = {1.0 / self.rate_hz:g} s): so short a correlation is white noise, "
                                 f"not a bias instability (put it in the random walk, "
                                 f"{'gyro_arw_deg_rthr' if sensor == 'gyro' else 'accel_vrw_mps_rthr'})")
        return self

    @property
    def gyro_noise_per_sample_dph(self) -> tuple[float, float, float] | None:
        """σ of the white rate noise per sample, deg/h, when given by the per-sample keys (None: ARW)."""
        if self.gyro_arw_deg_rthr is not None:
            return None
        return self.gyro_noise_dph if self.gyro_noise_dph is not None else (self.DEFAULT_GYRO_NOISE_DPH,) * 3

    @property
    def accel_noise_per_sample_mg(self) -> tuple[float, float, float] | None:
        """σ of the white specific-force noise per sample, mg, when given per sample (None: VRW)."""
        if self.accel_vrw_mps_rthr is not None:
            return None
        return self.accel_noise_mg if self.accel_noise_mg is not None else (self.DEFAULT_ACCEL_NOISE_MG,) * 3


class Ins(_Strict):
    """Strapdown INS and its initialisation."""

    output_rate_hz: float = Field(25.0, gt=0)
    triad_window_s: float = Field(10.0, gt=0, le=3600.0)
    alignment: Literal["triad", "inertial_frame", "given"] = Field(
        "triad", description="coarse alignment: auto (the default: chosen from the motion, see alignment_auto), "
                             "TRIAD on window means, the sway-tolerant inertial-frame method on integrated "
                             "increments (physics/inertial_frame.py), or a given ψ0")
    alignment_auto: bool = Field(
        False, description="set when ins.alignment is auto (or not given): the method was chosen from the "
                           "scenario's motion (inertial_frame with sway or rocking, else triad), and align process "
                           "checks the record's TRIAD window for motion and aligns in the inertial frame if it moves")
    coarse_window_s: float = Field(
        120.0, gt=0, le=3600.0, description="window of alignment: inertial_frame, s (the heading needs minutes)")
    velocity_noise_mps: float = Field(
        0.0, ge=0, le=10.0, description="σ of white noise added to the INS velocity the filter measures")
    initial_misalignment_deg: Vec3 | None = Field(
        None, description="ψ0 [N, E, D] of the computed frame; required with alignment: given")

    @model_validator(mode="after")
    def _given_needs_psi0(self):
        if self.alignment == "given" and self.initial_misalignment_deg is None:
            raise ValueError("initial_misalignment_deg is required when alignment is 'given'")
        if self.alignment != "given" and self.initial_misalignment_deg is not None:
            raise ValueError("initial_misalignment_deg is only used with alignment: given")
        if self.initial_misalignment_deg is not None and max(map(abs, self.initial_misalignment_deg)) > 30:
            raise ValueError("initial_misalignment_deg: each component must be within ±30°")
        return self

    @model_validator(mode="after")
    def _coarse_window_long_enough(self):
        if self.alignment == "inertial_frame":
            from insalign.physics.inertial_frame import shortest_window_s  # start-up: only with this alignment

            least = shortest_window_s()
            if self.coarse_window_s < least:
                raise ValueError(f"coarse_window_s: {self.coarse_window_s:g} s is shorter than the {least:g} s the "
                                 "inertial-frame alignment is defined on (one vector a second, 4 of them spent on "
                                 "the base's initial state, 3 left for the attitude)")
        return self


class StateSigmas(_Strict):
    """One standard deviation per state group (scalar or per axis)."""

    velocity_mps: NonNegVec3
    misalignment_deg: NonNegVec3
    accel_bias_mg: NonNegVec3
    gyro_drift_dph: NonNegVec3


class P0Sigmas(StateSigmas):
    """√diag P(0). TRIAD leaves tilt ≈ ∇/g (1 mg → 0.06°) and heading ≈ ε_E/(Ω cos λ).

    ``from: triad`` builds the joint 12×12 P(0) from the linearised TRIAD map instead: the
    misalignment block and its cross-covariances with bias and drift follow from the bias and
    drift σ given here and the window noise; ``misalignment_deg`` is then not used.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True, allow_inf_nan=False)

    #: ``coarse``: the error model of the coarse alignment in use (TRIAD's or the inertial frame's);
    #: ``triad``: the same, for ``ins.alignment: triad`` only (the original spelling)
    from_: Literal["diagonal", "triad", "coarse"] = Field("diagonal", alias="from")
    biases: Literal["given", "from_imu"] = Field(
        "given", description="σ of ∇ and ε: the keys here, or the IMU spec's turn-on, Gauss–Markov and "
                             "scale-factor terms (accel_bias_mg and gyro_drift_dph are then not used)")
    velocity_mps: NonNegVec3 = (1e-3,) * 3
    misalignment_deg: NonNegVec3 = (0.1, 0.1, 0.1)
    accel_bias_mg: NonNegVec3 = (1.0,) * 3
    gyro_drift_dph: NonNegVec3 = (0.01,) * 3
    accel_scale_factor_ppm: NonNegVec3 = Field((100.0,) * 3, description="√diag P(0) of the accelerometer "
                                               "scale factors (filter.estimate_scale_factors), ppm")
    gyro_scale_factor_ppm: NonNegVec3 = Field((100.0,) * 3, description="√diag P(0) of the gyro scale factors, ppm")
    gyro_misalignment_arcsec: NonNegVec6 | None = Field(
        None, description="√diag P(0) of the gyro misalignments (filter.estimate_misalignment), xy xz yx yz zx zy, "
                          "arcsec; default: from imu, √(fixed² + σ²)")
    accel_misalignment_arcsec: NonNegVec3 | None = Field(
        None, description="√diag P(0) of the accelerometer misalignments, yx zx zy, arcsec; default: from imu")
    accel_k2_ug_per_g2: NonNegVec3 | None = Field(
        None, description="√diag P(0) of k₂ (filter.estimate_k2), µg/g²; default: from imu")


class QdSigmas(StateSigmas):
    """√diag Q_d per 25 Hz step: IMU random walk over 4 samples; bias and drift nearly constant.

    ``from: imu`` (or ``qd: from_imu``) derives the full Q_d from the IMU spec instead (Van Loan,
    :func:`insalign.physics.imu_spec.process_noise`); the σ given here are then not used.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True, allow_inf_nan=False)

    from_: Literal["sigmas", "imu"] = Field("sigmas", alias="from")

    velocity_mps: NonNegVec3 = (1e-5,) * 3
    misalignment_deg: NonNegVec3 = (6e-8,) * 3
    accel_bias_mg: NonNegVec3 = (1e-6,) * 3
    gyro_drift_dph: NonNegVec3 = (1e-6,) * 3


def _qd_source(v):
    """``qd: from_imu`` is ``qd: {from: imu}``; any other word is an error."""
    if isinstance(v, str):
        if v == "from_imu":
            return {"from": "imu"}
        raise ValueError(f"expects from_imu or a mapping of σ per state group (got {v!r})")
    return v


class Filter(_Strict):
    """Kalman filter: kind, measurement noise, P(0) and Q_d (σ per 25 Hz step)."""

    kind: Literal["lkf", "ekf"] = "lkf"
    reset: Literal["every_step", "every_n"] = Field(
        "every_step", description="EKF: reset after every update, or after every n-th (reset_every_n)")
    reset_every_n: int = Field(1, ge=1, le=100_000)
    ekf_reset: Literal["consistent", "assignment"] = Field(
        "consistent", description="EKF reset, by name: consistent (the default: velocity_reset: estimate, "
                                  "reset_covariance: none — consistent on static, turntable and moving bases and "
                                  "with a heading error of 10°, where the Jacobian reset is not) "
                                  "or assignment (the assignment's EKF: ZUPT, P unchanged by the reset); "
                                  "velocity_reset and reset_covariance, when given, override it")
    velocity_reset: Literal["zupt", "estimate"] | None = Field(
        None, description="EKF velocity reset: zero the INS velocity (assignment) or subtract ΔV̂ "
                          "(default: from ekf_reset)")
    velocity_sigma_mps: float = Field(1e-5, gt=0, description="σ of the INS-velocity measurement, m/s")
    p0: Annotated[P0Sigmas, BeforeValidator(lambda v: {"from": v} if isinstance(v, str) else v)] = P0Sigmas()
    qd: Annotated[QdSigmas, BeforeValidator(_qd_source)] = QdSigmas()
    bias_model: Literal["random_constant", "gauss_markov", "turn_on_plus_instability"] = Field(
        "random_constant", description="sensor states: random constants; first-order Gauss–Markov with the "
                                       "IMU spec's correlation times (adds −1/τ to F); or turn_on_plus_instability: "
                                       "both, the turn-on bias a random constant and the instability a Gauss–Markov "
                                       "state of its own per axis (6 more states, σ and τ from the IMU spec)")
    reset_covariance: Literal["none", "jacobian"] | None = Field(
        None, description="EKF: after a reset keep P (none, the assignment's), or map it through the reset's "
                          "Jacobian P ← G P Gᵀ: the attitude's I + ½[ψ̂×] and, with velocity_reset: zupt, a "
                          "velocity error that is then exactly zero (the second-order terms are always moved); "
                          "default: from ekf_reset")
    jacobian: Literal["current", "first_estimate"] = Field(
        "current", description="attitude Φ's B(D) is evaluated at: the current INS attitude (assignment) or the "
                               "first estimate (TRIAD) for the whole run (keeps the EKF consistent)")
    second_order: bool = Field(
        False, description="add the states c = ½[Ψ×]²(−g_NED) (c_N, c_E, c_D): the second-order specific-force "
                           "term of a large misalignment, a random constant entering ΔV̇ (the EKF moves it to "
                           "the attitude of each reset)")

    estimate_scale_factors: bool = Field(
        False, description="add the accelerometer and gyro scale-factor states (s_a, s_g; the EKF feeds them back "
                           "into its sensor compensation): observable when the specific force and rate change "
                           "direction in the body (motion.kind: positions)")
    estimate_misalignment: bool = Field(
        False, description="add the gyro (6) and accelerometer (3) axis-misalignment states (needs "
                           "estimate_scale_factors: the diagonal of the same matrices); the EKF feeds them back")
    estimate_k2: bool = Field(
        False, description="add the accelerometers' g² coefficients k₂ (3 states; needs estimate_scale_factors)")

    @model_validator(mode="after")
    def _calibration_states_need_scale_factors(self):
        for key in ("estimate_misalignment", "estimate_k2"):
            if getattr(self, key) and not self.estimate_scale_factors:
                raise ValueError(f"{key} needs estimate_scale_factors: true (the scale factors are "
                                 "the diagonal of the same sensor matrices, fed back with them)")
        return self

    @model_validator(mode="after")
    def _reset_rules(self):
        if self.kind == "lkf" and (self.reset != "every_step" or self.reset_every_n != 1
                                   or self.velocity_reset not in (None, "zupt")
                                   or self.reset_covariance not in (None, "none") or self.ekf_reset != "consistent"):
            raise ValueError("reset, reset_every_n, ekf_reset, velocity_reset and reset_covariance apply only to "
                             "kind: ekf (the LKF never resets)")
        # the reset keys resolved once, here: what ekf_reset names, unless a key is given (the LKF's are inert)
        named = ("estimate", "none") if self.kind == "ekf" and self.ekf_reset == "consistent" else ("zupt", "none")
        if self.velocity_reset is None:
            object.__setattr__(self, "velocity_reset", named[0])
        if self.reset_covariance is None:
            object.__setattr__(self, "reset_covariance", named[1])
        if self.reset == "every_step" and self.reset_every_n != 1:
            raise ValueError("reset_every_n needs reset: every_n")
        return self

    @field_validator("velocity_sigma_mps")
    @classmethod
    def _r_not_huge(cls, v):
        if v > 1e3:
            raise ValueError(f"must be ≤ 1000 m/s (got {v:g}): so uncertain a velocity says nothing about a "
                             "vehicle at rest, and R = σ² overflows beyond 1e154")
        return v

    @model_validator(mode="after")
    def _p0_positive(self):
        groups = ["velocity_mps", "misalignment_deg", "accel_bias_mg", "gyro_drift_dph"]
        if self.estimate_scale_factors:          # states then too: a zero σ makes P(0) singular
            groups += ["accel_scale_factor_ppm", "gyro_scale_factor_ppm"]
        for group in groups:
            if min(getattr(self.p0, group)) <= 0:
                raise ValueError(f"p0.{group}: every σ must be > 0 (P(0) must be positive definite)")
        return self

    @model_validator(mode="after")
    def _sigmas_square(self):
        for name in ("p0", "qd"):
            extra = ("accel_scale_factor_ppm", "gyro_scale_factor_ppm") if name == "p0" else ()
            for group in ("velocity_mps", "misalignment_deg", "accel_bias_mg", "gyro_drift_dph", *extra):
                if max(getattr(getattr(self, name), group)) > MAX_SIGMA:
                    raise ValueError(f"{name}.{group}: every σ must be ≤ {MAX_SIGMA:g} (σ² overflows a double)")
        return self

    @model_validator(mode="after")
    def _r_resolvable(self):
        # the first update meets the prior P(0) + Q_d: R far below it cancels to rounding
        prior = max(*self.p0.velocity_mps, *(self.qd.velocity_mps if self.qd.from_ == "sigmas" else ()))
        floor = MIN_R_TO_PRIOR_SIGMA * prior
        if self.velocity_sigma_mps < floor:
            raise ValueError(
                f"velocity_sigma_mps: {self.velocity_sigma_mps:g} m/s is below {MIN_R_TO_PRIOR_SIGMA:g} × the prior "
                f"velocity σ of {prior:g} m/s: so small an R cancels the covariance update to rounding "
                "(singular S; P loses positive definiteness)")
        return self


class AidingSection(_Strict):
    """A section that switches on an aiding measurement (its row of
    :data:`insalign.physics.measurements.MEASUREMENTS` names the section): ``enabled``, and
    :meth:`si`, the SI record the row's constructor reads (the plan calls it; the plan needs no
    edit for a new measurement)."""

    enabled: bool = False

    def si(self, step_dt_s: float):
        """The measurement's SI record (the filter's step ``step_dt_s``, s, for a rate of its own)."""
        raise NotImplementedError


class Magnetometer(_Strict):
    """Three-axis magnetometer aiding (assignment Part 1 c)."""

    enabled: bool = False
    heading_sigma_deg: float = Field(0.1, gt=0, le=10.0,
                                     description="noise σ as an angle in the local horizontal plane, deg")
    model: Literal["wmm"] = "wmm"
    field_ned_nT: Vec3 | None = Field(None, description="override the model's field, NED nT")

    noise_nT: float | None = Field(None, gt=0, le=MAX_MAG_NT,
                                   description="noise σ per axis, nT (when set, heading_sigma_deg is not used)")
    #: ``assignment``: white noise only (the assignment's model); ``realistic``: the errors below
    model_errors: Literal["assignment", "realistic"] = "assignment"
    declination_sigma_deg: float | Literal["wmm"] | None = Field(
        None, description="σ of the model's declination error (a random constant per run), deg; "
                          "'wmm': the WMM error model at the site (the default with model_errors: realistic)")
    hard_iron_nT: Vec3 = Field((0.0, 0.0, 0.0), description="hard iron, body axes, nT (every run)")
    hard_iron_sigma_nT: float = Field(0.0, ge=0, le=MAX_MAG_NT, description="hard iron σ per axis drawn per run, nT")
    soft_iron_sigma_ppm: float = Field(0.0, ge=0, le=MAX_SOFT_IRON_PPM,
                                       description="σ of each element of S (m = (I + S) m_b) drawn per run, ppm")
    soft_iron_ppm: tuple[tuple[float, float, float], tuple[float, float, float],
                         tuple[float, float, float]] | None = Field(None, description="fixed soft-iron S, ppm (rows)")
    estimate_hard_iron: bool | None = Field(
        None, description="the hard iron (+ the soft iron's constant S m_b at rest) as 3 body states; "
                          "null: whenever either is simulated")

    @field_validator("heading_sigma_deg")
    @classmethod
    def _heading_sigma(cls, v):
        if v < 1e-6:
            raise ValueError(f"must be ≥ 1e-6° (got {v:g}): below that no magnetometer resolves a heading, and "
                             "R = (H σ)² heads for a singular S")
        return v

    @field_validator("noise_nT")
    @classmethod
    def _noise(cls, v):
        if v is not None and v < MIN_MAG_NOISE_NT:
            raise ValueError(f"must be ≥ {MIN_MAG_NOISE_NT:g} nT (got {v:g}): R = σ² heads for a singular S")
        return v

    @field_validator("declination_sigma_deg")
    @classmethod
    def _declination(cls, v):
        if isinstance(v, float) and not 0.0 <= v <= MAX_DECLINATION_SIGMA_DEG:
            raise ValueError(f"must be within [0, {MAX_DECLINATION_SIGMA_DEG:g}]° (got {v:g}): the filter is "
                             "linear in the declination error")
        return v

    @field_validator("hard_iron_nT")
    @classmethod
    def _hard_iron(cls, v):
        if max(abs(x) for x in v) > MAX_MAG_NT:
            raise ValueError(f"each axis must be within ±{MAX_MAG_NT:g} nT (got {list(v)}): a magnetometer "
                             "saturates long before")
        return v

    @field_validator("soft_iron_ppm")
    @classmethod
    def _soft_iron(cls, v):
        if v is None:
            return v
        if max(abs(x) for row in v for x in row) > MAX_SOFT_IRON_PPM:
            raise ValueError(f"each element must be within ±{MAX_SOFT_IRON_PPM:g} ppm")
        a = [[(1.0 if i == j else 0.0) + v[i][j] * 1e-6 for j in range(3)] for i in range(3)]
        det = (a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
               + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]))
        if not det >= MIN_SOFT_IRON_DET:
            raise ValueError(f"I + S is singular or reflecting (det {det:.3g} < {MIN_SOFT_IRON_DET:g}): no "
                             "magnetometer maps the field so")
        return v

    @property
    def realistic(self) -> bool:
        return self.model_errors == "realistic"

    @property
    def iron(self) -> bool:
        """Hard or soft iron is simulated."""
        return (any(self.hard_iron_nT) or self.hard_iron_sigma_nT > 0 or self.soft_iron_sigma_ppm > 0
                or (self.soft_iron_ppm is not None and any(x for row in self.soft_iron_ppm for x in row)))

    @property
    def needs_hard_iron(self) -> bool:
        """A constant body-axes error is simulated: iron, or a declination error (the rotation's
        second-order part δD²/2·H along the horizontal field, ~0.4 nT: far above the long-run mean
        of the noise, which would read it as tilt)."""
        return self.realistic and (self.iron or self.declination_sigma_deg != 0.0)

    @property
    def hard_iron_states(self) -> bool:
        """The filter carries the 3 hard-iron states (``estimate_hard_iron``, null: when needed)."""
        return self.enabled and self.realistic and (self.needs_hard_iron if self.estimate_hard_iron is None
                                                    else self.estimate_hard_iron)

    @model_validator(mode="after")
    def _errors_named(self):
        # values, not presence: a scenario written out with every default (check, design) reads back the same
        given = [k for k, off in (("declination_sigma_deg", None), ("hard_iron_nT", (0.0, 0.0, 0.0)),
                                  ("hard_iron_sigma_nT", 0.0), ("soft_iron_sigma_ppm", 0.0), ("soft_iron_ppm", None),
                                  ("estimate_hard_iron", None)) if getattr(self, k) != off]
        if not self.realistic and given:
            raise ValueError(f"model_errors: assignment is white noise only; {', '.join(given)} needs "
                             "model_errors: realistic")
        if self.estimate_hard_iron is False and self.iron:
            raise ValueError("estimate_hard_iron: false with hard or soft iron simulated: the filter would take a "
                             "constant error of the field for none and be optimistic; leave it out or set true")
        if self.estimate_hard_iron is False and self.needs_hard_iron:
            raise ValueError("estimate_hard_iron: false with a declination error: its rotation's second-order part "
                             "(δD²/2·H, a constant in body axes) would be read as tilt, optimistic; leave it out")
        if self.estimate_hard_iron and not self.needs_hard_iron:
            raise ValueError("estimate_hard_iron: true needs a constant error to carry (hard or soft iron, or a "
                             "declination error)")
        return self


class HeadingFix(AidingSection):
    """An external heading fix: a dual-antenna GNSS heading (baseline along body x) or a
    surveyed mark — the yaw of the body x axis, measured against the INS's."""

    sigma_deg: float = Field(0.1, ge=1e-6, le=30.0, description="σ of the fix the filter assumes (R), deg")
    every_s: float | None = Field(None, gt=0, le=86400.0,
                                  description="one fix every … s (whole filter steps); null: every step")
    noise: Literal["drawn", "none"] = Field("drawn", description="drawn: σ_deg noise on each fix; none: exact")
    max_pitch_deg: float = Field(85.0, gt=0, lt=90.0,
                                 description="no fix while the true |pitch| exceeds it (yaw undefined at 90°), deg")

    def si(self, step_dt_s: float) -> HeadingFixSpec:
        from insalign.physics.measurements import HeadingFixSpec  # start-up: numba, not for a config only checked

        every = 1 if self.every_s is None else max(1, int(round(self.every_s / step_dt_s)))
        sigma = self.sigma_deg * math.pi / 180.0
        return HeadingFixSpec(sigma, sigma if self.noise == "drawn" else 0.0, every,
                              self.max_pitch_deg * math.pi / 180.0)


class MonteCarlo(_Strict):
    """Independent realisations: run r draws only from SeedSequence(seed).spawn(runs)[r]."""

    runs: int = Field(50, ge=1, le=1_000_000)
    seed: int = Field(2019, ge=0, description="root seed, 0 … 2**64 − 1")
    n_jobs: int = Field(-1, description="worker processes; -1 = as many as pay for their start-up, up to all cores")
    batch_size: int | None = Field(None, ge=1, le=100_000,
                                   description="runs advanced in lock-step per task; null = auto")
    backend: Literal["loky", "dask"] = Field("loky", description="local processes, or a Dask cluster")
    scheduler: str | None = Field(None, description="Dask scheduler address, e.g. tcp://host:8786")

    @field_validator("seed")
    @classmethod
    def _seed(cls, v):
        if v > MAX_SEED:
            raise ValueError(f"must be ≤ 2**64 − 1 = {MAX_SEED} (the results file stores it as an HDF5 uint64)")
        return v

    @field_validator("n_jobs")
    @classmethod
    def _n_jobs(cls, v):
        if v == 0 or v < -1:
            raise ValueError("n_jobs must be ≥ 1, or -1 for all cores")
        return v


class Output(_Strict):
    path: str = "results/default.h5"
    record_every: int = Field(1, ge=1, description="store every n-th 25 Hz step (n ≥ 1)")


class Observability(_Strict):
    """``align observability``: attitudes of a multi-position analysis and the horizon of the
    degree-of-observability figure. Angles omitted in a position take the scenario's own
    ``attitude``. No positions: the scenario attitude and the same attitude turned 90° in yaw."""

    positions: list[Attitude] = Field(default_factory=list, max_length=24,
                                      description="true attitudes held in turn (piece-wise constant system)")
    horizon_s: float | None = Field(None, gt=0, le=30 * 86400.0,
                                    description="time for σ(T)/σ(0) and the position dwell; null = duration_s")


class Slew(_Strict):
    """A slew named by its body axis and angle: the rotation from the previous position's attitude
    about the body ``axis`` (right-handed), any angle — a full turn included."""

    axis: Literal["x", "y", "z"]
    angle_deg: float = Field(..., ge=-720.0, le=720.0)

    @field_validator("angle_deg")
    @classmethod
    def _turns(cls, v):
        if v == 0:
            raise ValueError("a slew of 0° is no slew: leave it out")
        return v


class Position(Attitude):
    """An attitude held for ``dwell_s`` seconds (a whole number of navigation steps). Pitch ±90°
    is allowed here (an axis straight up or down, as a calibration sequence needs): the DCM of
    3-2-1 angles is regular there, only roll and yaw are no longer apart (the first position,
    which is also the scenario's attitude, keeps |pitch| < 90°). Roll, like yaw, may go round to
    ±360°: a sequence of turns about x (0, 90, 180, 270, 360) keeps every step ≤ 180°."""

    roll_deg: float = Field(2.0, ge=-360.0, le=360.0)
    pitch_deg: float = Field(-3.0, ge=-90.0, le=90.0)
    dwell_s: float = Field(..., gt=0, le=30 * 86400.0, description="time held at this attitude, s")
    slew: Slew | None = Field(None, description="the slew to this position named by its body axis and angle "
                                                "(instead of, or agreeing with, the angles)")


class Sway(_Strict):
    """Periodic base motion (a ship at its mooring): roll, pitch and yaw about the scenario's
    attitude and a surge/sway/heave of the centre of rotation (:mod:`insalign.physics.base_motion`)."""

    roll_amplitude_deg: float = Field(0.0, ge=0, le=30.0)
    roll_period_s: float = Field(10.0, ge=1.0, le=3600.0)
    pitch_amplitude_deg: float = Field(0.0, ge=0, le=30.0)
    pitch_period_s: float = Field(10.0, ge=1.0, le=3600.0)
    yaw_amplitude_deg: float = Field(0.0, ge=0, le=30.0)
    yaw_period_s: float = Field(10.0, ge=1.0, le=3600.0)
    linear_amplitude_m: NonNegVec3 = Field((0.0, 0.0, 0.0), description="surge, sway, heave amplitude of the centre, m")
    linear_period_s: PosVec3 = Field((10.0, 10.0, 10.0), description="their periods, s (1 … 3600 s)")
    phase: Literal["random", "zero"] = Field("random", description="each sinusoid's phase: drawn per run, or 0")
    #: the JONSWAP spectrum's (γ = 3.3) least-squares fit by Fossen's linear wave-response model
    #: (docs/base-motion.md §4; the Pierson–Moskowitz spectrum's is 0.26)
    DEFAULT_DAMPING: ClassVar[float] = 0.10
    linear_damping_ratio: float = Field(
        DEFAULT_DAMPING, ge=0.0,
        description="relative damping ζ of the centre's surge/sway/heave, a narrow-band random process of "
                    "half-power half-width ≈ ζ/period (0: exact sinusoids; the filter's oscillators then "
                    "carry no process noise)")

    @model_validator(mode="after")
    def _bounded(self):
        if self.linear_damping_ratio > 0.9:     # Φ's closed form is the underdamped one (ζ < 1)
            raise ValueError(f"linear_damping_ratio: {self.linear_damping_ratio:g} is no narrow-band sea motion "
                             "(at most 0.9; fits of sea spectra give 0.1 for JONSWAP, 0.26 for Pierson–Moskowitz)")
        for i, (a, p) in enumerate(zip(self.linear_amplitude_m, self.linear_period_s, strict=True)):
            if a > 100.0:
                raise ValueError(f"linear_amplitude_m.{i}: {a:g} m is not a vehicle at rest (at most 100 m)")
            if p < 1.0:
                raise ValueError(f"linear_period_s.{i}: {p:g} s is shorter than 1 s (vibration, not base motion)")
            if p > 3600.0:      # as the angular periods: slower is a drift of the vehicle, not a sway
                raise ValueError(f"linear_period_s.{i}: {p:g} s is longer than 3600 s (a drift of the vehicle, "
                                 "not a sway)")
        return self


class Disturbance(_Strict):
    """Random rocking (a parked vehicle: engine, people, wind): a band-limited random angular rate
    about each body axis, a random-phase multisine drawn per run."""

    angular_rate_dps: float = Field(..., ge=0, le=10.0, description="RMS angular rate per axis, deg/s")
    bandwidth_hz: float = Field(0.5, gt=0, le=5.0, description="upper frequency of the rocking, Hz")

    #: the largest RMS rocking angle per axis (a sway of the largest amplitude, 30°, has RMS 21°)
    MAX_ANGLE_RMS_DEG: ClassVar[float] = 20.0

    @model_validator(mode="after")
    def _angle_bounded(self):
        from insalign.physics.base_motion import DISTURBANCE_LOW, disturbance_angle_rms_rad  # start-up: numba

        # the slowest component has period 1/(DISTURBANCE_LOW · bandwidth): as the sway's, at most 3600 s
        least = 1.0 / (3600.0 * DISTURBANCE_LOW)
        if self.bandwidth_hz < least:
            raise ValueError(f"bandwidth_hz: {self.bandwidth_hz:g} Hz is below {least:.3g} Hz: its slowest component "
                             f"({DISTURBANCE_LOW:g} × the bandwidth) would have a period over 3600 s (a drift, not "
                             "rocking)")

        rms = math.degrees(disturbance_angle_rms_rad(math.radians(self.angular_rate_dps), self.bandwidth_hz))
        if rms > self.MAX_ANGLE_RMS_DEG:
            raise ValueError(f"angular_rate_dps {self.angular_rate_dps:g} deg/s at bandwidth_hz "
                             f"{self.bandwidth_hz:g} Hz rocks the vehicle by {rms:.3g}° RMS per axis (at most "
                             f"{self.MAX_ANGLE_RMS_DEG:g}°: a parked vehicle, not a tumbling one): lower the rate "
                             "or raise the bandwidth")
        return self


class Poses(_Strict):
    """``motion.kind: poses``: an IMU placed by hand in ``count`` static poses (the first the
    scenario's ``attitude``, the others' up directions covering the sphere, each with a random
    heading: :func:`insalign.physics.motion.cover_sphere`), each held for a dwell drawn uniformly
    in ``dwell_range_s``, joined by hand rotations of ``rotation_s``. The sequence is drawn once
    per scenario seed from its own stream (``poses``, run 0): every run and ``align imu --run``
    see the same poses, as they see the same turntable profile. For ``align imu`` (a log that
    ``align calibrate`` calibrates): ``align run`` refuses it."""

    count: int = Field(30, ge=2, le=200, description="number of static poses")
    dwell_range_s: tuple[float, float] = Field((3.0, 10.0), description="shortest and longest dwell of a pose, s")
    rotation_s: float = Field(2.0, gt=0, le=60.0, description="duration of each hand rotation between poses, s")

    @model_validator(mode="after")
    def _dwell_range(self):
        lo, hi = self.dwell_range_s
        if not 0 < lo <= hi <= 3600.0:
            raise ValueError(f"dwell_range_s: [{lo:g}, {hi:g}]: expected 0 < shortest ≤ longest ≤ 3600 s")
        return self

    def si(self):
        """The SI record the motion reads (:class:`insalign.physics.motion.PosesSpec`)."""
        from insalign.physics.motion import PosesSpec  # start-up: numba, only with poses

        return PosesSpec(int(self.count), (float(self.dwell_range_s[0]), float(self.dwell_range_s[1])),
                         float(self.rotation_s))


class Motion(_Strict):
    """Turntable profile (:mod:`insalign.physics.motion`). ``static``: the scenario ``attitude`` for
    ``duration_s``. ``positions``: the attitudes held in turn, the first one also the TRIAD
    position; between them a slew about the rotation's own axis at no more than
    ``slew_rate_dps``. ``attitude`` is then the first position and ``duration_s`` the profile's
    length (dwells + slews): both are filled in, and must agree if given. ``poses``: a
    hand-placed pose sequence (:class:`Poses`; ``duration_s`` filled in likewise)."""

    kind: Literal["static", "positions", "poses"] = "static"
    # ≥ 0.01 °/s: slower is no turntable move (the Earth turns at 0.0042 °/s), and a slew of 180° then
    # takes days (a rate of 5e-324 divides by zero)
    slew_rate_dps: float = Field(10.0, ge=0.01, le=1000.0, description="largest turntable rate of a slew, deg/s "
                                                                      "(0.01 … 1000)")
    positions: list[Position] = Field(default_factory=list, max_length=24)
    poses: Poses | None = Field(None, description="the hand-placed sequence of kind: poses (default: Poses())")
    sway: Sway | None = Field(None, description="periodic base motion on top of kind: static")
    disturbance: Disturbance | None = Field(None, description="random rocking on top of kind: static")
    lever_arm_m: Vec3 = Field((0.0, 0.0, 0.0), description="the IMU from the centre of rotation, body axes, m")
    centre_model: Literal["oscillator", "white_peak"] = Field(
        "oscillator", description="how the filter models the sway's centre velocity (surge, sway, heave): "
                                  "oscillator states per moving axis, or white noise at its peak square in R")

    @property
    def poses_si(self):
        """The SI record of ``kind: poses`` (:class:`insalign.physics.motion.PosesSpec`)."""
        return (self.poses or Poses()).si()

    @property
    def base_moves(self) -> bool:
        """The base sways or rocks (``sway`` or ``disturbance`` set)."""
        return self.sway is not None or self.disturbance is not None

    @model_validator(mode="after")
    def _positions_given(self):
        if self.kind != "static" and self.base_moves:
            raise ValueError("sway and disturbance apply to kind: static (a turntable on a swaying base is not "
                             "modelled yet)")
        if self.poses is not None and self.kind != "poses":
            raise ValueError("poses apply only to kind: poses")
        if any(abs(x) > 50.0 for x in self.lever_arm_m):
            raise ValueError(f"lever_arm_m: {list(self.lever_arm_m)} m: each component must be within ±50 m")
        if self.kind == "positions" and not self.positions:
            raise ValueError("kind: positions needs at least one entry in positions")
        if self.kind != "positions" and self.positions:
            raise ValueError("positions apply only to kind: positions")
        return self


def _auto_alignment(data):
    """``ins.alignment: auto`` (or absent): the method the scenario's motion needs — the
    inertial-frame alignment on a swaying or rocking base, TRIAD otherwise (and with TRIAD's own
    P(0), ``filter.p0.from: triad``, or a given ψ0) — with ``ins.alignment_auto: true`` saying it
    was chosen (``align process`` then looks at the record itself)."""
    if not isinstance(data, dict):
        return data
    ins = data.get("ins")
    if ins is None:
        ins = {}
    if not isinstance(ins, dict) or ins.get("alignment", "auto") != "auto":
        return data
    motion = data.get("motion") if isinstance(data.get("motion"), dict) else {}
    p0 = ((data.get("filter") or {}).get("p0") or {}) if isinstance(data.get("filter"), dict) else {}
    moves = motion.get("sway") is not None or motion.get("disturbance") is not None
    if ins.get("initial_misalignment_deg") is not None:
        method = "given"
    elif moves and not (isinstance(p0, dict) and p0.get("from") == "triad"):
        method = "inertial_frame"
    else:
        method = "triad"
    return {**data, "ins": {**ins, "alignment": method, "alignment_auto": True}}


def _profile_defaults(data):
    """``motion.kind: positions``: ``attitude`` = the first position and ``duration_s`` = the
    profile's length, filled in when absent (left alone when the input is not yet valid: the
    field validators then say what is wrong)."""
    m = data.get("motion") if isinstance(data, dict) else None
    if isinstance(m, dict) and m.get("kind") == "poses":
        return _poses_defaults(data, m)
    if not (isinstance(m, dict) and m.get("kind") == "positions" and isinstance(m.get("positions"), list)
            and m["positions"]):
        return data
    try:
        from insalign.physics.motion import profile_length_s  # start-up: numba (0.25 s), only with a profile

        first = m["positions"][0]
        att = {k: float(first[k]) for k in ("roll_deg", "pitch_deg", "yaw_deg") if k in first}
        rate = float((data.get("ins") or {}).get("output_rate_hz", Ins.model_fields["output_rate_hz"].default))
        length = profile_length_s(m["positions"], float(m.get("slew_rate_dps", 10.0)), 1.0 / rate)
    except (TypeError, ValueError, KeyError, AttributeError, ArithmeticError):   # e.g. slew_rate_dps: 0
        return data
    out = dict(data)
    if out.get("attitude") is None:
        out["attitude"] = {**Attitude().model_dump(), **att}
    if out.get("duration_s") is None:
        out["duration_s"] = length
    out["_profile_length_s"] = length
    return out


def _check_length(data: dict, length: float, whose: str, moves: str) -> None:
    """Refuse a ``duration_s`` other than a profile's own length (a duration that is not a number is
    left to its own validator)."""
    try:
        given = float(data["duration_s"])
    except (TypeError, ValueError):
        return
    if abs(given - length) > 1e-6 * max(1.0, length):
        raise ValueError(f"duration_s: {given:g} s differs from {whose} length {length:g} s "
                         f"(dwells + {moves}; leave duration_s out to use it)")


def _named_slews(data):
    """Each position's attitude reached by a named slew (``slew: {axis, angle_deg}``) filled in as
    angles (:func:`insalign.physics.motion.resolve_slews`), so that the rest of the scenario sees
    angles; left alone when the input is not yet valid (the field validators say what is wrong)."""
    m = data.get("motion") if isinstance(data, dict) else None
    if not (isinstance(m, dict) and isinstance(m.get("positions"), list)
            and any(isinstance(p, dict) and p.get("slew") is not None for p in m["positions"])):
        return data
    from insalign.physics.motion import resolve_slews  # start-up: numba, only with named slews

    try:
        for p in m["positions"]:
            if isinstance(p, dict) and p.get("slew") is not None:
                Slew.model_validate(p["slew"])
        defaults = {k: Position.model_fields[k].default for k in ("roll_deg", "pitch_deg", "yaw_deg")}
        positions = resolve_slews([dict(p) for p in m["positions"]], defaults)
    except (TypeError, KeyError, AttributeError, ArithmeticError, ValidationError):
        return data
    return {**data, "motion": {**m, "positions": positions}}


def _poses_defaults(data: dict, m: dict):
    """``motion.kind: poses``: ``duration_s`` = the drawn sequence's length (left alone when the
    input is not yet valid: the validators then say what is wrong)."""
    try:
        from insalign.physics.motion import poses_length_s  # start-up: numba, only with poses

        spec = Poses(**(m.get("poses") or {})).si()
        rate = float((data.get("ins") or {}).get("output_rate_hz", Ins.model_fields["output_rate_hz"].default))
        seed = int((data.get("monte_carlo") or {}).get("seed", MonteCarlo.model_fields["seed"].default))
        length = poses_length_s(spec, seed, 1.0 / rate)
    except (TypeError, ValueError, KeyError, AttributeError, ArithmeticError):
        # a null duration_s would hide what is wrong: the poses section's validators say it
        return {k: v for k, v in data.items() if not (k == "duration_s" and v is None)}
    out = dict(data)
    if out.get("duration_s") is None:
        out["duration_s"] = length
    out["_poses_length_s"] = length
    return out


class Scenario(_Strict):
    """A complete experiment. ``duration_s`` is navigation time after the TRIAD window."""

    format_version: int = FORMAT_VERSION
    name: str = Field("default", min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.\-]+$")
    site: Site = Site()
    attitude: Attitude = Attitude()
    imu: Imu = Imu()
    ins: Ins = Ins()
    filter: Filter = Filter()
    magnetometer: Magnetometer = Magnetometer()
    heading_fix: HeadingFix = HeadingFix()
    duration_s: float = Field(600.0, gt=0, le=30 * 86400.0)
    monte_carlo: MonteCarlo = MonteCarlo()
    output: Output = Output()
    observability: Observability = Observability()
    motion: Motion = Motion()

    @model_validator(mode="before")
    @classmethod
    def _motion_profile(cls, data):
        data = _named_slews(data)
        data = _auto_alignment(data)
        data = _profile_defaults(data)
        if isinstance(data, dict) and "_poses_length_s" in data:
            data = dict(data)
            _check_length(data, data.pop("_poses_length_s"), "the drawn pose sequence's", "rotations")
        if isinstance(data, dict) and "_profile_length_s" in data:
            data = dict(data)
            length = data.pop("_profile_length_s")
            m = data["motion"]["positions"][0]
            att = data.get("attitude") or {}
            for k in ("roll_deg", "pitch_deg", "yaw_deg"):
                if k in m and k in att and float(att[k]) != float(m[k]):
                    raise ValueError(f"attitude.{k}: {att[k]} differs from the first motion position's {m[k]} "
                                     "(with motion.kind: positions the first position is the attitude; "
                                     "leave attitude out)")
            _check_length(data, length, "the motion profile's", "slews")
        return data

    @model_validator(mode="after")
    def _pitch_stays_below_90(self):
        # the 3-2-1 angles are singular at pitch ±90°: the sway (and 3σ of the rocking) must stay below it
        m = self.motion
        sway = m.sway.pitch_amplitude_deg if m.sway is not None else 0.0
        rock = 0.0
        if m.disturbance is not None:
            from insalign.physics.base_motion import disturbance_angle_rms_rad  # start-up: numba, with rocking

            rock = 3 * math.degrees(disturbance_angle_rms_rad(math.radians(m.disturbance.angular_rate_dps),
                                                              m.disturbance.bandwidth_hz))
        if (sway or rock) and abs(self.attitude.pitch_deg) + sway + rock >= 90.0:
            raise ValueError(f"attitude.pitch_deg {self.attitude.pitch_deg:g}° with the base motion's pitch "
                             f"(sway {sway:g}°, rocking 3σ {rock:.3g}°) reaches 90°, where the 3-2-1 angles are "
                             "singular: keep |pitch| + the motion's pitch amplitude below 90°")
        return self

    @model_validator(mode="after")
    def _scale_factor_states_rules(self):
        if not self.filter.estimate_scale_factors:
            return self
        im = self.imu
        if self.filter.bias_model == "turn_on_plus_instability":       # every part of the bias is a state
            return self
        if (self.filter.bias_model != "random_constant" or any(im.gyro_bias_instability_dph or ())
                or any(im.accel_bias_instability_mg or ()) or any(im.gyro_rrw_dph_rthr) or any(im.accel_rrw_mps2_rthr)):
            raise ValueError("filter.estimate_scale_factors needs constant biases (no bias instability or random "
                             "walk, bias_model: random_constant) or bias_model: turn_on_plus_instability")
        return self

    @model_validator(mode="after")
    def _calibration_term_rules(self):
        """Misalignment and k₂: not on a moving base (as the scale factors), states on a turntable
        profile when the truth has them (their effect changes with the attitude), and a P(0) σ > 0
        for every state (given, or the imu's √(fixed² + σ²))."""
        im, fl = self.imu, self.filter
        if self.motion.base_moves and (im.has_misalignment or im.has_k2 or fl.estimate_misalignment
                                       or fl.estimate_k2):
            raise ValueError("imu misalignments and k₂ with motion.sway or motion.disturbance are not modelled yet "
                             "(their effect changes with the rocking: a constant bias state cannot hold it)")
        if self.motion.kind == "positions":
            for has, key, what in ((im.has_misalignment, "estimate_misalignment", "misalignments"),
                                   (im.has_k2, "estimate_k2", "k₂")):
                if has and not getattr(fl, key):
                    raise ValueError(f"imu {what} with motion.kind: positions need filter.{key}: true (their effect "
                                     "changes with the attitude: a constant bias state cannot hold it)")
        groups = []
        if fl.estimate_misalignment:
            groups += [("gyro_misalignment_arcsec", im.gyro_misalignment_arcsec, im.gyro_misalignment_sigma_arcsec),
                       ("accel_misalignment_arcsec", im.accel_misalignment_arcsec,
                        im.accel_misalignment_sigma_arcsec)]
        if fl.estimate_k2:
            groups += [("accel_k2_ug_per_g2", im.accel_k2_ug_per_g2, im.accel_k2_sigma_ug_per_g2)]
        for key, fixed, sigma in groups:
            given = getattr(fl.p0, key)
            if given is not None:
                if min(given) <= 0:
                    raise ValueError(f"filter.p0.{key}: every σ must be > 0 (P(0) must be positive definite)")
                continue
            sig = [math.hypot(a, b) for a, b in zip(fixed, sigma or (0.0,) * len(fixed), strict=True)]
            if min(sig) <= 0:
                raise ValueError(f"filter.p0.{key} is not given and imu.{key} and its σ leave a component at 0: "
                                 f"give filter.p0.{key} (every σ > 0: P(0) must be positive definite)")
        return self

    @model_validator(mode="after")
    def _base_motion_rules(self):
        if not self.motion.base_moves:
            return self
        im = self.imu
        if (any(im.gyro_scale_factor_ppm) or any(im.accel_scale_factor_ppm) or im.gyro_scale_factor_sigma_ppm
                or im.accel_scale_factor_sigma_ppm or self.filter.estimate_scale_factors):
            raise ValueError("imu scale factors with motion.sway or motion.disturbance are not modelled yet (their "
                             "effect changes with the rocking: a constant bias state cannot hold it)")
        if self.filter.kind == "ekf" and self.filter.velocity_reset == "zupt":
            raise ValueError("filter.velocity_reset: zupt (ekf_reset: assignment) zeroes the INS velocity, but a "
                             "swaying IMU moves: use the default ekf_reset: consistent (or velocity_reset: estimate)")
        return self

    @model_validator(mode="after")
    def _motion_rules(self):
        if self.motion.kind != "positions":
            return self
        if self.filter.jacobian == "first_estimate":
            raise ValueError("filter.jacobian: first_estimate assumes one attitude; with motion.kind: positions "
                             "use current")
        im = self.imu
        if not self.filter.estimate_scale_factors and (
                any(im.gyro_scale_factor_ppm) or any(im.accel_scale_factor_ppm) or im.gyro_scale_factor_sigma_ppm
                or im.accel_scale_factor_sigma_ppm):
            raise ValueError("imu scale factors with motion.kind: positions need filter.estimate_scale_factors: "
                             "true (their effect changes with the attitude: a constant bias state cannot hold it)")
        for i, (a, b) in enumerate(zip(self.motion.positions[:-1], self.motion.positions[1:], strict=True),
                                   start=1):
            # a slew takes the shortest rotation between the two attitudes: a 360° step would be
            # no turn at all (and a gyro scale-factor calibration needs the full turn) — unless it
            # names its axis and angle
            if b.slew is not None:
                continue
            for k in ("roll_deg", "pitch_deg", "yaw_deg"):
                step = getattr(b, k) - getattr(a, k)
                if abs(step) > 180.0:
                    raise ValueError(f"motion.positions.{i}.{k}: {getattr(b, k):g} is {abs(step):g}° from the "
                                     f"previous position's {getattr(a, k):g}; a slew takes the shortest rotation "
                                     "(at most 180°), so turn in steps of at most 180° (e.g. yaw 0, 120, 240, 360)")
        for i, p in enumerate(self.motion.positions):
            n = p.dwell_s * self.ins.output_rate_hz
            if abs(n - round(n)) > 1e-6 * max(1.0, n):
                raise ValueError(f"motion.positions.{i}.dwell_s must be a whole number of steps at "
                                 f"{self.ins.output_rate_hz:g} Hz (got {p.dwell_s:g} s)")
        return self

    @model_validator(mode="before")
    @classmethod
    def _positions_inherit_attitude(cls, data):
        """An angle left out of an observability position is the scenario attitude's angle."""
        obs = data.get("observability") if isinstance(data, dict) else None
        if isinstance(obs, dict) and isinstance(obs.get("positions"), list):
            att = data.get("attitude") if isinstance(data.get("attitude"), dict) else {}
            obs = dict(obs, positions=[{**att, **p} if isinstance(p, dict) else p for p in obs["positions"]])
            data = dict(data, observability=obs)
        return data

    @field_validator("format_version")
    @classmethod
    def _version(cls, v):
        if v > FORMAT_VERSION:
            raise ValueError(f"this scenario is format {v}; this insalign reads up to {FORMAT_VERSION} "
                             "(upgrade insalign)")
        if v < 1:
            raise ValueError("must be ≥ 1")
        return v

    @model_validator(mode="after")
    def _gauss_markov_needs_times(self):
        bm = self.filter.bias_model
        if bm == "gauss_markov" and self.imu.gyro_bias_correlation_s is None \
                and self.imu.accel_bias_correlation_s is None:
            raise ValueError("filter.bias_model: gauss_markov needs imu.gyro_bias_correlation_s or "
                             "imu.accel_bias_correlation_s (or an imu.preset) for its time constants")
        if bm == "turn_on_plus_instability":
            im = self.imu
            for sensor, b, tau in (("gyro", im.gyro_bias_instability_dph, im.gyro_bias_correlation_s),
                                   ("accel", im.accel_bias_instability_mg, im.accel_bias_correlation_s)):
                if b is None or tau is None or min(b) <= 0:
                    unit = "dph" if sensor == "gyro" else "mg"
                    raise ValueError(f"filter.bias_model: turn_on_plus_instability needs a bias instability on every "
                                     f"axis: imu.{sensor}_bias_instability_{unit} > 0 and "
                                     f"imu.{sensor}_bias_correlation_s (or an imu.preset)")
        return self

    @model_validator(mode="after")
    def _p0_biases_from_imu(self):
        """``p0.biases: from_imu`` needs a non-zero σ on every sensor axis from the spec."""
        if self.filter.p0.biases != "from_imu":
            return self
        i = self.imu
        for sensor, mean, sigma, gm, sf, sf_sigma in (
                ("gyro", i.gyro_drift_dph, i.gyro_drift_sigma_dph, i.gyro_bias_instability_dph,
                 i.gyro_scale_factor_ppm, i.gyro_scale_factor_sigma_ppm),
                ("accel", i.accel_bias_mg, i.accel_bias_sigma_mg, i.accel_bias_instability_mg,
                 i.accel_scale_factor_ppm, i.accel_scale_factor_sigma_ppm)):
            for ax in range(3):
                if not any(v is not None and v[ax] != 0 for v in (mean, sigma, gm, sf, sf_sigma)):
                    raise ValueError(
                        f"filter.p0.biases: from_imu: the IMU spec gives {sensor} axis {'xyz'[ax]} no bias term "
                        "(P(0) must be positive definite): set a turn-on bias or σ, a bias instability or a "
                        "scale factor")
        return self

    @model_validator(mode="after")
    def _p0_triad_needs_triad(self):
        if self.filter.p0.from_ == "triad" and self.ins.alignment != "triad":
            raise ValueError(f"filter.p0.from: triad needs ins.alignment: triad (P(0) is TRIAD's error model); "
                             f"with {self.ins.alignment} use from: coarse or diagonal")
        if self.filter.p0.from_ == "coarse" and self.ins.alignment == "given":
            raise ValueError("filter.p0.from: coarse needs a coarse alignment (ins.alignment: triad or "
                             "inertial_frame), not a given ψ0")
        return self

    @property
    def turns(self) -> bool:
        """The body turns during the run (a turntable profile, sway or rocking)."""
        return self.motion.kind != "static" or self.motion.base_moves

    @property
    def mag_hard_iron_states(self) -> bool:
        """The filter carries the hard-iron states: when needed on a still base (on a turning one
        only δD is carried; its second-order part is then left out, see docs/geomagnetic-model.md)."""
        return self.magnetometer.hard_iron_states and not self.turns

    @model_validator(mode="after")
    def _magnetic_field(self):
        """With the magnetometer on: a date the model covers and a horizontal field to steer by."""
        m = self.magnetometer
        if not m.enabled:
            return self
        if m.field_ned_nT is not None:
            where, ned = "magnetometer.field_ned_nT", m.field_ned_nT
        else:
            from insalign.physics.geomag import GeomagError, geomagnetic_field  # start-up: only for WMM

            try:
                f = geomagnetic_field(self.site.latitude_deg, self.site.longitude_deg, self.site.height_m,
                                      self.site.date, model=m.model)
            except GeomagError as err:
                raise ValueError(f"site.date: {err}") from None
            where = f"site: the {f.model} field at {self.site.latitude_deg:g}°, {self.site.longitude_deg:g}°"
            ned = tuple(f.ned_nT)
        horizontal = (ned[0] ** 2 + ned[1] ** 2) ** 0.5
        if not horizontal >= MIN_HORIZONTAL_NT:
            raise ValueError(
                f"{where}: horizontal intensity H = {horizontal:.4g} nT is below {MIN_HORIZONTAL_NT:g} nT (the WMM "
                "blackout zone): no heading to measure, and the noise σ = H·heading_sigma ≈ 0 (degenerate H, "
                "singular R)")
        if m.realistic and m.declination_sigma_deg in (None, "wmm"):
            if m.field_ned_nT is not None:
                raise ValueError("magnetometer.declination_sigma_deg: a given field_ned_nT has no model error to take "
                                 "σ_D from; give declination_sigma_deg in degrees")
            from insalign.physics.geomag import GeomagError, declination_sigma_deg  # start-up: only for WMM

            try:
                sd = declination_sigma_deg(horizontal, f.model)
            except GeomagError as err:
                raise ValueError(f"magnetometer.declination_sigma_deg: {err}") from None
            if sd > MAX_DECLINATION_SIGMA_DEG:
                raise ValueError(f"magnetometer.declination_sigma_deg: the {f.model} error model gives σ_D = {sd:.3g}° "
                                 f"at H = {horizontal:.0f} nT, above {MAX_DECLINATION_SIGMA_DEG:g}° (the filter is "
                                 "linear in δD); no magnetic heading to trust here")
        if (m.iron or m.estimate_hard_iron) and self.turns:
            raise ValueError("magnetometer: hard or soft iron on a turning or moving body is not modelled (the "
                             "hard-iron states' H follows the attitude); use a still base")
        return self

    @model_validator(mode="after")
    def _rates(self):
        ratio = self.imu.rate_hz / self.ins.output_rate_hz
        if abs(ratio - 4.0) > 1e-9:
            raise ValueError(
                f"imu.rate_hz must be 4 × ins.output_rate_hz for the 4-sample algorithm "
                f"(got {self.imu.rate_hz:g} Hz and {self.ins.output_rate_hz:g} Hz)")
        for label, value, rate in (("ins.triad_window_s", self.ins.triad_window_s, self.imu.rate_hz),
                                   *((("ins.coarse_window_s", self.ins.coarse_window_s, self.imu.rate_hz),)
                                     if self.ins.alignment == "inertial_frame" else ()),
                                   ("duration_s", self.duration_s, self.ins.output_rate_hz)):
            n = value * rate
            if round(n) < 1:                        # e.g. 5e-324 s: a whole number of samples, namely 0
                raise ValueError(f"{label}: {value:g} s is less than one sample at {rate:g} Hz")
            if abs(n - round(n)) > 1e-6 * max(1.0, n):
                raise ValueError(f"{label} must be a whole number of samples at {rate:g} Hz (got {value:g} s)")
        return self

    def to_yaml(self) -> str:
        """The validated scenario as YAML (every default filled in)."""
        return yaml.safe_dump(self.model_dump(mode="json", by_alias=True), sort_keys=False)


def resolved_value(scenario: Scenario, key: str):
    """The value of a dotted key of a validated scenario (``base:`` applied, defaults filled in), as
    plain JSON data in the config's units.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario.
    key : str
        Dotted key, e.g. ``motion.kind`` or ``duration_s``.

    Raises
    ------
    ConfigError
        The key names no field of the scenario.
    """
    node = scenario.model_dump(mode="json", by_alias=True)
    for i, part in enumerate(key.split(".")):
        if not isinstance(node, dict) or part not in node:
            where = ".".join(key.split(".")[:i]) or "the scenario"
            raise ConfigError(f"--key {key}: {where} has no key {part!r}")
        node = node[part]
    return node


#: the vector keys whose components are not [x, y, z] (the misalignments' order, docs/imu-model.md §1a)
_COMPONENTS = {k: "6 numbers [xy, xz, yx, yz, zx, zy]" for k in ("gyro_misalignment_arcsec",
                                                                   "gyro_misalignment_sigma_arcsec")} | {
    k: "3 numbers [yx, zx, zy]" for k in ("accel_misalignment_arcsec", "accel_misalignment_sigma_arcsec")}


def _format_validation_error(err: ValidationError) -> str:
    """One line: the dotted field name and the rule it breaks (first error, count of the rest)."""
    errors = err.errors()
    e = errors[0]
    names = [str(p) for p in e["loc"] if not isinstance(p, int)]
    loc = ".".join(names)
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        msg = "unknown key (check the spelling; see docs/scenario.md for the keys)"
    elif ((any(isinstance(p, int) for p in e["loc"]) or (names and names[-1] in _COMPONENTS))
          and e["type"] in ("missing", "too_long", "too_short", "tuple_type")):
        msg = f"expects one number or a list of {_COMPONENTS.get(names[-1] if names else '', '3 numbers [x, y, z]')}"
    elif any(isinstance(p, int) for p in e["loc"]):
        msg = f"each value: {msg}"
    # the other errors of the same field are the same complaint about other axes
    others = len({tuple(x["loc"][:len(e["loc"]) - 1]) for x in errors[1:]} - {tuple(e["loc"][:-1])})
    more = f" (+{others} more)" if others else ""
    return f"{loc}: {msg}{more}" if loc else f"{msg}{more}"


def _depth(obj) -> int:
    """Nesting depth of plain YAML data (a scalar is 0), without recursion."""
    deepest, todo = 0, [(obj, 0)]
    while todo:
        node, d = todo.pop()
        deepest = max(deepest, d)
        if d > MAX_DEPTH:
            break
        if isinstance(node, dict):
            todo.extend((v, d + 1) for v in node.values())
        elif isinstance(node, (list, tuple)):
            todo.extend((v, d + 1) for v in node)
    return deepest


def _check_depth(data, source: str) -> None:
    if _depth(data) > MAX_DEPTH:
        raise ConfigError(f"{source}: nested more than {MAX_DEPTH} levels deep (a scenario needs at most 4)")


def _source_of(err: ValidationError, source: str, origins: dict[str, str]) -> str:
    """Who to blame for the first error: the option that set that key, or the file."""
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"] if not isinstance(p, int))
    for key, label in origins.items():
        if loc and (loc == key or loc.startswith(key + ".")):
            return label
    # a rule of a section: the override(s) of that section, the one the message names first
    inside = {key: label for key, label in origins.items() if loc and key.startswith(loc + ".")}
    if inside:
        msg = str(first.get("msg", ""))
        named = {key: label for key, label in inside.items() if key[len(loc) + 1:] in msg}
        chosen = named or inside
        if len(named) > 1:                            # the key the message opens with
            chosen = {min(named, key=lambda k: msg.find(k[len(loc) + 1:])): None}
            chosen = {k: inside[k] for k in chosen}
        return ", ".join(chosen.values())
    if not loc and origins:                       # a rule across keys: the file and the options together
        return f"{source} with {', '.join(origins.values())}"
    return source


def _set_dotted(data: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    node = data
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{dotted}: '{k}' is not a section")
    node[keys[-1]] = value


def scenario_from_dict(data: dict, overrides: dict[str, object] | None = None, source: str = "scenario",
                       origins: dict[str, str] | None = None) -> Scenario:
    """Validate a scenario mapping, with optional ``{"a.b.c": value}`` overrides.

    Parameters
    ----------
    data : dict
        The scenario as plain data (the YAML's keys, in their units).
    overrides : dict, optional
        Dotted keys set before validation.
    source : str
        What the data came from, for messages.
    origins : dict, optional
        Maps an override key to the option that set it (``"--runs 0"``): an error in that key
        names the option instead of ``source``.

    Returns
    -------
    Scenario

    Raises
    ------
    ConfigError
        One line: who set the bad value and the rule it breaks.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of keys to values")
    _check_depth(data, source)
    data = yaml.safe_load(yaml.safe_dump(data))  # deep copy, plain types
    for k, v in (overrides or {}).items():
        _check_depth(v, k)
        _set_dotted(data, k, v)
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{_source_of(err, source, origins or {})}: {_format_validation_error(err)}") from None


def run_options(mc: MonteCarlo | None = None, origins: dict[str, str] | None = None, **options) -> MonteCarlo:
    """``mc`` (default: the defaults) with the options that are not None (``n_jobs``,
    ``batch_size``, ``backend``, ``scheduler``) put in, validated by the rules of the
    ``monte_carlo`` keys — one definition for the YAML keys, the CLI options and the library
    arguments. ``origins`` maps an option to its label for the message (``"--n-jobs 0"``)."""
    mc = mc or MonteCarlo()
    given = {k: v for k, v in options.items() if v is not None}
    try:
        return MonteCarlo.model_validate({**mc.model_dump(), **given})
    except ValidationError as err:
        field = next((str(p) for p in err.errors()[0]["loc"]), "")
        label = (origins or {}).get(field) or (f"{field}={given[field]!r}" if field in given else "monte_carlo")
        raise ConfigError(f"{label}: monte_carlo.{_format_validation_error(err)}") from None


def parse_override(text: str) -> tuple[str, object]:
    """``"filter.p0.misalignment_deg=[0.1,0.1,1]"`` → ``("filter.p0.misalignment_deg", [0.1, 0.1, 1])``."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected KEY=VALUE")
    key, raw = text.split("=", 1)
    try:
        return key.strip(), yaml.safe_load(raw)
    except yaml.YAMLError:
        raise ConfigError(f"--set {text}: value is not valid YAML") from None
    except RecursionError:
        raise ConfigError(f"--set {key}: value nested too deeply") from None


def read_regular(path: Path, limit: int, what: str) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; :class:`ConfigError` otherwise.

    Opened non-blocking and checked on the open descriptor: a FIFO would block ``open`` and a
    device (``/dev/zero``) would never end, so neither is read.
    """
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected {what}") from None
    except OSError as err:
        raise ConfigError(f"{path}: cannot read ({err.strerror or err.__class__.__name__})") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise ConfigError(f"{path}: is a directory, expected {what}")
        if not stat.S_ISREG(mode):
            raise ConfigError(f"{path}: is {file_kind(mode)}, expected {what} (only regular files are read)")
    except BaseException:
        os.close(fd)
        raise
    with os.fdopen(fd, "rb") as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise ConfigError(f"{path}: larger than {limit // 1024} KiB; not {what} (real ones are a few kB)")
    return data


def _read_yaml(path: Path) -> dict:
    raw = read_regular(path, MAX_FILE_BYTES, "a YAML scenario file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start}); expected a YAML scenario file") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or "malformed YAML"
        raise ConfigError(f"{path}: YAML syntax error{where}: {problem}") from None
    except RecursionError:       # the YAML composer recurses once per level
        raise ConfigError(f"{path}: nested more than {MAX_DEPTH} levels deep (a scenario needs at most 4)") from None
    if data is None:
        raise ConfigError(f"{path}: the file is empty")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of keys to values")
    _check_depth(data, str(path))
    return data


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_scenario_data(path: str | Path, _seen: tuple = ()) -> dict:
    """The scenario mapping of a file, with ``base: other.yaml`` resolved.

    ``base`` names a scenario file (relative to the including file) whose keys this file
    overrides, section by section; bases may themselves have a base.
    """
    path = Path(path)
    if path.resolve() in _seen:
        raise ConfigError(f"{path}: base: files include each other in a cycle")
    data = _read_yaml(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: base: must be a file name")
    return _deep_merge(read_scenario_data(path.parent / base, (*_seen, path.resolve())), data)


def scenario_files(path: str | Path) -> list[Path]:
    """The file and the ``base:`` files it includes, in order (what a command must not write over)."""
    files, path = [], Path(path)
    while path.resolve() not in [f.resolve() for f in files]:
        files.append(path)
        base = _read_yaml(path).get("base")
        if not isinstance(base, str):
            break
        path = path.parent / base
    return files


def load_scenario(path: str | Path, overrides: dict[str, object] | None = None,
                  origins: dict[str, str] | None = None) -> Scenario:
    """Read and validate a YAML scenario file (``base:`` files applied first).

    Parameters
    ----------
    path : str or Path
        The scenario YAML; its keys carry their unit (``*_deg``, ``*_s``, ``*_mg``, …).
    overrides : dict, optional
        ``{"filter.kind": "ekf", …}``: dotted keys set after reading, in the file's units.
    origins : dict, optional
        Dotted key → the option that set it (``"--set filter.kind=ekf"``), named in a message.

    Returns
    -------
    Scenario
        The validated scenario (frozen pydantic model, every default filled in).

    Raises
    ------
    ConfigError
        One line naming the option of ``origins`` that set a bad override, else the file, and
        the rule broken.
    """
    return scenario_from_dict(read_scenario_data(path), overrides, source=str(path), origins=origins)
