"""TRIAD coarse alignment from window-averaged accelerometer and gyro outputs.

Reference vectors in NED: specific force ``−g_NED`` (primary, trusted fully) and Earth rate
``Ω_NED``; body vectors: the window means of the measured specific force and angular rate.
With perfect sensors the result is exact. To first order its error (ψ of the computed frame)
is ``ψ_N = ∇_E/g, ψ_E = −∇_N/g, ψ_D = ε_E/(Ω cos λ) − tan λ ∇_E/g`` (∇, ε resolved in NED).
"""

from __future__ import annotations

import math

import numpy as np

from insalign.core.rotations import rotvec_from_C
from insalign.core.states import BIAS, DRIFT, N_STATES, PSI, V


def _triad_frame(v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """Orthonormal triad [t1 t2 t3] as columns: t1 ∥ v1, t2 ∥ v1×v2, t3 = t1×t2; shape (..., 3, 3)."""
    t1 = v1 / np.linalg.norm(v1, axis=-1, keepdims=True)
    t2 = np.cross(v1, v2)
    t2 /= np.linalg.norm(t2, axis=-1, keepdims=True)
    t3 = np.cross(t1, t2)
    return np.stack([t1, t2, t3], axis=-1)


def triad(f_body: np.ndarray, w_body: np.ndarray, f_ned: np.ndarray, w_ned: np.ndarray) -> np.ndarray:
    """Body-to-NED DCM ``C_ned_from_body`` (the INS's initial ``D_p^b``) from two vector pairs.

    Parameters
    ----------
    f_body, w_body : ndarray, shape (..., 3)
        Mean specific force (m/s²) and angular rate (rad/s) measured in body axes.
    f_ned, w_ned : ndarray, shape (3,)
        The same vectors in NED: ``−g_NED`` and ``Ω_NED``.
    """
    Mb = _triad_frame(f_body, w_body)
    Mn = _triad_frame(np.broadcast_to(f_ned, np.shape(f_body)), np.broadcast_to(w_ned, np.shape(w_body)))
    return Mn @ np.swapaxes(Mb, -1, -2)


def triad_from_increments(dtheta: np.ndarray, dv: np.ndarray, imu_dt_s: float,
                          gravity_ned: np.ndarray, earth_rate_ned: np.ndarray) -> np.ndarray:
    """TRIAD over a window of increments, shape (B, n, 3) each; returns (B, 3, 3) ``C_ned_from_body``."""
    n = dtheta.shape[-2]
    f_b, w_b = np.zeros(dv.shape[:-2] + (3,)), np.zeros(dtheta.shape[:-2] + (3,))
    for j in range(n):  # sequential sums: the same bits for a run whatever the batch layout
        f_b += dv[..., j, :]
        w_b += dtheta[..., j, :]
    f_b /= n * imu_dt_s
    w_b /= n * imu_dt_s
    return triad(f_b, w_b, -np.asarray(gravity_ned), np.asarray(earth_rate_ned))


def error_jacobians(C_body_from_ned: np.ndarray, gravity_ned: np.ndarray, earth_rate_ned: np.ndarray,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """First-order TRIAD error map: ``ψ0 ≈ J_f δf_b + J_w δω_b``, about the attitude(s)
    ``C_body_from_ned`` (3, 3) or (..., 3, 3) → J_f, J_w of the same leading shape.

    ``δf_b`` (m/s²) and ``δω_b`` (rad/s) are the errors of the window-mean specific force and
    angular rate in body axes (bias + mean noise, drift + mean noise); ψ0 (rad, NED) is the
    misalignment of the TRIAD frame, ``D_p^b D_b^t = exp(−[ψ0×])``. Computed by central
    differences of :func:`triad` about the vectors the attitude would sense (exact to first order
    at any site); the closed form is ``ψ_N = ∇_E/g, ψ_E = −∇_N/g, ψ_D = ε_E/(Ω cos λ) − tan λ ∇_E/g``.

    A filter evaluates them at the attitude it knows — its own TRIAD result — not at the true
    one (which would correlate P(0) with an attitude no filter has; docs/algorithms.md).
    """

    C_bn = np.asarray(C_body_from_ned, float)
    f_n, w_n = -np.asarray(gravity_ned, float), np.asarray(earth_rate_ned, float)
    f_b, w_b = C_bn @ f_n, C_bn @ w_n

    def psi(df, dw):
        C_nb_triad = triad(f_b + df, w_b + dw, f_n, w_n)
        # D_p^t = D_p^b D_b^t = exp(−[ψ×])
        return -rotvec_from_C(C_nb_triad @ C_bn)

    J_f, J_w = np.empty(C_bn.shape), np.empty(C_bn.shape)
    hf, hw = 1e-5 * np.linalg.norm(f_n), 1e-5 * np.linalg.norm(w_n)
    zero = np.zeros(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.0
        J_f[..., :, i] = (psi(hf * e, zero) - psi(-hf * e, zero)) / (2 * hf)
        J_w[..., :, i] = (psi(zero, hw * e) - psi(zero, -hw * e)) / (2 * hw)
    return J_f, J_w


def steady_state_misalignment(C_body_from_ned: np.ndarray, accel_bias_body: np.ndarray, gyro_drift_body: np.ndarray,
                              gravity_mps2: float, latitude_rad: float, earth_rate_ned: np.ndarray) -> np.ndarray:
    """First-order TRIAD / velocity-only equilibrium misalignment Ψ_ss (rad, NED), shape (3,).

    ``ψ_N = ∇_E/g``, ``ψ_E = −∇_N/g``, ``ψ_D = ε_E/(Ω cos λ) − tan λ · ∇_E/g`` with the bias ∇
    (m/s²) and drift ε (rad/s), given in body axes, resolved in NED by ``C_ned_from_body =
    C_body_from_nedᵀ``; g in m/s², λ in rad, Ω = ‖earth_rate_ned‖ (rad/s). This is the *true*
    misalignment the INS settles at; along these unobservable directions the estimate stays at
    its prior mean 0, so the mean estimation error ``x̂ − x`` tends to ``−Ψ_ss``.
    """
    g, lat = float(gravity_mps2), float(latitude_rad)
    C_ned_from_body = np.asarray(C_body_from_ned).T
    bias_ned = C_ned_from_body @ np.asarray(accel_bias_body, dtype=float)
    drift_ned = C_ned_from_body @ np.asarray(gyro_drift_body, dtype=float)
    omega = float(np.linalg.norm(earth_rate_ned))
    return np.array([bias_ned[1] / g, -bias_ned[0] / g,
                     drift_ned[1] / (omega * math.cos(lat)) - math.tan(lat) * bias_ned[1] / g])


def steady_state_sigma(C_body_from_ned: np.ndarray, P_bias_drift: np.ndarray, gravity_mps2: float,
                       latitude_rad: float, earth_rate_ned: np.ndarray) -> np.ndarray:
    """σ (3,) (rad, NED) of :func:`steady_state_misalignment` for biases of covariance
    ``P_bias_drift`` (6, 6): [∇_b (m/s²), ε_b (rad/s)], body axes. Ψ_ss is linear in them: its
    map L (3, 6) is read off the closed form column by column and σ² = diag(L P Lᵀ). This is the
    one-attitude floor of a velocity-aided alignment: tilt ∇/g, heading ε_E/(Ω cos λ) − tan λ ∇_E/g."""
    L = np.empty((3, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1.0
        L[:, j] = steady_state_misalignment(C_body_from_ned, e[:3], e[3:], gravity_mps2, latitude_rad, earth_rate_ned)
    return np.sqrt(np.diag(L @ np.asarray(P_bias_drift, float) @ L.T))


def initial_covariance(J_f: np.ndarray, J_w: np.ndarray, bias_var: np.ndarray, drift_var: np.ndarray,
                       accel_noise_var: np.ndarray, gyro_noise_var: np.ndarray, n_window: int,
                       velocity_var: np.ndarray, *, noise_psi: np.ndarray | None = None) -> np.ndarray:
    """Joint 12×12 P(0) (or (..., 12, 12) for stacked Jacobians) of ``[ΔV, ψ0, ∇_b, ε_b]`` after
    TRIAD over ``n_window`` samples.

    With ``ψ0 = J_f (∇ + n̄_a) + J_w (ε + n̄_g)`` and independent zero-mean ∇, ε and window-mean
    noises (variance σ²/n per axis)::

        P_ψψ = J_f (Σ_∇ + Σ_a/n) J_fᵀ + J_w (Σ_ε + Σ_g/n) J_wᵀ
        P_ψ∇ = J_f Σ_∇ ,  P_ψε = J_w Σ_ε ,  P_∇∇ = Σ_∇ ,  P_εε = Σ_ε ,  P_VV = diag(σ_V²)

    The estimate starts at zero, so the error ``x̂0 − x0 = −x0`` has this covariance.
    ``noise_psi`` (3, 3), if given, replaces the window-mean noise part ``J Σ/n Jᵀ`` (another
    coarse alignment weighs its window's noise differently, :mod:`insalign.physics.inertial_frame`).
    """
    Sb, Se = np.diag(bias_var), np.diag(drift_var)
    J_f, J_w = np.asarray(J_f, float), np.asarray(J_w, float)
    JfT, JwT = np.swapaxes(J_f, -1, -2), np.swapaxes(J_w, -1, -2)
    P = np.zeros(J_f.shape[:-2] + (N_STATES, N_STATES))
    P[..., V, V] = np.diag(velocity_var)
    if noise_psi is None:
        P[..., PSI, PSI] = (J_f @ (Sb + np.diag(accel_noise_var) / n_window) @ JfT
                            + J_w @ (Se + np.diag(gyro_noise_var) / n_window) @ JwT)
    else:
        P[..., PSI, PSI] = J_f @ Sb @ JfT + J_w @ Se @ JwT + noise_psi
    P[..., PSI, BIAS] = J_f @ Sb
    P[..., PSI, DRIFT] = J_w @ Se
    P[..., BIAS, PSI] = np.swapaxes(P[..., PSI, BIAS], -1, -2)
    P[..., DRIFT, PSI] = np.swapaxes(P[..., PSI, DRIFT], -1, -2)
    P[..., BIAS, BIAS] = Sb
    P[..., DRIFT, DRIFT] = Se
    return P
