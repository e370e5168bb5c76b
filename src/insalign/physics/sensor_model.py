"""The sensor matrices of the IMU error model and the EKF's compensation with them.

One convention (docs/imu-model.md §1a, :mod:`insalign.physics.calibration`)::

    ω̃ = (I + M_g) ω + b_g ,   f̃ = (I + M_a) f + b_a + k₂ ⊙ f²

the diagonal of M the scale factors, the off-diagonal terms the axis misalignments (M[i, j]: sensor
i's sensitivity to axis j; the body frame is the accelerometer triad's, so M_a is lower-triangular)
in the component order of the state groups (:data:`insalign.core.states.GYRO_MISALIGNMENT`,
:data:`~insalign.core.states.ACCEL_MISALIGNMENT`). The simulator (:mod:`insalign.physics.imu`) draws
the terms per run (:func:`draw_calibration_terms`, the ``calibration`` stream) and senses through
:func:`calibration_gain`; the EKF inverts the model with its accumulated calibration
(:func:`compensate_lanes`, the loop's *calibrate* phase, and its plain twin).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from insalign.core.jit import kernel
from insalign.core.states import (
    CAL_ACCEL_SCALE,
    CAL_BIAS,
    CAL_DRIFT,
    CAL_GYRO_SCALE,
    calibration_pairs,
)

if TYPE_CHECKING:
    from insalign.physics.imu_spec import SensorSpec


def calibration_gain(scale_factor: np.ndarray, misalignment: np.ndarray) -> np.ndarray:
    """``I + blockdiag(M_g, M_a)`` (..., 6, 6) from the scale factors (..., 6) ``[s_g | s_a]`` and the
    misalignments (..., 9) (:func:`calibration_pairs` order), 1: the sensed ``[ω̃ | f̃]`` is this
    times the true ``[ω | f]`` plus the biases (and k₂ ⊙ f²)."""
    sf = np.asarray(scale_factor, float)
    mis = np.asarray(misalignment, float)
    G = np.zeros(np.broadcast_shapes(sf.shape[:-1], mis.shape[:-1]) + (6, 6))
    i = np.arange(6)
    G[..., i, i] = 1.0 + sf
    for k, (r, c) in enumerate(calibration_pairs()):
        G[..., r, c] = mis[..., k]
    return G


#: :func:`calibration_pairs` as an array (the compiled compensation's constant)
_PAIRS = np.array(calibration_pairs(), dtype=np.int64)


def draw_calibration_terms(spec: SensorSpec, generators) -> tuple[np.ndarray, np.ndarray]:
    """Per-run misalignments and k₂ of the IMU spec from each run's ``calibration`` stream (12
    normals per run, always: 9 misalignments then 3 k₂, whichever terms are set).

    Parameters
    ----------
    spec : SensorSpec
        Its ``misalignment``, ``misalignment_sigma`` (9,) (1) and ``k2``, ``k2_sigma`` (3,) (1/(m/s²)).
    generators : list of numpy.random.Generator
        Each run's ``calibration`` stream.

    Returns
    -------
    misalignment : ndarray, shape (B, 9)
        ``[M_g xy … zy | M_a yx, zx, zy]`` = fixed + σ z, 1 (body axes: the accelerometer triad's).
    k2 : ndarray, shape (B, 3)
        k₂ = fixed + σ z, 1/(m/s²).
    """
    z = np.stack([g.standard_normal(12) for g in generators]) if len(generators) else np.zeros((0, 12))
    return spec.misalignment + spec.misalignment_sigma * z[:, 0:9], spec.k2 + spec.k2_sigma * z[:, 9:12]


@kernel
def compensate_lanes(a, f, calib, cg, T, W):
    """Sensor compensation with the EKF's accumulated calibration ``calib = [Σ∇̂ | Σε̂ (| Σŝ_a | Σŝ_g
    (| Σm̂_g | Σm̂_a | Σk̂₂))]`` (n_cal, W) (state order, m/s², rad/s, 1, 1/(m/s²)): the inverse of the
    sensor model ``x̃ = (1 + s) x + b``, ``α ← (α − Σε̂ T)/(1 + Σŝ_g)``, ``Δβ ← (Δβ − Σ∇̂ T)/(1 + Σŝ_a)``,
    for the step's four samples a, f (4, 3, W) in place. With misalignments or k₂ (``cg`` (3,): the
    first calibration index of m_g, m_a, k₂, −1 absent) the full ``x̃ = (I + M) x + b (+ k₂ ⊙ f²)``:
    ``α ← K̂_g⁻¹ (α − Σε̂ T)``, ``Δβ ← K̂_a⁻¹ (Δβ − Σ∇̂ T − Σk̂₂ ⊙ Δβ²/T)``, K̂ = I + M̂."""
    scaled = calib.shape[0] > 6
    if cg[0] < 0 and cg[1] < 0 and cg[2] < 0:
        for s in range(4):
            for c in range(3):
                for w in range(W):
                    a[s, c, w] = a[s, c, w] - calib[3 + c, w] * T
                    f[s, c, w] = f[s, c, w] - calib[c, w] * T
                    if scaled:
                        a[s, c, w] = a[s, c, w] / (1.0 + calib[9 + c, w])
                        f[s, c, w] = f[s, c, w] / (1.0 + calib[6 + c, w])
        return
    K = np.zeros((6, 6))
    Ki = np.empty((2, 3, 3))
    y = np.empty(3)
    for w in range(W):
        for c in range(6):
            for d in range(6):
                K[c, d] = 0.0
        for c in range(3):
            K[c, c] = 1.0 + calib[9 + c, w]
            K[3 + c, 3 + c] = 1.0 + calib[6 + c, w]
        for k in range(9):
            src = cg[0] + k if k < 6 else cg[1] + k - 6
            if (k < 6 and cg[0] >= 0) or (k >= 6 and cg[1] >= 0):
                K[_PAIRS[k, 0], _PAIRS[k, 1]] = calib[src, w]
        for t in range(2):                       # the 3×3 inverses by the adjugate
            o = 3 * t
            a00, a01, a02 = K[o, o], K[o, o + 1], K[o, o + 2]
            a10, a11, a12 = K[o + 1, o], K[o + 1, o + 1], K[o + 1, o + 2]
            a20, a21, a22 = K[o + 2, o], K[o + 2, o + 1], K[o + 2, o + 2]
            c00, c01, c02 = a11 * a22 - a12 * a21, a12 * a20 - a10 * a22, a10 * a21 - a11 * a20
            det = a00 * c00 + a01 * c01 + a02 * c02
            Ki[t, 0, 0], Ki[t, 1, 0], Ki[t, 2, 0] = c00 / det, c01 / det, c02 / det
            Ki[t, 0, 1] = (a02 * a21 - a01 * a22) / det
            Ki[t, 1, 1] = (a00 * a22 - a02 * a20) / det
            Ki[t, 2, 1] = (a01 * a20 - a00 * a21) / det
            Ki[t, 0, 2] = (a01 * a12 - a02 * a11) / det
            Ki[t, 1, 2] = (a02 * a10 - a00 * a12) / det
            Ki[t, 2, 2] = (a00 * a11 - a01 * a10) / det
        for s in range(4):
            for c in range(3):
                y[c] = a[s, c, w] - calib[3 + c, w] * T
            for c in range(3):
                a[s, c, w] = Ki[0, c, 0] * y[0] + Ki[0, c, 1] * y[1] + Ki[0, c, 2] * y[2]
            for c in range(3):
                y[c] = f[s, c, w] - calib[c, w] * T
                if cg[2] >= 0:
                    y[c] = y[c] - calib[cg[2] + c, w] * f[s, c, w] * f[s, c, w] / T
            for c in range(3):
                f[s, c, w] = Ki[1, c, 0] * y[0] + Ki[1, c, 1] * y[1] + Ki[1, c, 2] * y[2]


def compensate_lanes_numpy(a, f, calib, cg, T, W):
    """Plain twin of :func:`compensate_lanes`."""
    if cg[0] < 0 and cg[1] < 0 and cg[2] < 0:
        a -= (calib[CAL_DRIFT] * T)[None]
        f -= (calib[CAL_BIAS] * T)[None]
        if calib.shape[0] > 6:
            a /= 1.0 + calib[CAL_GYRO_SCALE][None]
            f /= 1.0 + calib[CAL_ACCEL_SCALE][None]
        return
    sf = np.concatenate([calib[CAL_GYRO_SCALE], calib[CAL_ACCEL_SCALE]]).T             # (W, 6) [gyro | accel]
    mis = np.zeros((W, 9))
    if cg[0] >= 0:
        mis[:, 0:6] = calib[cg[0]:cg[0] + 6].T
    if cg[1] >= 0:
        mis[:, 6:9] = calib[cg[1]:cg[1] + 3].T
    K = calibration_gain(sf, mis)                                                       # (W, 6, 6)
    ya = a - (calib[CAL_DRIFT] * T)[None]
    yf = f - (calib[CAL_BIAS] * T)[None]
    if cg[2] >= 0:
        yf = yf - calib[cg[2]:cg[2] + 3][None] * f * f / T
    a[...] = np.einsum("wij,sjw->siw", np.linalg.inv(K[:, 0:3, 0:3]), ya)
    f[...] = np.einsum("wij,sjw->siw", np.linalg.inv(K[:, 3:6, 3:6]), yf)
