"""The true error states of the fed-back sensor terms (pure functions of a batch's set-up, the
runs' drawn constants and the EKF's accumulated calibration): what the compensation leaves of
each turn-on bias, drift, scale factor, misalignment and k₂. The recorder of
:mod:`insalign.engine.batch` writes them into the truth it records."""

from __future__ import annotations

import numpy as np

from insalign.core.states import (
    ACCEL_K2,
    ACCEL_MISALIGNMENT,
    ACCEL_SCALE,
    BIAS,
    CAL_ACCEL_SCALE,
    CAL_BIAS,
    CAL_DRIFT,
    CAL_GYRO_SCALE,
    DRIFT,
    GYRO_MISALIGNMENT,
    GYRO_SCALE,
    calibration_pairs,
)
from insalign.physics.sensor_model import calibration_gain


def sensor_truth(s, truth, bias, drift, calib) -> None:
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

def matrix_truth(s, truth, bias, drift, calib) -> None:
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

