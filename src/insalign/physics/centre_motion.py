"""The filter's moving-base terms: the centre oscillators' step and the two couplings of ψ that a
swaying IMU adds to the still-base error model.

On a still base the specific force is −g and the zero-velocity measurement does not see ψ; on a
swaying one neither holds, and with σ_v = 1e-5 m/s the misses are tens of σ:

* **dynamics**: ``ΔV̇ = [f^n×] ψ + …`` with the *sensed* specific force ``f^n = a_IMU + 2Ω×v − g``,
  not −g: the centre's acceleration (a ω², 0.6 m/s² for 1 m at 8 s) times a heading error of
  1e-3 rad is 6e-4 m/s². Φ = (I + K_f) Φ₀ with ``K_f[V, ψ] = [(D f̂^b + g_NED)×] T`` (first order
  in T: the step's mean sensed f at its mid attitude; :func:`dynamics_shear_lanes`).
* **measurement**: ``z = V_INS − D_p^b (ω̂ × r) = ΔV + v_c + ψ × u``, ``u = D_p^b (ω̂ × r)``
  (``D_p = (I − [ψ×]) D_t``): H has ``−[u×]`` in the ψ columns of the velocity rows, per step.
  The constant-H update runs on the sheared state ``x'' = (I + K_u) x`` with
  ``K_u[V, ψ] = −[u×]`` and the result is sheared back (``(I + K)⁻¹ = I − K``: K maps ψ into V
  only, K² = 0; :func:`measurement_shear_lanes`).
* **centre oscillators** (:data:`insalign.core.states.CENTRE_GROUPS`): ``[v_c, v_q] = [ḋ, ω d]``
  per moving level axis, a lightly damped oscillator driven by white noise (a narrow-band random
  surge, sway, heave; :func:`oscillator_step`), stepped with its exact Φ and Q_d
  (:func:`step_pairs_lanes`); damping 0 is the undamped rotation by ωT without noise.

Each kernel has its plain twin (``*_numpy``), the reference engine's phase and the test oracle.
"""

from __future__ import annotations

import numpy as np

from insalign.core.jit import kernel
from insalign.core.rotations import skew


def oscillator_matrix(rate_rps, damping: float) -> np.ndarray:
    """F (k, 2, 2) of the centre oscillators in ``[v_c, v_q] = [ḋ, ω d]``: ``[[−2ζω, −ω], [ω, 0]]``
    per axis (ω rad/s, ζ dimensionless; :func:`oscillator_step` is its exact step)."""
    w = np.asarray(rate_rps, float)
    F = np.zeros(w.shape + (2, 2))
    F[..., 0, 0], F[..., 0, 1], F[..., 1, 0] = -2.0 * damping * w, -w, w
    return F


def oscillator_step(rate_rps, damping: float, T: float, variance) -> tuple[np.ndarray, np.ndarray]:
    """The exact step of the centre oscillators over T: Φ (k, 2, 2) and Q_d (k, 2, 2).

    Per level axis the centre's displacement d is a lightly damped oscillator driven by white
    noise w of PSD q (Fossen's linear wave-response model, docs/base-motion.md §4):
    ``d̈ + 2ζω ḋ + ω² d = w``. In the states ``x = [v_c, v_q] = [ḋ, ω d]``::

        ẋ = F x + [1, 0]ᵀ w,   F = [[−2ζω, −ω], [ω, 0]]

    whose stationary covariance is ``σ² I`` with ``q = 4ζω σ²``: σ² (``variance``, m²/s²) is the
    sway's ``½ (a ω)²`` and P(0) stays what it was. With ``ω_d = ω √(1 − ζ²)``
    (``(F + ζω I)² = −ω_d² I``)::

        Φ = e^{−ζωT} [cos(ω_d T) I + sin(ω_d T)/ω_d (F + ζω I)],   Q_d = σ² (I − Φ Φᵀ)

    the second exact because the process is stationary (``P∞ = Φ P∞ Φᵀ + Q_d``). ζ = 0 is the
    undamped oscillator, a sinusoid of fixed amplitude: Φ the rotation by ωT exactly and Q_d = 0.

    Parameters
    ----------
    rate_rps : array_like, shape (k,)
        ω of each axis, rad/s.
    damping : float
        Relative damping ζ, 0 ≤ ζ < 1 (dimensionless).
    T : float
        The step, s.
    variance : array_like, shape (k,)
        Stationary variance σ² of v_c (and v_q), m²/s².
    """
    w = np.asarray(rate_rps, float)
    var = np.asarray(variance, float)
    wT = w * T
    if damping == 0.0:                      # exactly the rotation (bit for bit the undamped model)
        c, s = np.cos(wT), np.sin(wT)
        phi = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
        return phi, np.zeros(phi.shape)
    z = float(damping)
    wd = w * np.sqrt(1.0 - z * z)
    e = np.exp(-z * wT)
    c, s = np.cos(wd * T), np.sin(wd * T)
    r = w / wd
    phi = e[:, None, None] * np.stack([np.stack([c - z * r * s, -r * s], -1),
                                       np.stack([r * s, c + z * r * s], -1)], -2)
    q = var[:, None, None] * (np.eye(2) - phi @ np.swapaxes(phi, -1, -2))
    return phi, 0.5 * (q + np.swapaxes(q, -1, -2))


@kernel
def step_pairs_lanes(PX, idx, phi, q, W):
    """``[P ; xᵀ] ← [R P Rᵀ + Q ; (R x)ᵀ]`` for the centre oscillators: R and Q block diagonal
    on the pairs (idx[k], idx[k] + 1), ``phi[k] = (Φ00, Φ01, Φ10, Φ11)`` and
    ``q[k] = (Q00, Q01, Q11)`` (:func:`oscillator_step`,
    :meth:`insalign.physics.error_model.Discretisation.centre_step`). Their columns of Φ's top
    rows are zero and the other states' rows do not read them, so ``Φ P Φᵀ + Q_d =
    Φ' (R P Rᵀ + Q_c) Φ'ᵀ + Q_rest`` with Φ' the still-base structure: applied before the
    predict. PX (n + 1, n, W) in place."""
    n = PX.shape[1]
    for k in range(idx.shape[0]):
        i = idx[k]
        p00, p01, p10, p11 = phi[k, 0], phi[k, 1], phi[k, 2], phi[k, 3]
        for r in range(n):                          # rows of P: R P
            for w in range(W):
                a, b = PX[i, r, w], PX[i + 1, r, w]
                PX[i, r, w] = p00 * a + p01 * b
                PX[i + 1, r, w] = p10 * a + p11 * b
        for r in range(n + 1):                      # columns of P and x: (R P) Rᵀ, (R x)ᵀ
            for w in range(W):
                a, b = PX[r, i, w], PX[r, i + 1, w]
                PX[r, i, w] = p00 * a + p01 * b
                PX[r, i + 1, w] = p10 * a + p11 * b
        for w in range(W):                          # + Q of the pair
            PX[i, i, w] += q[k, 0]
            PX[i, i + 1, w] += q[k, 1]
            PX[i + 1, i, w] += q[k, 1]
            PX[i + 1, i + 1, w] += q[k, 2]


def step_pairs_lanes_numpy(PX, idx, phi, q, W):
    """Plain twin of :func:`step_pairs_lanes`: R and Q built whole."""
    n = PX.shape[1]
    R = np.eye(n)
    Q = np.zeros((n, n))
    for i, f, qq in zip(idx, phi, q, strict=True):
        R[i:i + 2, i:i + 2] = np.reshape(f, (2, 2))
        Q[i:i + 2, i:i + 2] = [[qq[0], qq[1]], [qq[1], qq[2]]]
    P = np.moveaxis(PX[:n], -1, 0)
    x = PX[n].T
    PX[:n] = np.moveaxis(R @ P @ R.T + Q, 0, -1)
    PX[n] = (x @ R.T).T


@kernel
def shear_lanes(PX, K, sign, W):
    """``[P ; xᵀ] ← [G P Gᵀ ; (G x)ᵀ]`` with ``G = I + sign·K``, K (3, 3, W) in the velocity rows
    and ψ columns (states 0…2, 3…5) only. PX (n + 1, n, W) in place."""
    n = PX.shape[1]
    for a in range(3):                              # rows: G P (rows of ψ unchanged)
        for c in range(n):
            for w in range(W):
                PX[a, c, w] += sign * (K[a, 0, w] * PX[3, c, w] + K[a, 1, w] * PX[4, c, w]
                                       + K[a, 2, w] * PX[5, c, w])
    for r in range(n + 1):                          # columns: (G P) Gᵀ and (G x)ᵀ
        for a in range(3):
            for w in range(W):
                PX[r, a, w] += sign * (PX[r, 3, w] * K[a, 0, w] + PX[r, 4, w] * K[a, 1, w]
                                       + PX[r, 5, w] * K[a, 2, w])
    for a in range(3):                              # the changed block, mirrored exactly
        for c in range(a + 1, n):
            for w in range(W):
                s = 0.5 * (PX[a, c, w] + PX[c, a, w])
                PX[a, c, w] = s
                PX[c, a, w] = s


def shear_lanes_numpy(PX, K, sign, W):
    """Plain twin of :func:`shear_lanes`."""
    n = PX.shape[1]
    G = np.broadcast_to(np.eye(n), (W, n, n)).copy()
    G[:, 0:3, 3:6] += sign * np.moveaxis(K, -1, 0)
    P = np.moveaxis(PX[:n], -1, 0)
    P = G @ P @ np.swapaxes(G, -1, -2)
    x = np.moveaxis(PX[n], -1, 0)
    PX[:n] = np.moveaxis(0.5 * (P + np.swapaxes(P, -1, -2)), 0, -1)
    PX[n] = np.moveaxis((G @ x[..., None])[..., 0], 0, -1)


@kernel
def dynamics_shear_lanes(C, fb, g, T, K, W):
    """K (3, 3, W) ← ``[(D f̂^b + g_NED)×] T``: the specific force's departure from −g at the
    attitude C (3, 3, W), from the step's mean sensed fb (3, W), m/s²; g (3,) g_NED."""
    for w in range(W):
        d0 = (C[0, 0, w] * fb[0, w] + C[0, 1, w] * fb[1, w] + C[0, 2, w] * fb[2, w] + g[0]) * T
        d1 = (C[1, 0, w] * fb[0, w] + C[1, 1, w] * fb[1, w] + C[1, 2, w] * fb[2, w] + g[1]) * T
        d2 = (C[2, 0, w] * fb[0, w] + C[2, 1, w] * fb[1, w] + C[2, 2, w] * fb[2, w] + g[2]) * T
        K[0, 0, w], K[0, 1, w], K[0, 2, w] = 0.0, -d2, d1
        K[1, 0, w], K[1, 1, w], K[1, 2, w] = d2, 0.0, -d0
        K[2, 0, w], K[2, 1, w], K[2, 2, w] = -d1, d0, 0.0


def dynamics_shear_lanes_numpy(C, fb, g, T, K, W):
    """Plain twin of :func:`dynamics_shear_lanes`."""
    d = (np.moveaxis(C, -1, 0) @ np.moveaxis(fb, -1, 0)[..., None])[..., 0] + g
    K[...] = np.moveaxis(skew(d * T), 0, -1)


@kernel
def measurement_shear_lanes(C, samples, i, b0, nb, K, W):
    """K (3, 3, W) ← ``−[u×]``, ``u = D_p^b s`` with s = ω̂ × r (body axes, m/s) in columns 0…2 of
    samples (B, n, m) at step i of the chunk (the lever-arm velocity part), C (3, 3, W) the INS
    attitude the measurement resolves it with."""
    for w in range(W):
        bb = b0 + min(w, nb - 1)
        s0, s1, s2 = samples[bb, i, 0], samples[bb, i, 1], samples[bb, i, 2]
        u0 = C[0, 0, w] * s0 + C[0, 1, w] * s1 + C[0, 2, w] * s2
        u1 = C[1, 0, w] * s0 + C[1, 1, w] * s1 + C[1, 2, w] * s2
        u2 = C[2, 0, w] * s0 + C[2, 1, w] * s1 + C[2, 2, w] * s2
        K[0, 0, w], K[0, 1, w], K[0, 2, w] = 0.0, u2, -u1
        K[1, 0, w], K[1, 1, w], K[1, 2, w] = -u2, 0.0, u0
        K[2, 0, w], K[2, 1, w], K[2, 2, w] = u1, -u0, 0.0


def measurement_shear_lanes_numpy(C, samples, i, b0, nb, K, W):
    """Plain twin of :func:`measurement_shear_lanes`."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    u = (np.moveaxis(C, -1, 0) @ np.ascontiguousarray(samples[bb, i, 0:3])[..., None])[..., 0]
    K[...] = np.moveaxis(skew(-u), 0, -1)


@kernel
def lever_earth_rate_lanes(z, C, C_first, w_ned, r, W):
    """The lever-arm velocity's Earth rate at the INS attitude instead of the coarse one: the
    samples hold ``(ω̂_ib − C_firstᵀ Ω) × r`` (drawn before the loop, :meth:`Velocity.lever_samples`),
    while ``ω_nb = ω_ib − D_tᵀ Ω``; the sway turns D by degrees, so the difference
    ``((D C_firstᵀ − I) Ω) × (D r)`` (0.1 rad × 7e-5 rad/s × 25 m = 2e-4 m/s, 20 σ_v) is taken out of
    z (3 rows of z (m, W); C, C_first (3, 3, W); w_ned Ω (3,); r (3,) body axes, m)."""
    for w in range(W):
        e = np.zeros(3)
        cr = np.zeros(3)
        for a in range(3):
            s = 0.0
            for b in range(3):
                m = 0.0                                   # (D C_firstᵀ)[a, b]
                for c in range(3):
                    m += C[a, c, w] * C_first[b, c, w]
                s += m * w_ned[b]
                cr[a] += C[a, b, w] * r[b]
            e[a] = s - w_ned[a]
        z[0, w] -= e[1] * cr[2] - e[2] * cr[1]
        z[1, w] -= e[2] * cr[0] - e[0] * cr[2]
        z[2, w] -= e[0] * cr[1] - e[1] * cr[0]


def lever_earth_rate_lanes_numpy(z, C, C_first, w_ned, r, W):
    """Plain twin of :func:`lever_earth_rate_lanes`."""
    D = np.moveaxis(C, -1, 0)
    D1 = np.moveaxis(C_first, -1, 0)
    e = (D @ np.swapaxes(D1, -1, -2) @ w_ned) - w_ned
    z[0:3] -= np.cross(e, D @ r).T
