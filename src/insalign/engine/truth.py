"""Truth reconstruction: the true error state of a batch's records (pure functions of typed inputs).

* :class:`SensorTruth` — the runs' drawn sensor constants the bias and calibration states
  estimate (:func:`sensor_constants` reads them off the IMU source once, at set-up);
* :func:`record_sensor_errors` → :class:`RecordSensors` — the true bias and drift at the records
  (constant, or varying in time) and their Gauss–Markov part;
* :func:`sensor_truth` / :func:`matrix_truth` — what the EKF's accumulated calibration leaves of
  each turn-on bias, drift, scale factor, misalignment and k₂;
* :func:`true_state` — the whole true error state ``[V_INS, Ψ_k, ∇_b, ε_b, …]`` of the records;
* :func:`post_reset_errors` — the EKF's posterior error after a reset.

The recorder (:mod:`insalign.engine.recorder`) calls them; nothing here draws or mutates its inputs
(except the ``truth`` array the two ``*_truth`` functions fill).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from insalign.core.states import (
    ACCEL_INSTABILITY,
    ACCEL_K2,
    ACCEL_MISALIGNMENT,
    ACCEL_SCALE,
    BIAS,
    CAL_ACCEL_SCALE,
    CAL_BIAS,
    CAL_DRIFT,
    CAL_GYRO_SCALE,
    CENTRE_GROUPS,
    DRIFT,
    GYRO_MISALIGNMENT,
    GYRO_SCALE,
    IMU_ACCEL,
    IMU_GYRO,
    PSI,
    SECOND_ORDER,
    StateLayout,
    V,
    calibration_pairs,
)
from insalign.physics.error_model import misalignment
from insalign.physics.imu_source import ImuSource
from insalign.physics.second_order import second_order_term
from insalign.physics.sensor_model import calibration_gain


@dataclass(frozen=True)
class SensorTruth:
    """The runs' true sensor constants that the bias (and calibration) states estimate (SI, body
    frame, B runs).

    At rest the bias states estimate the effective constants (turn-on bias + scale factor × true
    value); with scale-factor states the turn-on values, the scale factors being states of their
    own, and a misalignment or k₂ without states of its own stays in the bias truth (its constant
    at rest).

    Attributes
    ----------
    layout : StateLayout
        The filter's state layout.
    bias, drift : ndarray, shape (B, 3)
        What the accelerometer bias (m/s²) and gyro drift (rad/s) states estimate.
    bias_effective, drift_effective : ndarray, shape (B, 3) or None
        The source's effective constants at rest (``ImuSource.bias`` / ``drift``; None: a
        recording without a truth).
    scale : ndarray, shape (B, 6) or None
        The scale factors ``[s_a | s_g]`` (state order), None without scale-factor states.
    misalignment : ndarray, shape (B, 9) or None
        The misalignments (with misalignment states), else None.
    k2 : ndarray, shape (B, 3) or None
        The accelerometers' k₂, s²/m (with k₂ states), else None.
    """

    layout: StateLayout
    bias: np.ndarray | None
    drift: np.ndarray | None
    bias_effective: np.ndarray | None
    drift_effective: np.ndarray | None
    scale: np.ndarray | None = None
    misalignment: np.ndarray | None = None
    k2: np.ndarray | None = None


def sensor_constants(imu: ImuSource, layout: StateLayout, B: int) -> SensorTruth:
    """The :class:`SensorTruth` of the B runs of the IMU source ``imu`` for the state ``layout``."""
    bias, drift = imu.bias, imu.drift
    scale = mis_truth = k2_truth = None
    if layout.has(ACCEL_SCALE):
        bias, drift = imu.bias_turn_on, imu.drift_turn_on
        sf = np.zeros((B, 6)) if imu.scale_factor is None else imu.scale_factor
        scale = np.concatenate([sf[:, IMU_ACCEL], sf[:, IMU_GYRO]], axis=1)   # → state order
        mis, k2 = getattr(imu, "misalignment", None), getattr(imu, "k2", None)
        if layout.has(GYRO_MISALIGNMENT):
            mis_truth = np.zeros((B, 9)) if mis is None else mis
        elif getattr(imu, "drift_misalignment", None) is not None:
            drift = drift + imu.drift_misalignment
            bias = bias + imu.bias_misalignment
        if layout.has(ACCEL_K2):
            k2_truth = np.zeros((B, 3)) if k2 is None else k2
        elif getattr(imu, "bias_k2", None) is not None:
            bias = bias + imu.bias_k2
    return SensorTruth(layout, bias, drift, imu.bias, imu.drift, scale, mis_truth, k2_truth)


class RecordSensors(NamedTuple):
    """The true sensor errors the states estimate at r records (:func:`record_sensor_errors`)."""

    bias: np.ndarray                  #: (B, r or 1, 3) accelerometer bias, m/s² (1: constant)
    drift: np.ndarray                 #: (B, r or 1, 3) gyro drift, rad/s
    gm: np.ndarray | None             #: (B, r or 1, 6) the instability states' part [∇_GM | ε_GM], None: no such states

    def at(self, rows: np.ndarray) -> RecordSensors:
        """The same at the records ``rows`` (a mask or indices over r; constants stay as they are)."""
        def pick(a):
            return a if a is None or a.shape[1] == 1 else a[:, rows]
        return RecordSensors(pick(self.bias), pick(self.drift), pick(self.gm))


def record_sensor_errors(c: SensorTruth, sensor: np.ndarray | None, instability: np.ndarray | None) -> RecordSensors:
    """The true bias and drift the states estimate at the records, and the Gauss–Markov part of
    the instability states.

    ``sensor`` (B, r, 6): the true sensor errors ``[ε | ∇]`` at the records when they vary in time,
    None: the constants; ``instability`` (B, r, 6): their Gauss–Markov part ``[ε_GM | ∇_GM]``."""
    if sensor is None:
        bias, drift = c.bias[:, None], c.drift[:, None]
    else:
        bias, drift = sensor[..., IMU_ACCEL], sensor[..., IMU_GYRO]
        if c.scale is not None:           # the scale factors are states of their own: not s ⊙ (f, ω) at rest
            bias = bias - (c.bias_effective - c.bias)[:, None]
            drift = drift - (c.drift_effective - c.drift)[:, None]
    gm = None
    if c.layout.has(ACCEL_INSTABILITY):      # the turn-on part is the rest ([accel | gyro] states)
        gm = (np.zeros(bias.shape[:1] + (1, 6)) if instability is None
              else np.concatenate([instability[..., IMU_ACCEL], instability[..., IMU_GYRO]], axis=-1))
        bias, drift = bias - gm[..., 0:3], drift - gm[..., 3:6]
    return RecordSensors(bias, drift, gm)


def true_state(c: SensorTruth, sens: RecordSensors, v, q, q_true, v_true, calib, *, gravity_ned, aiding_states,
               centre) -> np.ndarray:
    """The true error state (B, r, n) of r records.

    Parameters
    ----------
    c : SensorTruth
        The runs' sensor constants.
    v : ndarray, shape (B, r, 3)
        The INS velocity, NED, m/s.
    q : ndarray, shape (B, r, 4)
        The INS attitude ``q_ned_from_body``.
    q_true : ndarray, shape (4,), (r, 4) or (B, r, 4)
        The true attitude ``q_ned_from_body``.
    v_true : ndarray, shape (B, r, 3) or None
        A moving base's true velocity, NED, m/s (None: at rest).
    sens : RecordSensors
        The true sensor errors at the records (:func:`record_sensor_errors`).
    calib : ndarray, shape (B, r or 1, n_cal)
        The EKF's accumulated calibration before the update (zero for the LKF).
    gravity_ned : ndarray, shape (3,)
        ``g_NED``, m/s² (the second-order states' ``f = −g``).
    aiding_states : dict of int to ndarray (B,)
        The aiding's own constants by state index (δD, hard iron).
    centre : ndarray, shape (B, r, 3, 2) or None
        The centre oscillators' true states (None: zeros; a recording knows no centre motion).
    """
    lay = c.layout
    truth = np.empty(v.shape[:2] + (lay.n,))
    truth[..., V] = v if v_true is None else v - v_true
    truth[..., PSI] = misalignment(q, q_true)
    sensor_truth(c, truth, sens.bias, sens.drift, calib)
    if lay.has(SECOND_ORDER):
        truth[..., lay.slice(SECOND_ORDER)] = second_order_term(truth[..., PSI], -gravity_ned)
    if sens.gm is not None:
        truth[..., lay.gauss_markov] = sens.gm
    for i, value in aiding_states.items():
        truth[..., i] = value[:, None]
    for k in lay.centre_axes:
        truth[..., lay.slice(CENTRE_GROUPS[k])] = 0.0 if centre is None else centre[:, :, k]
    return truth


def post_reset_errors(c: SensorTruth, sens: RecordSensors, e, truth, q_true, q_post, psi_hat_post, calib_post, *,
                      gravity_ned) -> np.ndarray:
    """The EKF's posterior errors (B, r', n) at its r' reset records, from ``e`` (B, r', n), the
    posterior estimate minus the ``truth`` (B, r', n) of those records.

    After a reset: ``e_ΔV = ΔV̂⁺ − V_INS,k`` (the error P describes; the assignment's −V_INS is
    −truth_ΔV), e_ψ of the corrected attitude ``q_post`` (B, r', 4) against ``q_true`` (4,),
    (r', 4) or (B, r', 4), the fed-back sensor states' ``e = −(what is left after the new
    calibration calib_post)`` (B, r', n_cal), e_c of the c moved to the new attitude (``psi_hat_post``
    (B, r', 3) the ψ̂⁺ the reset applied); ``sens`` the true sensor errors at those records
    (:meth:`RecordSensors.at`)."""
    lay = c.layout
    e = e.copy()
    psi_post = misalignment(q_post, q_true)
    e[..., PSI] = -psi_post
    left = np.empty_like(e)
    sensor_truth(c, left, sens.bias, sens.drift, calib_post)
    cal = list(lay.calibration_states)
    e[..., cal] = -left[..., cal]
    if lay.has(SECOND_ORDER):
        sl = lay.slice(SECOND_ORDER)
        f = -gravity_ned
        c_post = e[..., sl] + truth[..., sl]              # ĉ⁺ before the move
        c_hat = c_post - second_order_term(psi_hat_post, f)
        e[..., sl] = c_hat - second_order_term(psi_post, f)
    return e


def sensor_truth(s: SensorTruth, truth, bias, drift, calib) -> None:
    """The true fed-back sensor states in ``truth`` (..., n): what the calibration ``calib``
    leaves of the turn-on bias, drift (and scale factors) — exactly, for the compensation
    ``(x̃ − b̂)/(1 + ŝ)`` of :func:`insalign.physics.imu.compensate_lanes`: ``(b − b̂)/(1 + ŝ)`` and
    ``(s − ŝ)/(1 + ŝ)`` (the LKF's calibration is zero)."""
    if s.scale is None:
        truth[..., BIAS] = bias - calib[..., CAL_BIAS]
        truth[..., DRIFT] = drift - calib[..., CAL_DRIFT]
        return
    if s.misalignment is not None or s.k2 is not None:
        matrix_truth(s, truth, bias, drift, calib)
        return
    sa = s.layout.slice(ACCEL_SCALE)
    sg = s.layout.slice(GYRO_SCALE)
    ka, kg = 1.0 + calib[..., CAL_ACCEL_SCALE], 1.0 + calib[..., CAL_GYRO_SCALE]
    truth[..., BIAS] = (bias - calib[..., CAL_BIAS]) / ka
    truth[..., DRIFT] = (drift - calib[..., CAL_DRIFT]) / kg
    truth[..., sa] = (s.scale[:, None, 0:3] - calib[..., CAL_ACCEL_SCALE]) / ka
    truth[..., sg] = (s.scale[:, None, 3:6] - calib[..., CAL_GYRO_SCALE]) / kg


def matrix_truth(s: SensorTruth, truth, bias, drift, calib) -> None:
    """:func:`sensor_truth` with misalignment or k₂ states, for the compensation
    ``K̂⁻¹ (x̃ − b̂ (− k̂₂ ⊙ f̃²))`` (K̂ = I + M̂, :func:`insalign.physics.sensor_model.compensate_lanes`):
    the compensated sensor is ``x + K̂⁻¹(M − M̂) x + K̂⁻¹(b − b̂) (+ K̂⁻¹ diag(k₂ − k̂₂) f²)``, so the
    residual matrix's diagonal and off-diagonal terms are the scale-factor and misalignment
    truths, ``K̂⁻¹(b − b̂)`` the bias and drift, and ``(k₂ − k̂₂)/(K̂_a)_ii`` the k₂ (to O(M k₂))."""
    lay = s.layout
    B = truth.shape[0]
    zero9 = np.zeros((B, 9))
    m_true = zero9 if s.misalignment is None else s.misalignment
    sf_true = np.concatenate([s.scale[:, 3:6], s.scale[:, 0:3]], axis=1)            # → [gyro | accel]
    K = calibration_gain(sf_true, m_true)[:, None]                                 # (B, 1, 6, 6)
    cal = np.broadcast_to(calib, truth.shape[:2] + calib.shape[2:])
    sf_hat = np.concatenate([cal[..., CAL_GYRO_SCALE], cal[..., CAL_ACCEL_SCALE]], axis=-1)
    m_hat = np.zeros(cal.shape[:-1] + (9,))
    if s.misalignment is not None:
        g0, a0 = lay.calibration_start(GYRO_MISALIGNMENT), lay.calibration_start(ACCEL_MISALIGNMENT)
        m_hat[..., 0:6], m_hat[..., 6:9] = cal[..., g0:g0 + 6], cal[..., a0:a0 + 3]
    Kinv = np.linalg.inv(calibration_gain(sf_hat, m_hat))                          # (B, r, 6, 6)
    R = Kinv @ (K - calibration_gain(sf_hat, m_hat))
    b = np.concatenate([np.broadcast_to(drift, cal.shape[:-1] + (3,)) - cal[..., CAL_DRIFT],
                        np.broadcast_to(bias, cal.shape[:-1] + (3,)) - cal[..., CAL_BIAS]], axis=-1)
    br = (Kinv @ b[..., None])[..., 0]
    truth[..., DRIFT], truth[..., BIAS] = br[..., 0:3], br[..., 3:6]
    d = np.diagonal(R, axis1=-2, axis2=-1)
    truth[..., lay.slice(GYRO_SCALE)], truth[..., lay.slice(ACCEL_SCALE)] = d[..., 0:3], d[..., 3:6]
    if s.misalignment is not None:
        pairs = calibration_pairs()
        m_res = np.stack([R[..., r, c] for r, c in pairs], axis=-1)
        truth[..., lay.slice(GYRO_MISALIGNMENT)], truth[..., lay.slice(ACCEL_MISALIGNMENT)] = (m_res[..., 0:6],
                                                                                              m_res[..., 6:9])
    if s.k2 is not None:
        k0 = lay.calibration_start(ACCEL_K2)
        ka = np.diagonal(Kinv, axis1=-2, axis2=-1)[..., 3:6]
        truth[..., lay.slice(ACCEL_K2)] = (s.k2[:, None] - cal[..., k0:k0 + 3]) * ka

