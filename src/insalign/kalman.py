"""Batched discrete Kalman filter: every array has a leading run axis B.

Shapes: state ``x`` (B, n); covariance ``P`` (B, n, n); measurement matrix ``H`` (m, n)
shared by the batch; measurement-noise variances ``R`` (m,) (diagonal).
The covariance update is the Joseph form ``P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ``, computed
with the structure of H (no n×n products with dense I − K H).

:func:`predict` / :func:`update` are the plain reference forms. The engine uses
:class:`StructuredKF`, which keeps ``[P | x]`` as one (B, 12, 13) array and exploits
``Φ = [[Φ_A, M], [0, I]]`` and ``H = [H_c 0]`` (see its docstring); it is checked against the
reference forms in ``tests/test_performance_paths.py``.

Every product here is either elementwise (fixed order) or a stacked ``np.matmul``, which
multiplies each run's matrices on their own, so a run's numbers never depend on the batch.
"""

from __future__ import annotations

import numpy as np


def predict(x: np.ndarray, P: np.ndarray, Phi: np.ndarray, Qd_diag: np.ndarray):
    """Time update ``x⁻ = Φ x``, ``P⁻ = Φ P Φᵀ + Q_d`` (Q_d diagonal). Returns new arrays."""
    x = np.matmul(Phi, x[..., None])[..., 0]
    P = np.matmul(np.matmul(Phi, P), np.swapaxes(Phi, -1, -2))
    n = P.shape[-1]
    P.reshape(P.shape[:-2] + (n * n,))[..., :: n + 1] += Qd_diag
    return x, P


def _inverse_spd(S: np.ndarray) -> np.ndarray:
    """Inverse of a batch of symmetric positive-definite m×m matrices (closed form for m = 3)."""
    if S.shape[-1] != 3:
        return np.linalg.inv(S)
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 0, 2]
    d, e, f = S[..., 1, 1], S[..., 1, 2], S[..., 2, 2]
    A, Bc, C = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * A + b * Bc + c * C
    inv = np.empty_like(S)
    inv[..., 0, 0] = A
    inv[..., 0, 1] = inv[..., 1, 0] = Bc
    inv[..., 0, 2] = inv[..., 2, 0] = C
    inv[..., 1, 1] = a * f - c * c
    inv[..., 1, 2] = inv[..., 2, 1] = b * c - a * e
    inv[..., 2, 2] = a * d - b * b
    inv /= det[..., None, None]
    return inv


def update(x: np.ndarray, P: np.ndarray, innovation: np.ndarray, H: np.ndarray, R_diag: np.ndarray):
    """Measurement update with innovation ``ν = z − H x⁻``; Joseph-form covariance.

    ``H`` with the identity in its first m columns and zeros elsewhere (a direct measurement of
    the first m states, e.g. the INS velocity) takes a fast path that only slices P.

    Returns
    -------
    x_post, P_post : ndarray
    S : ndarray, shape (B, m, m)
        Innovation covariance ``H P⁻ Hᵀ + R``.
    """
    m, n = H.shape
    direct = _is_direct(H)
    if direct:
        PHT = P[..., :, :m]                                  # (B, n, m)
        S = PHT[..., :m, :].copy()
    else:
        PHT = np.matmul(P, H.T)
        S = np.matmul(H, PHT)
    S.reshape(S.shape[:-2] + (m * m,))[..., :: m + 1] += R_diag
    K = np.matmul(PHT, _inverse_spd(S))                      # (B, n, m)
    x = x + np.matmul(K, innovation[..., None])[..., 0]
    # Joseph form with A = I − K H:  A P Aᵀ = (P − K (H P)) − ((P − K H P) Hᵀ) Kᵀ
    HP = P[..., :m, :] if direct else np.matmul(H, P)        # (B, m, n)
    AP = P - np.matmul(K, HP)
    APHT = AP[..., :, :m] if direct else np.matmul(AP, H.T)
    P = AP - np.matmul(APHT, np.swapaxes(K, -1, -2)) + np.matmul(K * R_diag, np.swapaxes(K, -1, -2))
    P += np.swapaxes(P, -1, -2)
    P *= 0.5
    return x, P, S


def _is_direct(H: np.ndarray) -> bool:
    m = H.shape[0]
    return bool(np.array_equal(H[:, :m], np.eye(m)) and not np.any(H[:, m:]))


def sigmas(P: np.ndarray) -> np.ndarray:
    """Standard deviations ``√diag P``, shape (B, n)."""
    return np.sqrt(np.diagonal(P, axis1=-2, axis2=-1))


# --- structured, in-place filter used by the engine ---------------------------------------------

#: Cofactor index table of a symmetric 3×3 matrix flattened row-major: ``cof[i] = s[a] s[b] − s[c] s[d]``
#: (the same products as :func:`_inverse_spd`, upper-triangle entries only).
_COF3 = np.array([(4, 8, 5, 5), (2, 5, 1, 8), (1, 5, 2, 4),
                  (2, 5, 1, 8), (0, 8, 2, 2), (1, 2, 0, 5),
                  (1, 5, 2, 4), (1, 2, 0, 5), (0, 4, 1, 1)]).T


def inverse_spd_into(S: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out = S⁻¹`` for a batch of SPD matrices; closed form (same arithmetic as
    :func:`_inverse_spd`) for 3×3, LAPACK per matrix otherwise."""
    m = S.shape[-1]
    if m != 3:
        out[...] = np.linalg.inv(S)
        return out
    B = S.shape[0]
    s = S.reshape(B, 9)
    o = out.reshape(B, 9)
    ia, ib, ic, id_ = _COF3
    np.multiply(s[:, ia], s[:, ib], out=o)
    o -= s[:, ic] * s[:, id_]
    det = s[:, 0] * o[:, 0]
    det += s[:, 1] * o[:, 1]
    det += s[:, 2] * o[:, 2]
    o /= det[:, None]
    return out


class Measurement:
    """Structure of a measurement matrix ``H = [H_c 0]`` whose non-zero columns are the first c.

    ``direct`` when ``H_c = I`` (m = c): then ``P Hᵀ`` and ``H P`` are slices of P.
    """

    def __init__(self, H: np.ndarray, R_diag: np.ndarray):
        H = np.asarray(H, float)
        self.m, n = H.shape
        nz = np.flatnonzero(np.any(H != 0, axis=0))
        self.c = int(nz.max()) + 1 if nz.size else self.m
        self.Hc = np.ascontiguousarray(H[:, : self.c])
        self.HcT = np.ascontiguousarray(self.Hc.T)
        self.direct = self.c == self.m and bool(np.array_equal(self.Hc, np.eye(self.m)))
        self.R = np.asarray(R_diag, float)
        self.R_mat = np.diag(self.R)


class StructuredKF:
    """Batched KF on ``PX = [P ; xᵀ]`` (B, 13, 12), updated in place with preallocated buffers.

    Keeping x as a 13th row makes every P block a contiguous 144-element run per matrix and lets
    each stacked product carry the state along. Predict, with ``G = [Φ_A  M]`` the top block row
    of Φ (6×12 per run)::

        Y = [P ; xᵀ] Gᵀ          (13×6)   = [P Gᵀ ; (G x)ᵀ]
        P⁻_{0:6,0:6}  = G Y_{0:12}        = (Φ P Φᵀ)_{0:6, 0:6}
        P⁻_{6:12,0:6} = Y_{6:12},  P⁻_{0:6,6:12} = its transpose,  P⁻_{6:12,6:12} = P_22
        x⁻_{0:6} = G x,  P⁻ += Q_d (diagonal)

    Update (Joseph form, any gain K; K = P Hᵀ S⁻¹): with ``S = H P Hᵀ + R`` and
    ``Wᵀ = H P − S Kᵀ``::

        (I − K H) P (I − K H)ᵀ + K R Kᵀ = P − (P Hᵀ) Kᵀ − K Wᵀ

        [P⁺ ; x⁺ᵀ] = [P ; xᵀ] − [[P Hᵀ, K], [−νᵀ, 0]] · [Kᵀ ; Wᵀ]

    one (13×2m)·(2m×12) product (its last row is ``x⁺ = x⁻ + K ν``); then ``P⁺ ← ½ (P⁺ + P⁺ᵀ)``.
    """

    def __init__(self, P0: np.ndarray, B: int, qd_diag: np.ndarray, meas: Measurement, n: int = 12):
        self.n, self.meas = n, meas
        m = meas.m
        self.PX = np.zeros((B, n + 1, n))
        self.PX[:, :n, :] = P0
        self.qd = np.asarray(qd_diag, float)
        self._diag = self.PX.reshape(B, (n + 1) * n)[:, 0 : n * n : n + 1]
        self.Y = np.empty((B, n + 1, 6))
        self.TL = np.empty((B, 6, 6))
        self.S = np.empty((B, m, m))
        self.Sinv = np.empty((B, m, m))
        self.La = np.zeros((B, n + 1, 2 * m))
        self.Rm = np.empty((B, 2 * m, n))
        self.SKT = np.empty((B, m, n))
        self.HP = None if meas.direct else np.empty((B, m, n))
        self.T = np.empty((B, n + 1, n))
        self.sym = np.empty((B, n, n))
        self.nu = np.empty((B, m))

    @property
    def P(self) -> np.ndarray:
        return self.PX[:, : self.n, :]

    @property
    def x(self) -> np.ndarray:
        return self.PX[:, self.n, :]

    def predict(self, G: np.ndarray, GT: np.ndarray) -> None:
        """``P ← Φ P Φᵀ + Q_d``, ``x ← Φ x`` for ``Φ = [[G], [0 I]]``; G (B, 6, 12), GT = Gᵀ."""
        PX, Y, n = self.PX, self.Y, self.n
        np.matmul(PX, GT, out=Y)
        np.matmul(G, Y[:, :n], out=self.TL)
        PX[:, 0:6, 0:6] = self.TL
        PX[:, 6 : n + 1, 0:6] = Y[:, 6 : n + 1]
        PX[:, 0:6, 6:n] = Y[:, 6:n].transpose(0, 2, 1)
        self._diag += self.qd

    def update(self, z: np.ndarray):
        """Measurement update with z (B, m), in place. Returns ``(S, ν)``: the innovation
        covariance (B, m, m) and ``ν = z − H x⁻`` (B, m), both internal buffers."""
        PX, meas, n = self.PX, self.meas, self.n
        m, c = meas.m, meas.c
        S, La, Rm = self.S, self.La, self.Rm
        PHT = La[:, :n, :m]
        if meas.direct:
            La[:, :, :m] = PX[:, :, :m]                       # [P Hᵀ ; (H x)ᵀ]
            np.add(PX[:, :m, :m], meas.R_mat, out=S)
            HP = PX[:, :m, :]
        else:
            np.matmul(PX[:, :, :c], meas.HcT, out=La[:, :, :m])
            np.matmul(meas.Hc, PHT[:, :c, :], out=S)
            S += meas.R_mat
            HP = self.HP
            np.matmul(meas.Hc, PX[:, :c, :], out=HP)
        La[:, n, :m] -= z                                      # H x⁻ − z = −ν
        inverse_spd_into(S, self.Sinv)
        K = La[:, :n, m:]
        np.matmul(PHT, self.Sinv, out=K)
        KT = Rm[:, :m, :]
        KT[...] = K.transpose(0, 2, 1)
        np.matmul(S, KT, out=self.SKT)
        np.subtract(HP, self.SKT, out=Rm[:, m:, :])            # Wᵀ = H P − S Kᵀ
        np.matmul(La, Rm, out=self.T)
        PX -= self.T
        P = PX[:, :n, :]
        np.add(P, P.transpose(0, 2, 1), out=self.sym)
        np.multiply(self.sym, 0.5, out=P)
        np.negative(La[:, n, :m], out=self.nu)
        return S, self.nu
