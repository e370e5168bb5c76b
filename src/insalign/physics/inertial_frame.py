"""Inertial-frame coarse alignment: sway-tolerant, from integrated increments (``ins.alignment: inertial_frame``).

TRIAD averages the sensed rate over its window, so on a rocking base the rocking is in the
average and the heading is wrong by tens of degrees. Here the gyros *track* the rocking instead
(the method of PSINS' ``aligni0`` and of Qin/Yan, written from the equations, not their code).
Frames: i0 = NED at the start of the window frozen in inertial space, b0 = the body at the start
frozen. The attitude at window time τ factors as

    C_b^n(τ) = C_i0^n(τ) · C_b0^i0 · C_b^b0(τ)

* ``C_b^b0(τ)`` — the gyros' increments integrated (rotation vector per sample with the
  one-sample coning term ``α_{j−1} × α_j / 12``): the rocking is in it;
* ``C_n^i0(τ) = exp([Ω_NED×] τ)`` — the Earth's rotation, known at a known site;
* ``C_b0^i0`` — one constant rotation, from the specific force: at rest
  ``C_b0^i0 ∫ C_b^b0 f^b dτ = ∫ C_n^i0 (−g_NED) dτ`` (closed form on the right).

Integrated twice (``W(τ) = ∫∫``), the base's motion enters both sides only as a bounded
displacement plus a term linear in τ (the initial velocity) and a constant (the initial
position); both sequences are integrated :data:`EXTRA_INTEGRATIONS` (2) times more — four
integrations in all, which average the bounded displacement down further and turn its initial
state into a polynomial of degree 3 in τ — and the polynomials up to that degree are projected
out of both sequences (the rotation commutes with the
projection on the time index), and Wahba's problem on the projected vectors at one-second
points is solved by SVD. With perfect sensors a periodic sway of metres leaves a heading error
of thousandths of a degree after a few minutes (tests/test_inertial_frame.py).

Error model (``filter.p0.from: coarse``): to first order a constant accelerometer bias or gyro
drift gives the same misalignment as TRIAD (the attitude that explains the biased g and Ω:
``ψ_N = ∇_E/g, ψ_E = −∇_N/g, ψ_D ≈ ε_E/(Ω cos λ) − tan λ ∇_E/g``); the white noise weighs
differently over the window. :func:`error_model` linearises the alignment itself numerically
at a static base: the constants' Jacobians and, per sensor axis, ``Σ_j J_j J_jᵀ`` for the
sensitivity ``J_j`` to sample j (by blocks of samples, in which J_j is smooth).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from insalign.core.rotations import C_from_rotvec, rotvec_from_C, skew

#: Spacing of the vectors Wahba's problem is solved on, s.
VECTOR_SPACING_S = 1.0
#: Blocks of samples over which the noise sensitivity is evaluated (:func:`error_model`).
NOISE_BLOCKS = 12
EXTRA_INTEGRATIONS = 2


def shortest_window_s() -> float:
    """The shortest window the method is defined on, s: one vector every :data:`VECTOR_SPACING_S`,
    of which the ``2 + EXTRA_INTEGRATIONS`` polynomials of the base's initial state are projected
    out, and at least three left for Wahba's problem (below it P(0)'s heading σ is hundreds of
    radians: the projected vectors are rounding)."""
    return (2 + EXTRA_INTEGRATIONS + 3) * VECTOR_SPACING_S


def earth_rotation_integrals(earth_rate_ned: np.ndarray, tau_s: np.ndarray):
    """``exp([Ω×]τ)``, ``R1 = ∫_0^τ exp([Ω×]s) ds`` and ``R2 = ∫_0^τ R1`` (..., 3, 3) in closed form
    (``1 − cos`` as ``2 sin²``: no cancellation at small Ωτ)."""
    w = float(np.linalg.norm(earth_rate_ned))
    U = skew(np.asarray(earth_rate_ned, float) / w)
    U2 = U @ U
    t = np.asarray(tau_s, float)[..., None, None]
    I = np.eye(3)
    wt = w * t
    one_minus_cos = 2.0 * np.sin(0.5 * wt) ** 2
    E = I + np.sin(wt) * U + one_minus_cos * U2
    R1 = t * I + one_minus_cos / w * U + (t - np.sin(wt) / w) * U2
    R2 = 0.5 * t * t * I + (t / w - np.sin(wt) / w ** 2) * U + (0.5 * t * t - one_minus_cos / w ** 2) * U2
    return E, R1, R2


def _body_integrals(dtheta: np.ndarray, dv: np.ndarray, T: float, every: int):
    """Integrate a window of increments (B, n, 3): the body attitude ``C_b^b0`` at its end (B, 3, 3)
    and ``W_b = ∫∫ C_b^b0 f^b`` at every ``every``-th sample boundary (B, K, 3)."""
    B, n, _ = dtheta.shape
    C = np.broadcast_to(np.eye(3), (B, 3, 3)).copy()
    V = np.zeros((B, 3))
    Wb = np.zeros((B, 3))
    out = []
    prev = np.zeros((B, 3))
    for j0 in range(0, n, every):
        a = dtheta[:, j0:j0 + every]
        f = dv[:, j0:j0 + every]
        a_prev = np.concatenate([prev[:, None], a[:, :-1]], axis=1)
        phi = a + np.cross(a_prev, a) / 12.0                       # one-sample coning correction
        dR = C_from_rotvec(phi)                                    # (B, m, 3, 3)
        dvs = f + 0.5 * np.cross(a, f)                              # rotation within the sample
        for i in range(a.shape[1]):
            dV = (C @ dvs[:, i, :, None])[..., 0]
            Wb += (V + 0.5 * dV) * T                                # trapezoid of the velocity
            V += dV
            C = C @ dR[:, i]
        prev = a[:, -1]
        if j0 + every <= n:
            out.append(Wb.copy())
        # keep C orthonormal over long windows (rounding only)
        u, _, vt = np.linalg.svd(C)
        C = u @ vt
    return C, np.stack(out, axis=1)


def inertial_frame_alignment(dtheta: np.ndarray, dv: np.ndarray, imu_dt_s: float, gravity_ned: np.ndarray,
                             earth_rate_ned: np.ndarray) -> np.ndarray:
    """``C_ned_from_body`` (B, 3, 3) at the END of a window of increments (B, n, 3) each (rad, m/s).

    Needs at least a few :data:`VECTOR_SPACING_S` of data; the heading needs the Earth to turn
    the gravity vector measurably in inertial space (minutes)."""
    dtheta = np.asarray(dtheta, float)
    dv = np.asarray(dv, float)
    n = dtheta.shape[-2]
    T = float(imu_dt_s)
    every = max(1, int(round(VECTOR_SPACING_S / T)))
    if n < 3 * every:
        every = max(1, n // 3)
    C_end, Wb = _body_integrals(dtheta, dv, T, every)
    K = Wb.shape[1]
    tau = (np.arange(1, K + 1) * every) * T
    _, _, R2 = earth_rotation_integrals(earth_rate_ned, tau)
    Wi = R2 @ (-np.asarray(gravity_ned, float))                    # (K, 3) in i0
    for _ in range(EXTRA_INTEGRATIONS):
        Wi = _cumulative(Wi[None], tau)[0]
        Wb = _cumulative(Wb, tau)
    # project out the polynomials of the base's initial state on the time index
    Q, _ = np.linalg.qr(np.stack([(tau / tau[-1]) ** k for k in range(2 + EXTRA_INTEGRATIONS)], axis=1))
    Pb = Wb - np.einsum("kq,bqc->bkc", Q, np.einsum("kq,bkc->bqc", Q, Wb))
    Pi = Wi - Q @ (Q.T @ Wi)
    M = np.einsum("kc,bkd->bcd", Pi, Pb)                           # Σ a_k b_kᵀ (a in i0, b in b0)
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    D = np.ones((len(M), 3))
    D[:, 2] = d
    C_b0_to_i0 = (U * D[:, None, :]) @ Vt
    E_end, _, _ = earth_rotation_integrals(earth_rate_ned, n * T)
    return np.swapaxes(E_end, -1, -2) @ C_b0_to_i0 @ C_end


def _cumulative(x, tau):
    """∫_0^τ x (B, K, 3) on the points τ (K,) by the trapezoid rule from x(0) = 0."""
    dt = np.diff(np.concatenate([[0.0], tau]))
    prev = np.concatenate([np.zeros_like(x[:, :1]), x[:, :-1]], axis=1)
    return np.cumsum(0.5 * (x + prev) * dt[None, :, None], axis=1)


def static_increments(C_body_from_ned: np.ndarray, n: int, imu_dt_s: float, gravity_ned, earth_rate_ned):
    """Noise-free increments (1, n, 3) each of a base at rest at the attitude ``C_body_from_ned``."""
    C_bn = np.asarray(C_body_from_ned, float)
    w_b = C_bn @ np.asarray(earth_rate_ned, float)
    f_b = C_bn @ -np.asarray(gravity_ned, float)
    return (np.broadcast_to(w_b * imu_dt_s, (1, n, 3)).copy(), np.broadcast_to(f_b * imu_dt_s, (1, n, 3)).copy())


def error_model(C_body_from_ned: np.ndarray, n_window: int, imu_dt_s: float, gravity_ned, earth_rate_ned,
                blocks: int = NOISE_BLOCKS):
    """The alignment's linearised error at a static base of attitude ``C_body_from_ned``:
    ``ψ0 ≈ J_f ∇ + J_w ε + Σ_j (Jf_j n_a,j + Jw_j n_g,j)`` (ψ0 rad NED; ∇ m/s², ε rad/s body).

    Returns J_f, J_w (3, 3) and N_f, N_w (3, 3, 3): ``N[c] = Σ_j J_j[:, c] J_j[:, c]ᵀ`` per body
    axis c, so white noise of σ_c per sample adds ``Σ_c σ_c² N[c]`` to P_ψψ."""
    C_bn = np.asarray(C_body_from_ned, float)
    a0, f0 = static_increments(C_bn, n_window, imu_dt_s, gravity_ned, earth_rate_ned)
    df, dw = 1e-4, 1e-8                     # m/s², rad/s: linear range, well above rounding
    edges = np.linspace(0, n_window, blocks + 1).round().astype(int)
    lanes_a, lanes_f = [a0[0]], [f0[0]]
    for c in range(3):                      # constants
        for sens, d in (("f", df), ("w", dw)):
            a, f = a0[0].copy(), f0[0].copy()
            (f if sens == "f" else a)[:, c] += d * imu_dt_s
            lanes_a.append(a)
            lanes_f.append(f)
    for c in range(3):                      # one block of samples at a time
        for sens, d in (("f", df), ("w", dw)):
            for b in range(blocks):
                a, f = a0[0].copy(), f0[0].copy()
                (f if sens == "f" else a)[edges[b]:edges[b + 1], c] += d * imu_dt_s
                lanes_a.append(a)
                lanes_f.append(f)
    C_est = inertial_frame_alignment(np.stack(lanes_a), np.stack(lanes_f), imu_dt_s, gravity_ned, earth_rate_ned)
    # ψ of each estimate relative to the noise-free one (D_p^t = exp(−[ψ×]))
    psi = -rotvec_from_C(C_est @ np.swapaxes(C_est[0], -1, -2)[None])
    J_f, J_w = np.empty((3, 3)), np.empty((3, 3))
    N_f, N_w = np.zeros((3, 3, 3)), np.zeros((3, 3, 3))
    i = 1
    for c in range(3):
        J_f[:, c] = psi[i] / df
        J_w[:, c] = psi[i + 1] / dw
        i += 2
    for c in range(3):
        for N, d in ((N_f, df), (N_w, dw)):
            for b in range(blocks):
                r = psi[i] / d                              # ≈ Σ_{j∈b} J_j: n_b J̄_b
                nb = edges[b + 1] - edges[b]
                N[c] += np.outer(r, r) / nb
                i += 1
    return J_f, J_w, N_f, N_w


@functools.lru_cache(maxsize=16)
def _cached_model(key: bytes, n_window: int, imu_dt_s: float):
    C, g, w = np.frombuffer(key, float).reshape(5, 3)[:3], *np.frombuffer(key, float).reshape(5, 3)[3:]
    return error_model(C, n_window, imu_dt_s, g, w)


def cached_error_model(C_body_from_ned, n_window: int, imu_dt_s: float, gravity_ned, earth_rate_ned):
    """:func:`error_model`, computed once per attitude, window and site in a process (a plan is
    built several times per command)."""
    key = np.concatenate([np.asarray(C_body_from_ned, float).ravel(), np.asarray(gravity_ned, float),
                          np.asarray(earth_rate_ned, float)]).tobytes()
    return _cached_model(key, int(n_window), float(imu_dt_s))


def noise_covariance(N_f: np.ndarray, N_w: np.ndarray, accel_noise_var, gyro_noise_var) -> np.ndarray:
    """``Σ_c σ_a,c² N_f[c] + σ_g,c² N_w[c]`` (3, 3): the window noise's part of P_ψψ."""
    return (np.einsum("c,cij->ij", np.asarray(accel_noise_var, float), N_f)
            + np.einsum("c,cij->ij", np.asarray(gyro_noise_var, float), N_w))


def window_heading_floor(drift_east_rps: float, latitude_rad: float, earth_rate_rps: float) -> float:
    """ε_E/(Ω cos λ), rad: the heading a constant east drift leaves (TRIAD's and this method's)."""
    return drift_east_rps / (earth_rate_rps * math.cos(latitude_rad))
