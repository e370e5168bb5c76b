"""The covariance recursion alone, compiled: n steps of one piece-wise constant system.

:func:`insalign.engine.covariance.riccati` runs the filter's Riccati recursion with the plain
forms :func:`insalign.filter.kalman.predict` / :func:`insalign.filter.kalman.update` (about
140 µs a step in Python). A design search (``align design``) runs it for tens of scenarios over
tens of thousands of steps each, so this module holds the same two formulas as one compiled
loop over the steps of a piece (dense matrices, any n and m)::

    P⁻ = Φ P Φᵀ + Q_d
    S = H P⁻ Hᵀ + R,   K = P⁻ Hᵀ S⁻¹,   A P⁻ = P⁻ − K (H P⁻)
    P⁺ = A P⁻ − (A P⁻ Hᵀ) Kᵀ + K R Kᵀ,   P⁺ ← ½ (P⁺ + P⁺ᵀ)        (Joseph form)

in the order :func:`kalman.update` evaluates them. The results equal the plain recursion's to
rounding (the inverse of S is LAPACK's here, the closed 3×3 form there);
``tests/test_design.py`` holds them together. :func:`riccati_steps_numpy` is the plain twin.
"""

from __future__ import annotations

import math

import numpy as np

from insalign.core.jit import kernel
from insalign.filter import kalman


@kernel
def riccati_steps(P, Phi, Qd, H, R, n, first, sig, k0):
    """Advance P (N, N) in place by ``n`` steps of (Φ, Q_d full (N, N), H (m, N), R (m,));
    after step j write ``√P⁺_ii`` of the states ``first … first + sig.shape[1] − 1`` to
    ``sig[k0 + j]``."""
    PhiT = np.ascontiguousarray(Phi.T)
    HT = np.ascontiguousarray(H.T)
    m = H.shape[0]
    c = sig.shape[1]
    for j in range(n):
        Pm = (Phi @ P) @ PhiT + Qd
        PHT = Pm @ HT
        S = H @ PHT
        for a in range(m):
            S[a, a] += R[a]
        K = PHT @ np.linalg.inv(S)
        AP = Pm - K @ (H @ Pm)
        KT = np.ascontiguousarray(K.T)
        Pp = AP - (AP @ HT) @ KT + (K * R) @ KT
        P[:, :] = 0.5 * (Pp + Pp.T)
        for i in range(c):
            sig[k0 + j, i] = math.sqrt(P[first + i, first + i])


def riccati_steps_numpy(P, Phi, Qd, H, R, n, first, sig, k0):
    """Plain twin of :func:`riccati_steps`: :func:`kalman.predict` and :func:`kalman.update`."""
    x = np.zeros((1, P.shape[0]))
    nu = np.zeros((1, H.shape[0]))
    Pb = P[None]
    c = sig.shape[1]
    for j in range(int(n)):
        x, Pb = kalman.predict(x, Pb, Phi[None], Qd)
        x, Pb, _ = kalman.update(x, Pb, nu, H, R)
        sig[k0 + j] = np.sqrt(np.diag(Pb[0]))[first:first + c]
    P[:, :] = Pb[0]
