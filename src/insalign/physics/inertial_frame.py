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

from insalign.core.memo import memoised
from insalign.core.rotations import C_from_rotvec, C_ned_from_body_euler, rotvec_from_C, skew
from insalign.physics.base_motion import DISTURBANCE_LOW

#: Spacing of the vectors Wahba's problem is solved on, s.
VECTOR_SPACING_S = 1.0
#: Blocks of samples over which the noise sensitivity is evaluated (:func:`error_model`).
NOISE_BLOCKS = 12
#: the modules whose code decides :func:`error_model` (the key of its result kept on disk)
MODEL_SOURCES = ("physics/inertial_frame", "core/rotations")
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


def _vector_points(n: int, imu_dt_s: float):
    """Samples between the vectors and the vectors' times τ_k (K,), s, for a window of n samples."""
    T = float(imu_dt_s)
    every = max(1, int(round(VECTOR_SPACING_S / T)))
    if n < 3 * every:
        every = max(1, n // 3)
    K = n // every
    return every, (np.arange(1, K + 1) * every) * T


def _gravity_sequence(tau: np.ndarray, gravity_ned, earth_rate_ned):
    """The i0 side before projection: ``∫∫ C_n^i0 (−g_NED)`` integrated :data:`EXTRA_INTEGRATIONS`
    times more (K, 3), and the orthonormal basis Q (K, 2 + EXTRA) of the base's initial-state
    polynomials on the time index."""
    _, _, R2 = earth_rotation_integrals(earth_rate_ned, tau)
    Wi = R2 @ (-np.asarray(gravity_ned, float))                    # (K, 3) in i0
    for _ in range(EXTRA_INTEGRATIONS):
        Wi = _cumulative(Wi[None], tau)[0]
    Q, _ = np.linalg.qr(np.stack([(tau / tau[-1]) ** k for k in range(2 + EXTRA_INTEGRATIONS)], axis=1))
    return Wi, Q


def inertial_frame_alignment(dtheta: np.ndarray, dv: np.ndarray, imu_dt_s: float, gravity_ned: np.ndarray,
                             earth_rate_ned: np.ndarray) -> np.ndarray:
    """``C_ned_from_body`` (B, 3, 3) at the END of a window of increments (B, n, 3) each (rad, m/s).

    Needs at least a few :data:`VECTOR_SPACING_S` of data; the heading needs the Earth to turn
    the gravity vector measurably in inertial space (minutes)."""
    dtheta = np.asarray(dtheta, float)
    dv = np.asarray(dv, float)
    n = dtheta.shape[-2]
    T = float(imu_dt_s)
    every, tau = _vector_points(n, T)
    C_end, Wb = _body_integrals(dtheta, dv, T, every)
    Wi, Q = _gravity_sequence(tau, gravity_ned, earth_rate_ned)
    for _ in range(EXTRA_INTEGRATIONS):
        Wb = _cumulative(Wb, tau)
    # project out the polynomials of the base's initial state on the time index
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
    inputs = key + np.array([n_window, NOISE_BLOCKS], np.int64).tobytes() + np.array([imu_dt_s]).tobytes()
    return memoised("inertial-frame-error-model", MODEL_SOURCES, inputs,
                    lambda: error_model(C, n_window, imu_dt_s, g, w))


def cached_error_model(C_body_from_ned, n_window: int, imu_dt_s: float, gravity_ned, earth_rate_ned):
    """:func:`error_model`, computed once per attitude, window and site on a machine
    (:func:`insalign.core.memo.memoised`: a 300-s window at 100 Hz costs seconds, and every command
    that builds the plan of an inertial-frame scenario needs it) and kept in the process (a plan
    is built several times per command)."""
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


# --- the base's motion left in the window (issue 34) -------------------------------------------------
# Integrated twice, the specific force in i0 is gravity's sequence plus the IMU's own displacement
# there, C_n^i0(τ) p(τ), less its initial position and velocity (the polynomials projected out). A
# bounded oscillation of p survives the projection, attenuated by the two further integrations: it
# is the sway's part of the error, which no sensor model holds. To first order in it, Wahba's
# solution turns by θ = A⁻¹ Σ_k δ'_k × a_k (a_k the projected gravity vectors, δ'_k the projected
# perturbation, A = Σ |a_k|² I − a_k a_kᵀ), so each vector's displacement maps to ψ by a 3×3 matrix.

#: The largest σ of ψ (any axis) the motion's residual may leave, rad: 3σ within 2°, the bound beyond
#: which ``align process`` calls the LKF's misalignment outside its small-angle model (and the
#: first-order map below stays within a few per cent of the Monte Carlo there, tests).
MOTION_SIGMA_LIMIT_RAD = math.radians(2.0) / 3.0


def _cumulative_transpose(z: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """The transpose of :func:`_cumulative`'s linear map applied to z (K, 3): ``(Sᵀz)_j =
    ½ dt_j R_j + ½ dt_{j+1} R_{j+1}`` with R the reverse cumulative sum of z."""
    dt = np.diff(np.concatenate([[0.0], tau]))
    R = np.cumsum(z[::-1], axis=0)[::-1]
    out = 0.5 * dt[:, None] * R
    out[:-1] += 0.5 * dt[1:, None] * R[1:]
    return out


def displacement_map(n_window: int, imu_dt_s: float, gravity_ned, earth_rate_ned):
    """The first-order map from the IMU's displacement over the window to the coarse error.

    Parameters
    ----------
    n_window : int
        Samples in the window.
    imu_dt_s : float
        Their period, s.
    gravity_ned, earth_rate_ned : array_like, shape (3,)
        g_NED, m/s², and Ω_NED, rad/s, at the site.

    Returns
    -------
    tau : ndarray, shape (K,)
        The vector times from the window's start, s.
    V : ndarray, shape (K, 3, 3)
        A displacement ``p(τ_k)`` of the IMU (m, NED at the site; its position and velocity at
        τ = 0, polynomials in τ, leave ψ unchanged) changes the alignment's ψ at the window's end
        (rad, NED) by ``Σ_k V_k p(τ_k)``; the Earth's turn of the frame over the window included.
    """
    _, tau = _vector_points(int(n_window), imu_dt_s)
    Wi, Q = _gravity_sequence(tau, gravity_ned, earth_rate_ned)
    a = Wi - Q @ (Q.T @ Wi)                                        # projected gravity vectors (K, 3)
    h = a
    for _ in range(EXTRA_INTEGRATIONS):                            # Gᵀ a, G = P S S (P a = a)
        h = _cumulative_transpose(h, tau)
    A = np.einsum("kc,kc->", a, a) * np.eye(3) - a.T @ a
    E, _, _ = earth_rotation_integrals(earth_rate_ned, tau)       # C_n^i0 at each τ_k
    E_end, _, _ = earth_rotation_integrals(earth_rate_ned, int(n_window) * float(imu_dt_s))
    # θ = A⁻¹ Σ δ_k × h_k, δ_k = E_k p_k;  ψ = −E_endᵀ θ = E_endᵀ A⁻¹ Σ [h_k×] E_k p_k
    V = E_end.T @ np.linalg.solve(A, skew(h)) @ E
    return tau, V


def sinusoid_response(V: np.ndarray, tau: np.ndarray, direction_ned, rate_rps) -> np.ndarray:
    """The coarse error of a sinusoidal displacement ``u sin(ω τ + φ) = u (cos φ sin ωτ + sin φ cos ωτ)``.

    Parameters
    ----------
    V, tau : ndarray
        :func:`displacement_map`'s map (K, 3, 3) and vector times (K,), s.
    direction_ned : array_like, shape (3,)
        u, m (NED): the displacement's direction times its amplitude.
    rate_rps : array_like, shape (...)
        The angular frequencies ω, rad/s.

    Returns
    -------
    ndarray, shape (..., 2, 3)
        ψ (rad, NED) of ``u sin ωτ`` and of ``u cos ωτ``.
    """
    v = V @ np.asarray(direction_ned, float)                      # (K, 3)
    arg = np.asarray(rate_rps, float)[..., None] * tau             # (..., K)
    return np.stack([np.sin(arg) @ v, np.cos(arg) @ v], axis=-2)


def _random_rate_covariance(v: np.ndarray, tau: np.ndarray, w_lo: float, w_hi: float) -> np.ndarray:
    """``E_ω[(ψ_s ψ_sᵀ + ψ_c ψ_cᵀ)/ω²]`` (3, 3) for ω uniform in [w_lo, w_hi], of a displacement
    whose per-vector response is v (K, 3): ``ψ_sψ_sᵀ + ψ_cψ_cᵀ = Σ_kl cos(ω(τ_k − τ_l)) v_k v_lᵀ``,
    and ``∫ cos(Δω)/ω² dω = −cos(Δω)/ω − Δ Si(Δω)`` in closed form per lag."""
    from scipy.special import sici  # only with rocking

    K = len(tau)
    dtau = tau[1] - tau[0] if K > 1 else tau[0]
    lag = np.arange(K) * dtau

    def F(w):
        return -np.cos(lag * w) / w - lag * sici(lag * w)[0]

    return _lag_sum(v, (F(w_hi) - F(w_lo)) / (w_hi - w_lo))         # E[cos(ω Δ)/ω²] per lag


def _damped_covariance(v: np.ndarray, tau: np.ndarray, amp: float, rate: float, damping: float) -> np.ndarray:
    """The coarse error's covariance (3, 3) of a random centre displacement along one level axis
    (``linear_damping`` > 0: the oscillator ``d̈ + 2ζω ḋ + ω² d = w`` of stationary variance ½a²,
    :func:`insalign.physics.centre_motion.oscillator_step`), per-vector response v (K, 3): its
    autocovariance ``½a² e^{−ζω|Δ|} (cos ω_d Δ + ζ/√(1 − ζ²) sin ω_d |Δ|)`` at each lag. Unlike
    a sinusoid's, its spectrum is not zero at low frequency — a slow wander that the window's
    projection does not remove (on the shipped sway at ζ = 0.1 it doubles the 300 s heading σ)."""
    K = len(tau)
    lag = np.arange(K) * (tau[1] - tau[0] if K > 1 else tau[0])
    wd = rate * math.sqrt(1.0 - damping * damping)
    R = 0.5 * amp ** 2 * np.exp(-damping * rate * lag) * (np.cos(wd * lag)
                                                          + damping / math.sqrt(1.0 - damping ** 2) * np.sin(wd * lag))
    return _lag_sum(v, R)


def _lag_sum(v: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``Σ_kl g(|k − l|) v_k v_lᵀ`` (3, 3) for vectors v (K, 3) at equal spacing, g (K,) per lag,
    by the lagged products (FFT: O(K log K))."""
    K = len(v)
    m = 1 << int(math.ceil(math.log2(2 * K)))
    Fv = np.fft.rfft(v, m, axis=0)                                 # (m/2+1, 3)
    cross = np.fft.irfft(Fv[:, :, None] * np.conj(Fv[:, None, :]), m, axis=0)[:K]   # c_d = Σ_k v_{k+d} v_kᵀ
    out = g[0] * cross[0] + np.einsum("d,dij->ij", g[1:], cross[1:] + np.swapaxes(cross[1:], -1, -2))
    return 0.5 * (out + out.T)


def lever_arm_directions(euler_mean_rad, lever_arm_m) -> np.ndarray:
    """The IMU's displacement per radian of each Euler angle's excursion, ``∂(C(e) r)/∂e_i``.

    Parameters
    ----------
    euler_mean_rad : array_like, shape (3,)
        The mean roll, pitch, yaw e, rad (3-2-1, ``C_ned_from_body``).
    lever_arm_m : array_like, shape (3,)
        r, the IMU from the centre of rotation, body axes, m.

    Returns
    -------
    ndarray, shape (3, 3)
        Column i for roll, pitch, yaw: m/rad, NED (central differences, truncation 1e-13).
    """
    e0 = np.asarray(euler_mean_rad, float)
    r = np.asarray(lever_arm_m, float)
    h = 1e-6                                                       # rad: truncation 1e-13, rounding 1e-10
    cols = []
    for i in range(3):
        dp, dm = e0.copy(), e0.copy()
        dp[i] += h
        dm[i] -= h
        cols.append((C_ned_from_body_euler(*dp) - C_ned_from_body_euler(*dm)) @ r / (2 * h))
    return np.stack(cols, axis=1)


def sway_displacements(spec, euler_mean_rad, centre_only: bool = False,
                       angles_only: bool = False) -> list[tuple[np.ndarray, float, float]]:
    """The sway's sinusoids of the IMU's displacement, to first order in the angles.

    Parameters
    ----------
    spec : insalign.physics.base_motion.BaseMotionSpec
        The sway (SI).
    euler_mean_rad : array_like, shape (3,)
        The mean roll, pitch, yaw, rad.

    Returns
    -------
    list of (ndarray (3,), float, float)
        (direction NED, amplitude, angular frequency rad/s) of each ``a sin(ωτ + φ)``: the centre's
        surge, sway, heave along the level axes at the mean heading (direction a unit vector,
        amplitude m) and each angle's lever-arm term (direction :func:`lever_arm_directions`' column,
        m/rad; amplitude rad); the parts the sway does not set left out. ``centre_only`` /
        ``angles_only``: the centre's three or the angles' three alone.
    """
    e0 = np.asarray(euler_mean_rad, float)
    c, s = math.cos(e0[2]), math.sin(e0[2])
    C_level = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    lever = lever_arm_directions(e0, spec.lever_arm_m)
    parts = [] if angles_only else [(C_level[:, i], float(spec.linear_amplitude_m[i]), float(spec.linear_rate_rps[i]))
                                    for i in range(3)]
    if not centre_only:
        parts += [(lever[:, i], float(spec.angle_amplitude_rad[i]), float(spec.angle_rate_rps[i])) for i in range(3)]
    return [(u, a, w) for u, a, w in parts if a > 0 and w > 0 and np.any(u)]


def motion_covariance(spec, euler_mean_rad, n_window: int, imu_dt_s: float, gravity_ned,
                      earth_rate_ned) -> np.ndarray:
    """P_ψψ (3, 3), rad², of the base's motion left in an inertial-frame window, over the runs.

    Parameters
    ----------
    spec : insalign.physics.base_motion.BaseMotionSpec
        The sway (each sinusoid's phase uniform: its mean square over the phase, also for
        ``phase: zero``, whose one phase is a draw the user does not know on a real base) and the
        rocking (each component's frequency and phase drawn as :meth:`BaseMotionSpec.draw` does).
    euler_mean_rad : array_like, shape (3,)
        The mean roll, pitch, yaw the base sways about, rad.
    n_window : int
        Samples in the window; ``imu_dt_s`` their period, s.
    gravity_ned, earth_rate_ned : array_like, shape (3,)
        g_NED, m/s², and Ω_NED, rad/s, at the site.

    Returns
    -------
    ndarray, shape (3, 3)
        The covariance of ψ (NED, rad) at the window's end, to first order in the displacement
        and in the attitude's excursion (the lever arm's ``C(e(τ)) r`` by ``∂C/∂e_i r``).
    """
    tau, V = displacement_map(n_window, imu_dt_s, gravity_ned, earth_rate_ned)
    P = np.zeros((3, 3))
    damped = getattr(spec, "linear_damping", 0.0) > 0              # a random centre: its own spectrum
    centre = sway_displacements(spec, euler_mean_rad, centre_only=True) if damped else []
    for u, amp, rate in centre:
        P += _damped_covariance(V @ u, tau, amp, rate, spec.linear_damping)
    for u, amp, rate in sway_displacements(spec, euler_mean_rad, angles_only=damped):
        psi = sinusoid_response(V, tau, u, rate)                   # (2, 3)
        P += 0.5 * amp ** 2 * psi.T @ psi
    r = np.asarray(spec.lever_arm_m, float)
    if spec.disturbance_rate_rps > 0 and np.any(r):
        lever_dir = lever_arm_directions(euler_mean_rad, r)
        w_hi = 2 * math.pi * spec.disturbance_bandwidth_hz
        for i in range(3):
            P += spec.disturbance_rate_rps ** 2 * _random_rate_covariance(V @ lever_dir[:, i], tau,
                                                                           DISTURBANCE_LOW * w_hi, w_hi)
    return 0.5 * (P + P.T)
