"""Aiding measurements: each one gives (z, H, R) for a batch of runs.

Long because: the measurement table, each measurement's class with its compiled kernels and
their plain twins (the kernels' test oracle) side by side, and the measure phase that dispatches
on them — what a new measurement edits is here and nowhere else in physics.

A measurement is simulated from its own seed stream (:meth:`simulate`: the sensor's samples
for the next n steps of every run), turned into a filter measurement by :meth:`z` (plain numpy)
or its compiled per-lane form (``*_z_lanes``, with its plain twin ``*_z_lanes_numpy``), and
modelled by a row block ``H`` (m, N) and variances ``R`` (m,): the :class:`Measurement`
protocol. :class:`Aiding` stacks the measurements of a plan (:meth:`Aiding.of` builds them
from an :class:`AidingSpec`, SI numbers the plan derives once); the time loop's *measure* phase is
:func:`aiding_z_lanes`, which runs each part's kernel on its rows. A new aiding sensor is one
class here, its kernel and twin, and its branch in :func:`aiding_z_lanes` (and its twin): the
engine and the loop do not change.

* :class:`Velocity` — the vehicle is at rest, so the INS velocity is the velocity error:
  ``z = V_INS (+ white noise if simulated)``, ``H = [I 0 0 0]``.
* :class:`Velocity` with a lever arm r (an IMU off the centre of a swaying or rocking base): the
  IMU moves by ``ω_nb^b × r`` about the centre, so ``z = V_INS − D_p^b (ω̂_nb^b × r)`` with ω̂ the
  gyros' rate at the step's end less the Earth rate. The centre's own motion (a sway's surge,
  sway, heave) is in z too: by default (``motion.centre_model: oscillator``) it is a state
  group per moving axis, a lightly damped, noise-driven oscillator whose in-phase state enters the velocity rows
  (``AidingSpec.centre_H``); with ``centre_model: white_peak`` it enters R at its peak square
  ``(a ω)²`` per axis instead (the earlier model: pessimistic at the end, optimistic in the
  first minute, docs/base-motion.md §4).
* :class:`Magnetometer` — body-axes field ``m̃_b = D_b^t m_NED + n`` resolved with the INS
  attitude: ``z = D_p^b m̃_b − m_NED ≈ [m_NED×] ψ + noise``, ``H = [0 [m_NED×] 0 0]`` (the
  derivation and the sign are in ``docs/algorithms.md``). With its real errors
  (:class:`MagnetometerErrors`, ``model_errors: realistic``) ``m̃_b = (I + S) D_b^t R_D(δD) m_NED + h + n``:
  the true field is the model's rotated about the down axis by the declination error δD, so
  ``z ≈ [m×] ψ + (e_D × m) δD + D_t^b (h + S m_b) + n`` — the δD column ``e_D × m = [−m_E, m_N, 0]``
  is the ψ_D column's negative (the magnetometer sees ψ_D − δD; only the gyrocompass tells
  them apart), the hard-iron columns are ``D_t^b`` at the plan's (still) attitude, and on a
  still base the soft iron's ``S m_b`` is a constant body vector of the same form, so the
  hard-iron states carry it (R stays the white noise's: a constant inflating R would be
  averaged away by the filter, optimistic).
* :class:`HeadingFix` — an external heading (a dual-antenna GNSS baseline along body x, a
  surveyed mark): ``z = wrap(yaw(D_p^b) − ψ̃)`` with ψ̃ the true yaw plus noise. With
  ``D_p^b = (I − [ψ×]) D_t^b`` and yaw = atan2(C₁₀, C₀₀) of ``C = D_p^b``, to first order
  ``δyaw = C₂₀ (C₀₀ ψ_N + C₁₀ ψ_E)/(C₀₀² + C₁₀²) − ψ_D``, so ``H = [0 h 0 0]`` with
  ``h = [−tanθ cos ψ, −tanθ sin ψ, −1]`` at pitch θ and yaw ψ: level it is ``[0, 0, −1]``, but
  pitched a tilt error is a heading error too (× tan 80° = 5.7 at pitch 80°). H depends on the
  attitude, so the loop takes each lane's rows at its INS attitude (:func:`aiding_rows_lanes`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from insalign.core.jit import kernel
from insalign.core.rotations import skew
from insalign.core.states import N_STATES, PSI, V

#: The kinds the compiled measure phase (:func:`aiding_z_lanes`) dispatches on.
VELOCITY, MAGNETOMETER, LEVER_ARM_VELOCITY, HEADING_FIX = 0, 1, 2, 3
#: The first ψ column of H (the kernels index it as a number).
PSI0 = PSI.start


@runtime_checkable
class Measurement(Protocol):
    """One aiding measurement of the filter (z, H, R), simulated from its own seed stream."""

    name: str       #: what it is called in results and options
    stream: str     #: the run's seed stream it draws from (:func:`insalign.core.seeds.run_streams`)
    m: int          #: its rows
    kind: int       #: its branch of :func:`aiding_z_lanes`

    @property
    def H(self) -> np.ndarray:
        """(m, 12) its rows of the measurement matrix over the 12-state core."""

    @property
    def R(self) -> np.ndarray:
        """(m,) its measurement variances (SI)."""

    @property
    def constants(self) -> np.ndarray:
        """(m,) what its z kernel needs besides the samples (SI; e.g. the magnetometer's m_NED)."""

    needs_rates: bool  #: its z needs the gyros' rate at each step (:meth:`Aiding.samples` passes them)

    def simulate(self, generators, n: int, C_body_from_ned=None) -> np.ndarray | None:
        """Its samples for the next n steps of every run (B, n, m), or None when nothing is drawn;
        ``C_body_from_ned`` (B or 1, n, 3, 3): the true attitude at each step's end when the body turns."""

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray | None) -> np.ndarray:
        """z (B, m) after a step from the INS velocity (B, 3) m/s, attitude (B, 3, 3) and the sample."""


def step_end_weights(n_sub: int) -> np.ndarray:
    """(n_sub,) weights of the gyro rate at a step's end from its n_sub samples (centres at
    (i + ½) T): the least-squares quadratic through them evaluated at the end (a line for two or
    three samples). A line left the sway's curvature in ω̂: for four samples ``1.375 T² ω̈``, on a
    5° roll at 15 s and a 25 m lever arm 1e-5 m/s, σ_v, with the sway's phase; the quadratic's
    miss is third order."""
    c = np.arange(n_sub) + 0.5 - 0.5 * n_sub                  # sample centres from the step's middle
    deg = 2 if n_sub >= 4 else 1
    X = np.vander(c, deg + 1, increasing=True)
    end = (0.5 * n_sub) ** np.arange(deg + 1)
    return end @ np.linalg.pinv(X)


def _draw(generators, n: int, m: int = 3) -> np.ndarray:
    """(B, n, m) standard normals: run b's next (n, m) draws of its own stream."""
    out = np.empty((len(generators), n, m))
    for b, g in enumerate(generators):
        g.standard_normal((n, m), out=out[b])
    return out


class Velocity:
    """The INS velocity against the known zero velocity of the vehicle (m/s, NED)."""

    name = "velocity"
    stream = "velocity"
    m = 3
    kind = VELOCITY
    constants = np.zeros(3)

    def __init__(self, sigma_mps: float, noise_mps: float = 0.0, lever_arm_m=None, motion_var_mps2=None,
                 earth_rate_ned=None):
        self.sigma_mps = float(sigma_mps)            #: σ the filter assumes (R)
        self.noise_mps = float(noise_mps)            #: σ of the noise simulated on z (0: none)
        r = np.zeros(3) if lever_arm_m is None else np.asarray(lever_arm_m, float)
        self.lever_arm_m = r                         #: IMU from the centre of rotation, body axes, m
        #: (3,) the centre's velocity variance per NED axis that R adds, m²/s²
        self.motion_var = np.zeros(3) if motion_var_mps2 is None else np.asarray(motion_var_mps2, float)
        self.earth_rate_ned = np.zeros(3) if earth_rate_ned is None else np.asarray(earth_rate_ned, float)
        if np.any(r != 0):
            self.kind = LEVER_ARM_VELOCITY

    @property
    def needs_rates(self) -> bool:
        """z needs the gyros' rate at each step (a lever arm)."""
        return self.kind == LEVER_ARM_VELOCITY

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, N_STATES))
        H[:, V] = np.eye(3)
        return H

    @property
    def R(self) -> np.ndarray:
        return np.full(self.m, self.sigma_mps ** 2) + self.motion_var

    def simulate(self, generators, n: int, C_body_from_ned=None) -> np.ndarray | None:
        """Noise on z for the next n steps, (B, n, 3) m/s, or None when not simulated (the true
        attitude ``C_body_from_ned`` does not enter it)."""
        if self.noise_mps <= 0:
            return None
        out = _draw(generators, n)
        out *= self.noise_mps
        return out

    def lever_samples(self, noise, rates, C_first) -> np.ndarray:
        """The samples of the lever-arm kind (B, n, 3), body axes, m/s: ``ω̂_nb^b × r`` from the
        step-end gyro rates (B, n, 3) less the Earth rate at the coarse attitude C_first (B, 3, 3),
        minus the simulated noise (isotropic: in body axes it has the same law as in NED)."""
        w_ie = np.einsum("bji,j->bi", C_first, self.earth_rate_ned)        # C_bn Ω_NED
        out = np.cross(rates - w_ie[:, None], self.lever_arm_m)
        return out if noise is None else out - noise

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray | None) -> np.ndarray:
        """z (B, 3) after a step: ``V_INS`` plus the simulated noise ``sample`` (B, 3) if any; with
        a lever arm ``V_INS − D_p^b sample`` (:meth:`lever_samples`)."""
        if self.kind == LEVER_ARM_VELOCITY:
            return v_ned - (C_ned_from_body @ sample[..., None])[..., 0]
        return v_ned.copy() if sample is None else v_ned + sample


@dataclass(frozen=True)
class MagnetometerErrors:
    """The magnetometer's constant errors, drawn per run (``model_errors: realistic``; SI but the
    field in nT): the truth ``m̃_b = (I + S) D_b^t R_D(δD) m_NED + h + n``, and where the filter
    carries them (state index of δD and of the hard iron's x, −1: not carried)."""

    declination_sigma_rad: float = 0.0              #: σ of δD, rad (0: none)
    hard_iron_nT: np.ndarray = field(default_factory=lambda: np.zeros(3))   #: (3,) fixed h, body, nT
    hard_iron_sigma_nT: float = 0.0                 #: σ per axis of h drawn per run, nT
    soft_iron: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  #: (3, 3) fixed S (fraction)
    soft_iron_sigma: float = 0.0                    #: σ of each element of S drawn per run (fraction)
    declination_state: int = -1                     #: state of δD in the filter, −1: none
    hard_iron_state: int = -1                       #: first hard-iron state (x, y, z), −1: none


def hard_iron_moments(e: MagnetometerErrors, field_ned_nT: np.ndarray, C_body_from_ned: np.ndarray,
                      floor_nT: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Prior of the hard-iron states' truth ``b = h + S m_b + D_b^t (R_D m − m − δD e_D × m)``
    (:meth:`Magnetometer.true_states`) at a still attitude.

    The drawn h, S count by their σ (``σ_h² + σ_S² |m|²`` per axis), a fixed h or S by its square
    (the filter is told its size, not its value), the rotation's second-order part
    ``(cos δD − 1) D_b^t m_H`` by its exact moments for δD ~ N(0, σ²): mean ``−(1 − e^{−σ²/2})``,
    variance ``(1 − e^{−σ²})²/2``, along ``D_b^t m_H`` (m_H the horizontal field).

    Parameters
    ----------
    e : MagnetometerErrors
        The errors (SI; field in nT).
    field_ned_nT : numpy.ndarray
        (3,) the model field m, NED, nT.
    C_body_from_ned : numpy.ndarray
        (3, 3) the still attitude ``D_b^t``.
    floor_nT : float, optional
        σ added on every axis so that the covariance is definite, nT.

    Returns
    -------
    mean, cov : numpy.ndarray
        (3,) nT and (3, 3) nT², body axes.
    """
    m = np.asarray(field_ned_nT, float)
    C = np.asarray(C_body_from_ned, float)
    m_b, m_hb = C @ m, C @ np.array([m[0], m[1], 0.0])
    var = e.hard_iron_sigma_nT ** 2 + e.soft_iron_sigma ** 2 * (m @ m) + e.hard_iron_nT ** 2 + (e.soft_iron @ m_b) ** 2
    s2 = e.declination_sigma_rad ** 2
    cov = np.diag(var + floor_nT ** 2) + 0.5 * (-np.expm1(-s2)) ** 2 * np.outer(m_hb, m_hb)
    return np.expm1(-0.5 * s2) * m_hb, cov


def rotate_about_down(v_ned: np.ndarray, angle_rad) -> np.ndarray:
    """A NED vector rotated about the down axis: a field whose declination atan2(E, N) is δ larger.

    Parameters
    ----------
    v_ned : numpy.ndarray
        (3,) the vector, NED (any unit).
    angle_rad : float or numpy.ndarray
        δ (...,), rad, positive from north towards east.

    Returns
    -------
    numpy.ndarray
        ``R_D(δ) v`` (..., 3), NED, v's unit.
    """
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    v = np.asarray(v_ned, float)
    return np.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], np.broadcast_to(v[2], np.shape(c))], axis=-1)


class Magnetometer:
    """A three-axis magnetometer resolved in the computed NED frame (nT)."""

    name = "magnetometer"
    stream = "mag"
    m = 3
    kind = MAGNETOMETER
    needs_rates = False

    def __init__(self, field_ned_nT: np.ndarray, sigma_nT: float, C_body_from_ned: np.ndarray,
                 errors: MagnetometerErrors | None = None):
        self.field_ned_nT = np.asarray(field_ned_nT, float)
        self.sigma_nT = float(sigma_nT)
        self.C_body_from_ned = np.asarray(C_body_from_ned, float)
        self.field_body_nT = self.C_body_from_ned @ self.field_ned_nT   #: true m_b
        self.errors = errors
        self.drawn = None          #: (δD (B,), h (B, 3), S (B, 3, 3)) of the batch (:meth:`draw_constants`)

    @property
    def constants(self) -> np.ndarray:
        return self.field_ned_nT

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, N_STATES))
        H[:, PSI] = skew(self.field_ned_nT)
        return H

    @property
    def extra_columns(self) -> tuple:
        """``(first state, (3, k) block)`` of H beyond the 12-state core: ∂z/∂δD = e_D × m_NED and
        ∂z/∂h = D_t^b (the plan's attitude: the base is still whenever hard iron is modelled)."""
        e, out = self.errors, []
        if e is not None and e.declination_state >= 0:
            m = self.field_ned_nT
            out.append((e.declination_state, np.array([[-m[1]], [m[0]], [0.0]])))
        if e is not None and e.hard_iron_state >= 0:
            out.append((e.hard_iron_state, self.C_body_from_ned.T.copy()))
        return tuple(out)

    @property
    def R(self) -> np.ndarray:
        return np.full(self.m, self.sigma_nT ** 2)

    def draw_constants(self, streams) -> None:
        """Draw each run's δD, h and S from its own streams (``mag_declination``, ``mag_hard_iron``,
        ``mag_soft_iron``; a σ of 0 draws nothing)."""
        e, B = self.errors, len(streams)
        if e is None:
            return
        dD = np.zeros(B)
        h = np.broadcast_to(np.asarray(e.hard_iron_nT, float), (B, 3)).copy()
        S = np.broadcast_to(np.asarray(e.soft_iron, float), (B, 3, 3)).copy()
        for b, st in enumerate(streams):
            if e.declination_sigma_rad > 0:
                dD[b] = e.declination_sigma_rad * st["mag_declination"].standard_normal()
            if e.hard_iron_sigma_nT > 0:
                h[b] += e.hard_iron_sigma_nT * st["mag_hard_iron"].standard_normal(3)
            if e.soft_iron_sigma > 0:
                S[b] += e.soft_iron_sigma * st["mag_soft_iron"].standard_normal((3, 3))
        self.drawn = (dD, h, S)

    def true_states(self) -> dict:
        """The true value of each carried error state per run, ``{state: (B,)}``: δD, and the
        hard iron with the soft iron's ``S m_b`` (still base) — what the recorder compares with."""
        if self.errors is None or self.drawn is None:
            return {}
        dD, h, S = self.drawn
        out, e = {}, self.errors
        if e.declination_state >= 0:
            out[e.declination_state] = dD
        if e.hard_iron_state >= 0:
            # everything constant in body axes that the linear δD column leaves: h + S m_b and the
            # rotation's second-order part D_b^t (R m − m − δD e_D × m) ≈ −δD²/2 m_H (0.4 nT at
            # 0.4°: far above the 300-s mean of the noise along m, where h is all that is measured)
            m = self.field_ned_nT
            m_true = rotate_about_down(m, dD)
            m_b = m_true @ self.C_body_from_ned.T                                        # (B, 3) D_b^t R m
            rest = m_true - m - dD[:, None] * np.array([-m[1], m[0], 0.0])
            bias = h + np.einsum("bij,bj->bi", S, m_b) + rest @ self.C_body_from_ned.T
            for i in range(3):
                out[e.hard_iron_state + i] = bias[:, i]
        return out

    def simulate(self, generators, n: int, C_body_from_ned=None) -> np.ndarray:
        """The sensor's body-axes samples m̃_b for the next n steps, (B, n, 3) nT: the true field in
        body axes at each step's end — ``C_body_from_ned`` (B or 1, n, 3, 3) when the body turns
        (a turntable, a moving base), else the one attitude's — through the soft iron, plus the
        hard iron (:meth:`draw_constants`) and the noise."""
        out = _draw(generators, n)
        out *= self.sigma_nT
        if self.errors is None:
            if C_body_from_ned is None:
                out += self.field_body_nT
            else:
                out += np.asarray(C_body_from_ned, float) @ self.field_ned_nT
            return out
        if self.drawn is None:
            raise RuntimeError("Magnetometer.simulate before draw_constants: the run's errors are not drawn")
        dD, h, S = self.drawn
        m_true = rotate_about_down(self.field_ned_nT, dD)                           # (B, 3) NED
        if C_body_from_ned is None:
            m_b = (m_true @ self.C_body_from_ned.T)[:, None, :]                       # (B, 1, 3)
        else:
            C = np.broadcast_to(np.asarray(C_body_from_ned, float), (len(dD),) + np.shape(C_body_from_ned)[1:])
            m_b = np.einsum("bnij,bj->bni", C, m_true)
        out += m_b + np.einsum("bij,bnj->bni", S, m_b) + h[:, None, :]
        return out

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray) -> np.ndarray:
        """z (B, 3): ``D_p^b m̃_b − m_NED`` from the INS attitude after the step."""
        return (C_ned_from_body @ sample[..., None])[..., 0] - self.field_ned_nT


@dataclass(frozen=True)
class HeadingFixSpec:
    """An external heading fix (SI; the ``heading_fix`` section's ``si()`` builds it)."""

    sigma_rad: float            #: σ the filter assumes (R = σ²), rad
    noise_rad: float            #: σ of the noise drawn on the fix, rad (0: an exact fix)
    every_steps: int = 1        #: a fix every n-th filter step
    max_pitch_rad: float = 85.0 * np.pi / 180.0   #: no fix while the true |pitch| exceeds it (baseline near vertical)


def heading_rows(C_ned_from_body: np.ndarray) -> np.ndarray:
    """∂yaw/∂ψ (..., 3) of the attitude ``C_ned_from_body`` (..., 3, 3) = D_p^b under
    ``D_p^b ← (I − [ψ×]) D_p^b``: ``[C₂₀C₀₀, C₂₀C₁₀, −(C₀₀² + C₁₀²)]/(C₀₀² + C₁₀²)``
    (= ``[−tanθ cos ψ, −tanθ sin ψ, −1]``), 1/1 (rad per rad)."""
    C = np.asarray(C_ned_from_body, float)
    c00, c10, c20 = C[..., 0, 0], C[..., 1, 0], C[..., 2, 0]
    h2 = c00 * c00 + c10 * c10
    return np.stack([c20 * c00 / h2, c20 * c10 / h2, -np.ones_like(h2)], axis=-1)


class HeadingFix:
    """An external heading fix: the true yaw (3-2-1, of the body x axis) plus noise, rad."""

    name = "heading_fix"
    stream = "heading_fix"
    m = 1
    kind = HEADING_FIX
    needs_rates = False
    constants = np.zeros(1)

    def __init__(self, spec: HeadingFixSpec, C_body_from_ned: np.ndarray):
        self.sigma_rad, self.noise_rad = float(spec.sigma_rad), float(spec.noise_rad)
        self.every_steps = int(spec.every_steps)          #: a fix every n-th step (Aiding.samples)
        self.max_pitch_rad = float(spec.max_pitch_rad)
        self.C_body_from_ned = np.asarray(C_body_from_ned, float)     #: the true attitude when still

    @property
    def H(self) -> np.ndarray:
        """(1, 12) at the true attitude (the loop evaluates it at each run's INS attitude)."""
        H = np.zeros((1, N_STATES))
        H[0, PSI] = heading_rows(self.C_body_from_ned.T)
        return H

    @property
    def R(self) -> np.ndarray:
        return np.full(1, self.sigma_rad ** 2)

    def rows_at(self, C_ned_from_body: np.ndarray) -> np.ndarray:
        """(1, 12) H at the attitude ``C_ned_from_body`` (3, 3) (a zero row above ``max_pitch_rad``)."""
        H = np.zeros((1, N_STATES))
        if abs(C_ned_from_body[2, 0]) <= np.sin(self.max_pitch_rad):
            H[0, PSI] = heading_rows(C_ned_from_body)
        return H

    def simulate(self, generators, n: int, C_body_from_ned=None) -> np.ndarray:
        """The fixes ψ̃ for the next n steps, (B, n, 1) rad: the true yaw at each step's end
        (``C_body_from_ned`` (B or 1, n, 3, 3) when the body turns) plus the noise; NaN (no fix)
        while the true |pitch| exceeds ``max_pitch_rad``."""
        C = self.C_body_from_ned[None, None] if C_body_from_ned is None else np.asarray(C_body_from_ned, float)
        yaw = np.arctan2(C[..., 0, 1], C[..., 0, 0])                 # C_nb[1, 0], C_nb[0, 0]
        steep = np.abs(C[..., 0, 2]) > np.sin(self.max_pitch_rad)    # |sin θ| = |C_nb[2, 0]|
        out = np.broadcast_to(np.where(steep, np.nan, yaw)[..., None], (len(generators), n, 1)).copy()
        if self.noise_rad > 0:
            out += self.noise_rad * _draw(generators, n, 1)
        return out

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray) -> np.ndarray:
        """z (B, 1): ``yaw(D_p^b) − ψ̃`` wrapped to [−π, π) (0 where there is no fix)."""
        d = np.arctan2(C_ned_from_body[:, 1, 0], C_ned_from_body[:, 0, 0])[:, None] - sample
        d -= 2 * np.pi * np.floor((d + np.pi) / (2 * np.pi))
        return np.where(np.isnan(sample), 0.0, d)


@dataclass(frozen=True)
class AidingSpec:
    """What the aiding measurements need (SI; NED and body axes; the plan builds it,
    ``Plan.aiding_spec``): :meth:`Aiding.of` turns it into the stacked measurements."""

    velocity_sigma_mps: float                       #: σ of the velocity measurement the filter assumes (R), m/s
    earth_rate_ned_rps: np.ndarray                  #: (3,) Ω_NED, rad/s (the lever arm's ω̂_nb^b)
    C_body_from_ned: np.ndarray                     #: (3, 3) the true attitude ``D_b^t`` (the magnetometer's m_b)
    n_states: int = N_STATES                        #: the filter's state count (later groups: zero columns of H)
    velocity_noise_mps: float = 0.0                 #: σ of the white noise simulated on z, m/s (0: none)
    lever_arm_m: np.ndarray | None = None           #: (3,) IMU from the centre of rotation, body axes, m; None: 0
    #: (3,) the centre's velocity variance per NED axis that R adds (a moving base), m²/s²; None: still
    centre_velocity_var_mps2: np.ndarray | None = None
    #: (3, n_states) the velocity rows' columns of the centre-velocity states (``v_c`` in NED:
    #: ``C_level`` on each in-phase state), None: the centre is in R or does not move
    centre_H: np.ndarray | None = None
    mag_field_ned_nT: np.ndarray | None = None      #: (3,) m_NED, nT; None: no magnetometer
    mag_sigma_nT: float = 0.0                       #: σ of each magnetometer axis, nT
    mag_errors: MagnetometerErrors | None = None    #: its constant errors (None: white noise only)
    #: ``(name, SI record)`` of each measurement a scenario section switched on that the fields
    #: above do not cover (the section's ``si()``, built by the plan; its row's ``build`` reads it)
    sections: tuple = ()

    def section(self, name: str):
        """The SI record of the measurement ``name`` (None: its section is off)."""
        return dict(self.sections).get(name)


@dataclass(frozen=True)
class MeasurementRow:
    """One kind of aiding measurement: everything about it that is not its physics.

    :data:`MEASUREMENTS` holds one row per :class:`Measurement` class; the stacked set's row
    count, labels, units, seed streams, whether its samples follow the true attitude, and the
    results file's ``meas`` coordinate all follow from it (``tests/test_architecture.py`` checks
    that every class implementing the protocol has its row, and every row its stream, unit and
    labels)."""

    name: str                       #: the parts' ``name``: the stem of its ``meas`` labels
    cls: type                       #: the class (a :class:`Measurement`)
    kinds: tuple[int, ...]          #: its branches of :func:`aiding_z_lanes`
    stream: str                     #: its seed stream (:func:`insalign.core.seeds.run_streams`)
    unit: str                       #: the unit of each component (SI, as stored)
    labels: tuple[str, ...]         #: its components: ``meas`` labels ``<name>_<label>``
    section: str | None             #: the scenario section that switches it on (None: always on)
    #: ``build(spec)``: the part from an :class:`AidingSpec`, or None when the spec leaves it off
    build: object
    needs_attitude: bool = False    #: its simulated samples follow the true attitude (a moving body)
    #: its H rows depend on the INS attitude: the loop's *measure* phase writes them per lane
    #: (:func:`aiding_rows_lanes`) and the update takes each lane's own rows
    attitude_rows: bool = False


def _velocity(spec: AidingSpec):
    return Velocity(spec.velocity_sigma_mps, spec.velocity_noise_mps, spec.lever_arm_m,
                    spec.centre_velocity_var_mps2, spec.earth_rate_ned_rps)


def _magnetometer(spec: AidingSpec):
    if spec.mag_field_ned_nT is None:
        return None
    return Magnetometer(spec.mag_field_ned_nT, spec.mag_sigma_nT, spec.C_body_from_ned, spec.mag_errors)


#: The measurement table, in stacking order (the ``meas`` axis: velocity first).
MEASUREMENTS: tuple[MeasurementRow, ...] = (
    MeasurementRow("velocity", Velocity, (VELOCITY, LEVER_ARM_VELOCITY), "velocity", "m/s", ("N", "E", "D"),
                   None, _velocity),
    MeasurementRow("magnetometer", Magnetometer, (MAGNETOMETER,), "mag", "nT", ("N", "E", "D"),
                   "magnetometer", _magnetometer, needs_attitude=True),
    MeasurementRow("heading_fix", HeadingFix, (HEADING_FIX,), "heading_fix", "rad", ("yaw",), "heading_fix",
                   lambda spec: None if spec.section("heading_fix") is None
                   else HeadingFix(spec.section("heading_fix"), spec.C_body_from_ned),
                   needs_attitude=True, attitude_rows=True),
)
_ROWS = {r.name: r for r in MEASUREMENTS}


def row_of(name: str) -> MeasurementRow:
    """The table row of the measurement called ``name`` (KeyError: none)."""
    return _ROWS[name]


def meas_labels(parts) -> tuple[tuple[str, str], ...]:
    """``(label, unit)`` of each stacked component, from the parts' ``(name, m)`` (a results file's
    ``meas`` coordinate): the table's labels and unit (a name not in the table: ``<name>_<i>``, no unit)."""
    out = []
    for name, m in parts:
        row = _ROWS.get(name)
        suffixes = row.labels if row is not None and len(row.labels) == m else tuple(str(i) for i in range(m))
        out += [(f"{name}_{x}", "" if row is None else row.unit) for x in suffixes]
    return tuple(out)


class Aiding:
    """The measurements of a plan, stacked in the order of :data:`MEASUREMENTS`."""

    def __init__(self, parts, n_states: int = N_STATES):
        self.parts = tuple(parts)
        self.m = sum(p.m for p in self.parts)
        self.n_states = n_states          #: the filter's state count (later groups: zero columns)

    @classmethod
    def of(cls, spec: AidingSpec) -> Aiding:
        """The stacked measurements of an aiding specification.

        Parameters
        ----------
        spec : AidingSpec
            σ, lever arm, the centre's motion variance and the magnetometer's field (SI; NED and
            body axes), and the filter's state count.

        Returns
        -------
        Aiding
            Each row's part of :data:`MEASUREMENTS` that the spec switches on, in the table's
            order: :class:`Velocity` (with its lever arm when set), then :class:`Magnetometer`
            when ``spec.mag_field_ned_nT`` is set, …
        """
        parts = (row.build(spec) for row in MEASUREMENTS)
        out = cls([p for p in parts if p is not None], spec.n_states)
        out.centre_H = spec.centre_H
        return out

    centre_H = None       #: (3, n) the centre states' columns of the velocity rows (None: none)

    def part(self, name: str):
        return next((p for p in self.parts if p.name == name), None)

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, self.n_states))
        H[:, :N_STATES] = np.concatenate([p.H for p in self.parts])
        r = 0
        for p in self.parts:            # a part's columns beyond the core (the magnetometer's errors)
            for c0, block in getattr(p, "extra_columns", ()):
                H[r:r + p.m, c0:c0 + block.shape[1]] = block
            r += p.m
        if self.centre_H is not None:            # z = ΔV + v_c: the velocity part is first
            H[0:3] += self.centre_H
        return H

    def draw_constants(self, streams) -> None:
        """Each part's per-run constants from the runs' streams (once per batch, before :meth:`samples`)."""
        for p in self.parts:
            if hasattr(p, "draw_constants"):
                p.draw_constants(streams)

    def true_states(self) -> dict:
        """``{state index: (B,) true value}`` of the parts' own error states (the magnetometer's)."""
        out = {}
        for p in self.parts:
            if hasattr(p, "true_states"):
                out.update(p.true_states())
        return out

    @property
    def R(self) -> np.ndarray:
        return np.concatenate([p.R for p in self.parts])

    @property
    def varies(self) -> bool:
        """H changes from step to step: a part's rows follow the attitude, or it has a rate of its own."""
        return self.attitude_rows or any(getattr(p, "every_steps", 1) > 1 for p in self.parts)

    def H_at(self, C_ned_from_body: np.ndarray, k: int) -> np.ndarray:
        """(m, n) H at step k for the attitude ``C_ned_from_body`` (3, 3) (``align covariance``'s
        linearisation): a part with ``rows_at`` evaluated there, zero rows for a part without a
        measurement at step k (``every_steps``)."""
        H = np.zeros((self.m, self.n_states))
        r = 0
        for p in self.parts:
            if k % getattr(p, "every_steps", 1) == 0:
                H[r:r + p.m, :N_STATES] = p.rows_at(C_ned_from_body) if hasattr(p, "rows_at") else p.H
            r += p.m
        return H

    def simulate(self, streams, n: int, C_body_from_ned=None) -> list:
        """Samples of every part for the next n steps (each (B, n, 3) or None); ``C_body_from_ned``
        (B or 1, n, 3, 3): the true attitude at each step's end when the body turns."""
        return [p.simulate([s[p.stream] for s in streams], n, C_body_from_ned) for p in self.parts]

    @property
    def part_rows(self) -> np.ndarray:
        """(k, 2) int: each part's kind and first row (what :func:`aiding_z_lanes` reads)."""
        rows = np.cumsum([0] + [p.m for p in self.parts])[:-1]
        return np.array([[p.kind, r] for p, r in zip(self.parts, rows, strict=True)], dtype=np.int64).reshape(-1, 2)

    @property
    def constants(self) -> np.ndarray:
        """(m,) the parts' constants side by side."""
        return np.concatenate([np.asarray(p.constants, float) for p in self.parts])

    @property
    def needs_rates(self) -> bool:
        """A part's z needs the gyros' rate at each step (:meth:`samples` then takes them)."""
        return any(p.needs_rates for p in self.parts)

    @property
    def needs_attitude(self) -> bool:
        """A part's simulated samples follow the true attitude (its row's ``needs_attitude``: the
        magnetometer's field in body axes)."""
        return any(_ROWS[p.name].needs_attitude for p in self.parts)

    @property
    def attitude_rows(self) -> bool:
        """A part's H rows depend on the INS attitude (its row's ``attitude_rows``)."""
        return any(_ROWS[p.name].attitude_rows for p in self.parts)

    @property
    def names(self) -> tuple[tuple[str, int], ...]:
        """``(name, m)`` of each part, in stacking order (what :func:`meas_labels` reads)."""
        return tuple((p.name, p.m) for p in self.parts)

    @property
    def labels(self) -> tuple[tuple[str, str], ...]:
        """``(label, unit)`` of each stacked component (the results' ``meas`` coordinate)."""
        return meas_labels(self.names)

    def samples(self, streams, n: int, rates=None, C_first=None, C_body_from_ned=None, k0: int = 0) -> np.ndarray:
        """(B, n, m) every part's samples side by side for the next n steps k0 + 1 … k0 + n (zeros
        for a part that draws none: its z kernel then adds exact zeros). ``rates`` (B, n, 3): the
        gyro rate at each step's end, and ``C_first`` (B, 3, 3) the coarse attitude, when
        :attr:`needs_rates`; ``C_body_from_ned`` (B or 1, n, 3, 3) the true attitude at each step's
        end when the body turns (None: it does not).

        NaN in a part's columns: no measurement at that step (a part with ``every_steps`` > 1 has
        one at the steps that are multiples of it; its simulate may leave others out too). Its
        kernels then give z = 0 and a zero H row, which the update passes over, and the engine
        records NaN for that innovation."""
        out = np.zeros((len(streams), n, self.m))
        r = 0
        for p, x in zip(self.parts, self.simulate(streams, n, C_body_from_ned), strict=True):
            if p.needs_rates:
                x = p.lever_samples(x, rates, C_first)
            if x is not None:
                out[:, :, r:r + p.m] = x
            every = getattr(p, "every_steps", 1)          # drawn at every step, so chunks do not matter
            if every > 1:
                out[:, (k0 + 1 + np.arange(n)) % every != 0, r:r + p.m] = np.nan
            r += p.m
        return out

    def z(self, v_ned, C_ned_from_body, samples) -> np.ndarray:
        """Stacked z (B, m) from the INS state after a step and each part's sample of that step."""
        return np.concatenate([p.z(v_ned, C_ned_from_body, s) for p, s in zip(self.parts, samples, strict=True)],
                              axis=-1)


# --- compiled per-lane forms -------------------------------------------------------------------

@kernel
def velocity_z_lanes(v, samples, col0, i, b0, nb, z, row0, W):
    """:meth:`Velocity.z` into rows row0..row0+2 of z (m, W): ``V_INS`` plus the noise in columns
    col0..col0+2 of samples (B, n, m) at step i of the chunk (zeros when none is simulated);
    lanes ≥ nb repeat run b0 + nb − 1."""
    for s in range(3):
        for w in range(W):
            z[row0 + s, w] = v[s, w] + samples[b0 + min(w, nb - 1), i, col0 + s]


def velocity_z_lanes_numpy(v, samples, col0, i, b0, nb, z, row0, W):
    """Plain twin of :func:`velocity_z_lanes`."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    z[row0:row0 + 3] = v + np.moveaxis(samples[bb, i, col0:col0 + 3], 0, -1)


@kernel
def lever_arm_velocity_z_lanes(v, C, samples, col0, i, b0, nb, z, row0, W):
    """:meth:`Velocity.z` with a lever arm into rows row0..row0+2 of z (m, W): ``V_INS − D_p^b s``
    with s (body axes, m/s) in columns col0..col0+2 of samples (B, n, m) at step i of the chunk."""
    for r in range(3):
        for w in range(W):
            bb = b0 + min(w, nb - 1)
            s = (C[r, 0, w] * samples[bb, i, col0] + C[r, 1, w] * samples[bb, i, col0 + 1]
                 + C[r, 2, w] * samples[bb, i, col0 + 2])
            z[row0 + r, w] = v[r, w] - s


def lever_arm_velocity_z_lanes_numpy(v, C, samples, col0, i, b0, nb, z, row0, W):
    """Plain twin of :func:`lever_arm_velocity_z_lanes`."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    Cb = np.ascontiguousarray(np.moveaxis(C, -1, 0))
    zb = (Cb @ np.ascontiguousarray(samples[bb, i, col0:col0 + 3])[..., None])[..., 0]
    z[row0:row0 + 3] = v - np.moveaxis(zb, 0, -1)


@kernel
def magnetometer_z_lanes(C, samples, col0, i, b0, nb, consts, z, row0, W):
    """:meth:`Magnetometer.z` into rows row0..row0+2 of z (m, W) from the INS attitudes
    C (3, 3, W), the samples m̃_b (nT) in columns col0..col0+2 of samples (B, n, m) at step i
    of the chunk, and m_NED in consts[row0:row0 + 3]."""
    for r in range(3):
        for w in range(W):
            bb = b0 + min(w, nb - 1)
            s = (C[r, 0, w] * samples[bb, i, col0] + C[r, 1, w] * samples[bb, i, col0 + 1]
                 + C[r, 2, w] * samples[bb, i, col0 + 2])
            z[row0 + r, w] = s - consts[row0 + r]


def magnetometer_z_lanes_numpy(C, samples, col0, i, b0, nb, consts, z, row0, W):
    """Plain twin of :func:`magnetometer_z_lanes`: ``D_p^b m̃_b − m_NED``."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    Cb = np.ascontiguousarray(np.moveaxis(C, -1, 0))
    zb = (Cb @ np.ascontiguousarray(samples[bb, i, col0:col0 + 3])[..., None])[..., 0] - consts[row0:row0 + 3]
    z[row0:row0 + 3] = np.moveaxis(zb, 0, -1)


@kernel
def heading_fix_z_lanes(C, samples, col0, i, b0, nb, z, row0, W):
    """:meth:`HeadingFix.z` into row row0 of z (m, W): the INS yaw atan2(C₁₀, C₀₀) of C (3, 3, W)
    less the fix in column col0 of samples (B, n, m) at step i, wrapped to [−π, π); 0 for a NaN
    fix (none at this step)."""
    for w in range(W):
        s = samples[b0 + min(w, nb - 1), i, col0]
        if np.isnan(s):
            z[row0, w] = 0.0
        else:
            d = np.arctan2(C[1, 0, w], C[0, 0, w]) - s
            z[row0, w] = d - 2 * np.pi * np.floor((d + np.pi) / (2 * np.pi))


def heading_fix_z_lanes_numpy(C, samples, col0, i, b0, nb, z, row0, W):
    """Plain twin of :func:`heading_fix_z_lanes`."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    Cb = np.ascontiguousarray(np.moveaxis(C, -1, 0))
    z[row0] = HeadingFix.z(None, None, Cb, samples[bb, i, col0:col0 + 1])[:, 0]


@kernel
def heading_fix_rows_lanes(C, samples, col0, i, b0, nb, Hl, row0, W):
    """Row row0 of Hl (m, c, W): :func:`heading_rows` of each lane's INS attitude C (3, 3, W) in
    the ψ columns (a zero row for a NaN fix)."""
    for w in range(W):
        if np.isnan(samples[b0 + min(w, nb - 1), i, col0]):
            for k in range(PSI0, PSI0 + 3):
                Hl[row0, k, w] = 0.0
        else:
            c00, c10, c20 = C[0, 0, w], C[1, 0, w], C[2, 0, w]
            h2 = c00 * c00 + c10 * c10
            Hl[row0, PSI0, w] = c20 * c00 / h2
            Hl[row0, PSI0 + 1, w] = c20 * c10 / h2
            Hl[row0, PSI0 + 2, w] = -1.0


def heading_fix_rows_lanes_numpy(C, samples, col0, i, b0, nb, Hl, row0, W):
    """Plain twin of :func:`heading_fix_rows_lanes`."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    h = heading_rows(np.moveaxis(C, -1, 0))                         # (W, 3)
    Hl[row0, PSI] = np.where(np.isnan(samples[bb, i, col0])[:, None], 0.0, h).T


@kernel
def aiding_z_lanes(parts, v, C, samples, consts, i, b0, nb, z, W):
    """The loop's *measure* phase: z (m, W) of the aiding set after step i of the chunk, each part
    (``parts`` (k, 2): kind, first row; :attr:`Aiding.part_rows`) on its rows, from its columns of
    samples (B, n, m) and consts (m,) (:meth:`Aiding.samples`, :attr:`Aiding.constants`)."""
    for j in range(parts.shape[0]):
        kind, r0 = parts[j, 0], parts[j, 1]
        if kind == VELOCITY:
            velocity_z_lanes(v, samples, r0, i, b0, nb, z, r0, W)
        elif kind == MAGNETOMETER:
            magnetometer_z_lanes(C, samples, r0, i, b0, nb, consts, z, r0, W)
        elif kind == LEVER_ARM_VELOCITY:
            lever_arm_velocity_z_lanes(v, C, samples, r0, i, b0, nb, z, r0, W)
        elif kind == HEADING_FIX:
            heading_fix_z_lanes(C, samples, r0, i, b0, nb, z, r0, W)


def aiding_z_lanes_numpy(parts, v, C, samples, consts, i, b0, nb, z, W):
    """Plain twin of :func:`aiding_z_lanes`."""
    for kind, r0 in parts:
        if kind == VELOCITY:
            velocity_z_lanes_numpy(v, samples, r0, i, b0, nb, z, r0, W)
        elif kind == MAGNETOMETER:
            magnetometer_z_lanes_numpy(C, samples, r0, i, b0, nb, consts, z, r0, W)
        elif kind == LEVER_ARM_VELOCITY:
            lever_arm_velocity_z_lanes_numpy(v, C, samples, r0, i, b0, nb, z, r0, W)
        elif kind == HEADING_FIX:
            heading_fix_z_lanes_numpy(C, samples, r0, i, b0, nb, z, r0, W)


@kernel
def aiding_rows_lanes(parts, C, Hc, samples, i, b0, nb, Hl, W):
    """The *measure* phase's rows when a part's H depends on the INS attitude
    (:attr:`Aiding.attitude_rows`): Hl (m, c, W) is H_c (m, c) for every lane, then each such
    part writes its own rows from the INS attitudes C (3, 3, W) (a zero row where its sample at
    step i is NaN: no measurement)."""
    for a in range(Hc.shape[0]):
        for k in range(Hc.shape[1]):
            for w in range(W):
                Hl[a, k, w] = Hc[a, k]
    for j in range(parts.shape[0]):
        kind, r0 = parts[j, 0], parts[j, 1]
        if kind == HEADING_FIX:
            heading_fix_rows_lanes(C, samples, r0, i, b0, nb, Hl, r0, W)


def aiding_rows_lanes_numpy(parts, C, Hc, samples, i, b0, nb, Hl, W):
    """Plain twin of :func:`aiding_rows_lanes`."""
    Hl[...] = Hc[..., None]
    for kind, r0 in parts:
        if kind == HEADING_FIX:
            heading_fix_rows_lanes_numpy(C, samples, r0, i, b0, nb, Hl, r0, W)
