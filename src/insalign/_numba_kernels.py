"""Optional compiled kernels (``pip install insalign[fast]``): one call advances a chunk of n
steps for every run of a batch — IMU scaling, strapdown, Φ rows, predict, update, EKF reset.

This module is imported only when numba is installed; :mod:`insalign.alignment` falls back to
the numpy path otherwise (or with ``INSALIGN_ENGINE=numpy``).

Layout: the runs of a batch are processed in blocks of ``alignment.NUMBA_LANES`` "lanes". Every operation
is written as a loop over the lanes innermost, with any reduction over a fixed small count
inside it, so LLVM vectorises across runs (each lane is one run; a lane's arithmetic is the
same IEEE sequence whether it runs in a vector register or in the scalar remainder loop). No
fast-math and no FMA contraction are allowed, so:

* the strapdown, the IMU scaling and the Φ rows repeat the numpy path's arithmetic operation by
  operation: the INS state and the recorded truth are the same to the last bit (except where a
  rotation vector exceeds 1e-3 rad: there numba's libm ``sin``/``cos`` may differ from numpy's
  by an ulp);
* the filter does the same algebra as :class:`insalign.kalman.StructuredKF` (structured predict,
  Joseph update, symmetrisation) with its own summation order, so P and x differ from the
  numpy path's BLAS products by rounding only — see ``docs/performance.md`` for how far that
  rounding is amplified by the Riccati recursion;
* each run's numbers are independent of the batch size and of its position in the batch.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy", "boundscheck": False}

# The lane count (alignment.NUMBA_LANES) is passed to :func:`chunk` at run time on purpose: a
# compile-time count lets LLVM unroll the lane loops completely, after which it no longer
# vectorises them.


# --- strapdown -----------------------------------------------------------------------------------

@njit(**_JIT)
def _increments(raw, i, sigma, mean, T, ekf, calib, a, f, W):
    """a, f (4, 3, W) for step i from raw normals (4n, 6, W): (raw σ + mean) T [− calib T]."""
    for s in range(4):
        row = 4 * i + s
        for comp in range(3):
            sa, sf = sigma[comp], sigma[3 + comp]
            for w in range(W):
                a[s, comp, w] = (raw[row, comp, w] * sa + mean[comp, w]) * T
                f[s, comp, w] = (raw[row, 3 + comp, w] * sf + mean[3 + comp, w]) * T
            if ekf:
                for w in range(W):
                    a[s, comp, w] = a[s, comp, w] - calib[3 + comp, w] * T
                    f[s, comp, w] = f[s, comp, w] - calib[comp, w] * T


@njit(**_JIT)
def _strapdown_pre(a, f, coning, cc, phi, dvb, W):
    """Rotation vector φ (3, W) and Δv_b (3, W) of one step (strapdown.StrapdownINS.advance)."""
    c1, c2, c3 = cc[0], cc[1], cc[2]
    for w in range(W):
        th0 = a[0, 0, w] + a[1, 0, w]
        th1 = a[0, 1, w] + a[1, 1, w]
        th2 = a[0, 2, w] + a[1, 2, w]
        th0 = th0 + a[2, 0, w]
        th1 = th1 + a[2, 1, w]
        th2 = th2 + a[2, 2, w]
        th0 = th0 + a[3, 0, w]
        th1 = th1 + a[3, 1, w]
        th2 = th2 + a[3, 2, w]
        dl0 = f[0, 0, w] + f[1, 0, w]
        dl1 = f[0, 1, w] + f[1, 1, w]
        dl2 = f[0, 2, w] + f[1, 2, w]
        dl0 = dl0 + f[2, 0, w]
        dl1 = dl1 + f[2, 1, w]
        dl2 = dl2 + f[2, 2, w]
        dl0 = dl0 + f[3, 0, w]
        dl1 = dl1 + f[3, 1, w]
        dl2 = dl2 + f[3, 2, w]
        b0 = (th1 * dl2 - th2 * dl1) * 0.5 + dl0
        b1 = (th2 * dl0 - th0 * dl2) * 0.5 + dl1
        b2 = (th0 * dl1 - th1 * dl0) * 0.5 + dl2
        if coning:
            ca0 = c1 * a[0, 0, w] + c2 * a[1, 0, w]
            ca1 = c1 * a[0, 1, w] + c2 * a[1, 1, w]
            ca2 = c1 * a[0, 2, w] + c2 * a[1, 2, w]
            ca0 = ca0 + c3 * a[2, 0, w]
            ca1 = ca1 + c3 * a[2, 1, w]
            ca2 = ca2 + c3 * a[2, 2, w]
            cv0 = c1 * f[0, 0, w] + c2 * f[1, 0, w]
            cv1 = c1 * f[0, 1, w] + c2 * f[1, 1, w]
            cv2 = c1 * f[0, 2, w] + c2 * f[1, 2, w]
            cv0 = cv0 + c3 * f[2, 0, w]
            cv1 = cv1 + c3 * f[2, 1, w]
            cv2 = cv2 + c3 * f[2, 2, w]
            a40, a41, a42 = a[3, 0, w], a[3, 1, w], a[3, 2, w]
            v40, v41, v42 = f[3, 0, w], f[3, 1, w], f[3, 2, w]
            s0 = (ca1 * v42 - ca2 * v41) + (cv1 * a42 - cv2 * a41)
            s1 = (ca2 * v40 - ca0 * v42) + (cv2 * a40 - cv0 * a42)
            s2 = (ca0 * v41 - ca1 * v40) + (cv0 * a41 - cv1 * a40)
            dvb[0, w] = b0 + s0
            dvb[1, w] = b1 + s1
            dvb[2, w] = b2 + s2
            phi[0, w] = (ca1 * a42 - ca2 * a41) + th0
            phi[1, w] = (ca2 * a40 - ca0 * a42) + th1
            phi[2, w] = (ca0 * a41 - ca1 * a40) + th2
        else:
            dvb[0, w], dvb[1, w], dvb[2, w] = b0, b1, b2
            phi[0, w], phi[1, w], phi[2, w] = th0, th1, th2


@njit(**_JIT)
def _quat_from_rotvec(phi, r, W):
    """rotations.quat_from_rotvec_soa over the lanes: the series in a vector loop, the rare
    ``|φ| ≥ 1e-3 rad`` lanes fixed up with sin/cos afterwards."""
    big = False
    for w in range(W):
        p0, p1, p2 = phi[0, w], phi[1, w], phi[2, w]
        a2 = p0 * p0 + p1 * p1
        a2 = a2 + p2 * p2
        k = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
        r[0, w] = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
        r[1, w] = k * p0
        r[2, w] = k * p1
        r[3, w] = k * p2
        big |= not (a2 < 1e-6)
    if big:
        for w in range(W):
            p0, p1, p2 = phi[0, w], phi[1, w], phi[2, w]
            a2 = p0 * p0 + p1 * p1
            a2 = a2 + p2 * p2
            if not (a2 < 1e-6):
                an = np.sqrt(a2)
                k = np.sin(0.5 * an) / an
                r[0, w] = np.cos(0.5 * an)
                r[1, w] = k * p0
                r[2, w] = k * p1
                r[3, w] = k * p2


@njit(**_JIT)
def _normalise(q, W):
    for w in range(W):
        t0, t1, t2, t3 = q[0, w] * q[0, w], q[1, w] * q[1, w], q[2, w] * q[2, w], q[3, w] * q[3, w]
        ns = t0 + t1
        ns = ns + t2
        ns = ns + t3
        ns = np.sqrt(ns)
        q[0, w] = q[0, w] / ns
        q[1, w] = q[1, w] / ns
        q[2, w] = q[2, w] / ns
        q[3, w] = q[3, w] / ns


@njit(**_JIT)
def _qmul_left(lw, lx, ly, lz, q, out, W):
    """out = l ⊗ q (rotations.quat_multiply_soa) for a constant l; out may be q."""
    for w in range(W):
        qw, qx, qy, qz = q[0, w], q[1, w], q[2, w], q[3, w]
        out[0, w] = lw * qw - lx * qx - ly * qy - lz * qz
        out[1, w] = lw * qx + lx * qw + ly * qz - lz * qy
        out[2, w] = lw * qy - lx * qz + ly * qw + lz * qx
        out[3, w] = lw * qz + lx * qy - ly * qx + lz * qw


@njit(**_JIT)
def _C_from_quat(q, C, W):
    for w in range(W):
        qw, x, y, z = q[0, w], q[1, w], q[2, w], q[3, w]
        ww, xx, yy, zz = qw * qw, x * x, y * y, z * z
        xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, qw * x, qw * y, qw * z
        C[0, 0, w] = ww + xx - yy - zz
        C[0, 1, w] = 2.0 * (xy - wz)
        C[0, 2, w] = 2.0 * (xz + wy)
        C[1, 0, w] = 2.0 * (xy + wz)
        C[1, 1, w] = ww - xx + yy - zz
        C[1, 2, w] = 2.0 * (yz - wx)
        C[2, 0, w] = 2.0 * (xz - wy)
        C[2, 1, w] = 2.0 * (yz + wx)
        C[2, 2, w] = ww - xx - yy + zz


@njit(**_JIT)
def _body_chain(p, r, W):
    """p ← p ⊗ r (as the numpy path: Σ_j p_j col_j(r) in the order j = 0..3)."""
    for w in range(W):
        rw, rx, ry, rz = r[0, w], r[1, w], r[2, w], r[3, w]
        p0, p1, p2, p3 = p[0, w], p[1, w], p[2, w], p[3, w]
        n0 = rw * p0 + -rx * p1
        n1 = rx * p0 + rw * p1
        n2 = ry * p0 + -rz * p1
        n3 = rz * p0 + ry * p1
        n0 = n0 + -ry * p2
        n1 = n1 + rz * p2
        n2 = n2 + rw * p2
        n3 = n3 + -rx * p2
        p[0, w] = n0 + -rz * p3
        p[1, w] = n1 + -ry * p3
        p[2, w] = n2 + rx * p3
        p[3, w] = n3 + rw * p3


@njit(**_JIT)
def _velocity(Cp, dvb, v, zeta, A1, A2, g, dt, W):
    """v ← v + ((g − 2Ω×v) Δt + (I − ½[ζ×]) C_{k−1} Δv_b) (numpy path's order)."""
    z0, z1, z2 = zeta[0], zeta[1], zeta[2]
    for w in range(W):
        b0, b1, b2 = dvb[0, w], dvb[1, w], dvb[2, w]
        d0 = Cp[0, 0, w] * b0 + Cp[0, 1, w] * b1
        d1 = Cp[1, 0, w] * b0 + Cp[1, 1, w] * b1
        d2 = Cp[2, 0, w] * b0 + Cp[2, 1, w] * b1
        d0 = d0 + Cp[0, 2, w] * b2
        d1 = d1 + Cp[1, 2, w] * b2
        d2 = d2 + Cp[2, 2, w] * b2
        h0 = z1 * d2 - z2 * d1
        h1 = z2 * d0 - z0 * d2
        h2 = z0 * d1 - z1 * d0
        d0 = d0 - 0.5 * h0
        d1 = d1 - 0.5 * h1
        d2 = d2 - 0.5 * h2
        v0, v1, v2 = v[0, w], v[1, w], v[2, w]
        w0 = v2 * A1[0] - v1 * A2[0]
        w1 = v0 * A1[1] - v2 * A2[1]
        w2 = v1 * A1[2] - v0 * A2[2]
        v[0, w] = v0 + ((g[0] - w0) * dt + d0)
        v[1, w] = v1 + ((g[1] - w1) * dt + d1)
        v[2, w] = v2 + ((g[2] - w2) * dt + d2)


# --- filter --------------------------------------------------------------------------------------

@njit(**_JIT)
def _rows(Cp, Gam, M, W):
    """M = Γ B(D) (6, 6, W), error_model.Discretisation.transition_rows (Γ21 = 0 is skipped)."""
    for bi in range(2):
        for bj in range(2):
            if bi == 1 and bj == 0:
                continue                                  # Γ21 = 0 exactly (checked by the caller)
            for rr in range(3):
                sg = 1.0 if bj == 0 else -1.0
                g0 = sg * Gam[3 * bi + rr, 3 * bj + 0]
                g1 = sg * Gam[3 * bi + rr, 3 * bj + 1]
                g2 = sg * Gam[3 * bi + rr, 3 * bj + 2]
                for c in range(3):
                    for w in range(W):
                        m = g0 * Cp[0, c, w] + g1 * Cp[1, c, w]
                        M[3 * bi + rr, 3 * bj + c, w] = m + g2 * Cp[2, c, w]


@njit(**_JIT)
def _predict(PX, PhiA, M, qd, Y, W):
    """kalman.StructuredKF.predict over the lanes; PX (13, 12, W) = [P ; xᵀ], G = [Φ_A  M].

    Rows 3..5 of Φ_A and of M vanish in columns 0..2 (A is block upper triangular); those exact
    zeros are skipped, which leaves every sum unchanged.
    """
    for r in range(13):
        for c in range(3):
            f0, f1, f2, f3, f4, f5 = PhiA[c, 0], PhiA[c, 1], PhiA[c, 2], PhiA[c, 3], PhiA[c, 4], PhiA[c, 5]
            for w in range(W):
                s = PX[r, 0, w] * f0
                s += PX[r, 1, w] * f1
                s += PX[r, 2, w] * f2
                s += PX[r, 3, w] * f3
                s += PX[r, 4, w] * f4
                s += PX[r, 5, w] * f5
                for k in range(6):
                    s += PX[r, 6 + k, w] * M[c, k, w]
                Y[r, c, w] = s
        for c in range(3, 6):
            f3, f4, f5 = PhiA[c, 3], PhiA[c, 4], PhiA[c, 5]
            for w in range(W):
                s = PX[r, 3, w] * f3
                s += PX[r, 4, w] * f4
                s += PX[r, 5, w] * f5
                s += PX[r, 9, w] * M[c, 3, w]
                s += PX[r, 10, w] * M[c, 4, w]
                s += PX[r, 11, w] * M[c, 5, w]
                Y[r, c, w] = s
    # top-left block G Y_{0:12}: upper triangle, mirrored
    for a in range(3):
        g0, g1, g2, g3, g4, g5 = PhiA[a, 0], PhiA[a, 1], PhiA[a, 2], PhiA[a, 3], PhiA[a, 4], PhiA[a, 5]
        for c in range(a, 6):
            for w in range(W):
                s = g0 * Y[0, c, w]
                s += g1 * Y[1, c, w]
                s += g2 * Y[2, c, w]
                s += g3 * Y[3, c, w]
                s += g4 * Y[4, c, w]
                s += g5 * Y[5, c, w]
                for rr in range(6):
                    s += M[a, rr, w] * Y[6 + rr, c, w]
                PX[a, c, w] = s
                PX[c, a, w] = s
    for a in range(3, 6):
        g3, g4, g5 = PhiA[a, 3], PhiA[a, 4], PhiA[a, 5]
        for c in range(a, 6):
            for w in range(W):
                s = g3 * Y[3, c, w]
                s += g4 * Y[4, c, w]
                s += g5 * Y[5, c, w]
                s += M[a, 3, w] * Y[9, c, w]
                s += M[a, 4, w] * Y[10, c, w]
                s += M[a, 5, w] * Y[11, c, w]
                PX[a, c, w] = s
                PX[c, a, w] = s
    for r in range(6, 13):
        for c in range(6):
            for w in range(W):
                PX[r, c, w] = Y[r, c, w]
    for r in range(6, 12):
        for c in range(6):
            for w in range(W):
                PX[c, r, w] = Y[r, c, w]
    for i in range(12):
        q = qd[i]
        for w in range(W):
            PX[i, i, w] += q


@njit(**_JIT)
def _inverse_spd(S, m, Sinv, work, W):
    if m == 3:
        for w in range(W):
            a, b, c = S[0, 0, w], S[0, 1, w], S[0, 2, w]
            d, e, f = S[1, 1, w], S[1, 2, w], S[2, 2, w]
            A, Bc, C = d * f - e * e, c * e - b * f, b * e - c * d
            det = a * A + b * Bc
            det = det + c * C
            Sinv[0, 0, w] = A / det
            Sinv[0, 1, w] = Bc / det
            Sinv[1, 0, w] = Bc / det
            Sinv[0, 2, w] = C / det
            Sinv[2, 0, w] = C / det
            Sinv[1, 1, w] = (a * f - c * c) / det
            Sinv[1, 2, w] = (b * c - a * e) / det
            Sinv[2, 1, w] = (b * c - a * e) / det
            Sinv[2, 2, w] = (a * d - b * b) / det
        return
    # Gauss-Jordan on [S | I] (SPD: no pivoting needed)
    for i in range(m):
        for j in range(m):
            for w in range(W):
                work[i, j, w] = S[i, j, w]
                work[i, m + j, w] = 1.0 if i == j else 0.0
    for i in range(m):
        for j in range(2 * m):
            if j != i:
                for w in range(W):
                    work[i, j, w] = work[i, j, w] / work[i, i, w]
        for w in range(W):
            work[i, i, w] = 1.0
        for rr in range(m):
            if rr != i:
                for j in range(2 * m):
                    if j != i:
                        for w in range(W):
                            work[rr, j, w] = work[rr, j, w] - work[rr, i, w] * work[i, j, w]
                for w in range(W):
                    work[rr, i, w] = 0.0
    for i in range(m):
        for j in range(m):
            for w in range(W):
                Sinv[i, j, w] = work[i, m + j, w]


@njit(**_JIT)
def _update_direct3(PX, z, R, S, Sinv, K, WT, T, nu, W):
    """kalman.StructuredKF.update over the lanes for H = [I₃ 0] (the INS-velocity measurement):
    P Hᵀ and H P are slices of PX; every reduction has a constant length (vectorised)."""
    r0, r1, r2 = R[0], R[1], R[2]
    for a in range(3):
        for b in range(3):
            ra = r0 if a == 0 else (r1 if a == 1 else r2)
            if a != b:
                ra = 0.0
            for w in range(W):
                S[a, b, w] = PX[a, b, w] + ra
        for w in range(W):
            nu[a, w] = z[a, w] - PX[12, a, w]
    _inverse_spd(S, 3, Sinv, Sinv, W)
    for r in range(12):
        for a in range(3):
            for w in range(W):
                s = PX[r, 0, w] * Sinv[0, a, w]
                s += PX[r, 1, w] * Sinv[1, a, w]
                s += PX[r, 2, w] * Sinv[2, a, w]
                K[r, a, w] = s
    for k in range(12):
        for a in range(3):
            for w in range(W):
                s = S[a, 0, w] * K[k, 0, w]
                s += S[a, 1, w] * K[k, 1, w]
                s += S[a, 2, w] * K[k, 2, w]
                WT[a, k, w] = PX[k, a, w] - s
    for r in range(12):
        for k in range(12):
            for w in range(W):
                s = PX[r, 0, w] * K[k, 0, w]
                s += PX[r, 1, w] * K[k, 1, w]
                s += PX[r, 2, w] * K[k, 2, w]
                s += K[r, 0, w] * WT[0, k, w]
                s += K[r, 1, w] * WT[1, k, w]
                s += K[r, 2, w] * WT[2, k, w]
                T[r, k, w] = PX[r, k, w] - s
    for k in range(12):
        for w in range(W):
            s = -nu[0, w] * K[k, 0, w]
            s += -nu[1, w] * K[k, 1, w]
            s += -nu[2, w] * K[k, 2, w]
            PX[12, k, w] -= s
    _symmetrise(PX, T, W)


@njit(**_JIT)
def _symmetrise(PX, T, W):
    for r in range(12):
        for k in range(r, 12):
            for w in range(W):
                s = (T[r, k, w] + T[k, r, w]) * 0.5
                PX[r, k, w] = s
                PX[k, r, w] = s


@njit(**_JIT)
def _update(PX, z, Hc, c_cols, R, S, Sinv, PHT, K, WT, T, work, nu, W):
    """kalman.StructuredKF.update over the lanes for a general ``H = [H_c 0]`` (m rows,
    c_cols columns); reductions accumulate in memory, vectorised over the lanes."""
    m = R.shape[0]
    for r in range(13):
        for a in range(m):
            for w in range(W):
                PHT[r, a, w] = 0.0
            for k in range(c_cols):
                h = Hc[a, k]
                for w in range(W):
                    PHT[r, a, w] += PX[r, k, w] * h
    for a in range(m):
        for b in range(m):
            for w in range(W):
                S[a, b, w] = 0.0
            for k in range(c_cols):
                h = Hc[a, k]
                for w in range(W):
                    S[a, b, w] += h * PHT[k, b, w]
            if a == b:
                for w in range(W):
                    S[a, b, w] += R[a]
        for w in range(W):
            nu[a, w] = z[a, w] - PHT[12, a, w]
    _inverse_spd(S, m, Sinv, work, W)
    for r in range(12):
        for a in range(m):
            for w in range(W):
                K[r, a, w] = 0.0
            for b in range(m):
                for w in range(W):
                    K[r, a, w] += PHT[r, b, w] * Sinv[b, a, w]
    # Wᵀ = H P − S Kᵀ  (H P = (P Hᵀ)ᵀ)
    for k in range(12):
        for a in range(m):
            for w in range(W):
                WT[a, k, w] = 0.0
            for b in range(m):
                for w in range(W):
                    WT[a, k, w] += S[a, b, w] * K[k, b, w]
            for w in range(W):
                WT[a, k, w] = PHT[k, a, w] - WT[a, k, w]
    # [P ; xᵀ] −= [[P Hᵀ, K], [−νᵀ, 0]] [Kᵀ ; Wᵀ]
    for r in range(12):
        for k in range(12):
            for w in range(W):
                T[r, k, w] = 0.0
            for a in range(m):
                for w in range(W):
                    T[r, k, w] += PHT[r, a, w] * K[k, a, w]
            for a in range(m):
                for w in range(W):
                    T[r, k, w] += K[r, a, w] * WT[a, k, w]
            for w in range(W):
                T[r, k, w] = PX[r, k, w] - T[r, k, w]
    for k in range(12):
        for w in range(W):
            nu_k = 0.0
            for a in range(m):
                nu_k += -nu[a, w] * K[k, a, w]
            PX[12, k, w] -= nu_k
    _symmetrise(PX, T, W)


# --- driver --------------------------------------------------------------------------------------

@njit(**_JIT)
def chunk(raw, sigma, mean, T, coning, cc, nav, anchor, j0, zeta, A1, A2, g, dt, PhiA, Gam, qd,
          Hc, c_cols, direct, R, vel_noise, has_vel, mag_meas, has_mag, mag_field,
          ekf, reset_every, zupt, k0, record_every,
          q, C, p, v, PX, calib,
          rec_prior, rec_post, rec_nu, rec_S, rec_q, rec_v, rec_calib, rec_q_post, rec_calib_post,
          lanes):
    """Advance n = raw.shape[1] // 4 steps for every run; the state arrays (leading run axis)
    are updated in place.

    Per recorded step (global step k ≡ 0 mod record_every, in order) it stores the prior and
    posterior ``[P ; xᵀ]``, ν, diag S, and the INS attitude/velocity after the step (EKF: also
    the calibration before and after the reset, and the attitude after the reset). Returns the
    anchor count of the quaternion chain (strapdown.ANCHOR) after the chunk.
    """
    B = raw.shape[0]
    n = raw.shape[1] // 4
    m = R.shape[0]
    L = lanes
    W = L
    raw_l = np.empty((raw.shape[1], 6, L))
    mean_l = np.empty((6, L))
    calib_l = np.empty((6, L))
    a = np.empty((4, 3, L))
    f = np.empty((4, 3, L))
    phi = np.empty((3, L))
    dvb = np.empty((3, L))
    rq = np.empty((4, L))
    ql = np.empty((4, L))
    pl = np.empty((4, L))
    vl = np.empty((3, L))
    Cl = np.empty((3, 3, L))
    Cp = np.empty((3, 3, L))
    M = np.zeros((6, 6, L))
    Y = np.empty((13, 6, L))
    PXl = np.empty((13, 12, L))
    S = np.empty((m, m, L))
    Sinv = np.empty((m, m, L))
    PHT = np.empty((13, m, L))
    K = np.empty((12, m, L))
    WT = np.empty((m, 12, L))
    Tm = np.empty((12, 12, L))
    work = np.empty((m, 2 * m, L))
    nu = np.empty((m, L))
    z = np.empty((m, L))
    j_end = j0
    for b0 in range(0, B, L):
        nb = min(L, B - b0)
        # gather the block into lanes (lanes ≥ nb repeat the last run: computed, never stored)
        for w in range(L):
            bb = b0 + min(w, nb - 1)
            for row in range(raw.shape[1]):
                for s in range(6):
                    raw_l[row, s, w] = raw[bb, row, s]
            for s in range(6):
                mean_l[s, w] = mean[bb, s]
                calib_l[s, w] = calib[bb, s]
            for s in range(4):
                ql[s, w] = q[bb, s]
                pl[s, w] = p[bb, s]
            for s in range(3):
                vl[s, w] = v[bb, s]
                for t in range(3):
                    Cl[s, t, w] = C[bb, s, t]
            for s in range(13):
                for t in range(12):
                    PXl[s, t, w] = PX[bb, s, t]
        j = j0
        r_i = 0
        for i in range(n):
            k = k0 + i + 1
            _increments(raw_l, i, sigma, mean_l, T, ekf, calib_l, a, f, W)
            for s in range(3):
                for t in range(3):
                    for w in range(W):
                        Cp[s, t, w] = Cl[s, t, w]
            _rows(Cp, Gam, M, W)                                   # linearised at D_p,INS,k−1^b
            # strapdown (strapdown.StrapdownINS.advance, one step)
            _strapdown_pre(a, f, coning, cc, phi, dvb, W)
            _quat_from_rotvec(phi, rq, W)
            _body_chain(pl, rq, W)
            _normalise(pl, W)
            _qmul_left(nav[j, 0], nav[j, 1], nav[j, 2], nav[j, 3], pl, ql, W)
            j += 1
            if j == anchor:
                for s in range(4):
                    for w in range(W):
                        pl[s, w] = ql[s, w]
                _normalise(pl, W)
                j = 0
            _C_from_quat(ql, Cl, W)
            _velocity(Cp, dvb, vl, zeta, A1, A2, g, dt, W)
            # filter
            _predict(PXl, PhiA, M, qd, Y, W)
            for s in range(3):
                if has_vel:
                    for w in range(W):
                        z[s, w] = vl[s, w] + vel_noise[b0 + min(w, nb - 1), i, s]
                else:
                    for w in range(W):
                        z[s, w] = vl[s, w]
            if has_mag:
                for rr in range(3):
                    for w in range(W):
                        bb = b0 + min(w, nb - 1)
                        s_ = Cl[rr, 0, w] * mag_meas[bb, i, 0] + Cl[rr, 1, w] * mag_meas[bb, i, 1]
                        s_ = s_ + Cl[rr, 2, w] * mag_meas[bb, i, 2]
                        z[3 + rr, w] = s_ - mag_field[rr]
            rec = k % record_every == 0
            if rec:
                for w in range(nb):
                    for s in range(13):
                        for t in range(12):
                            rec_prior[b0 + w, r_i, s, t] = PXl[s, t, w]
                    for s in range(4):
                        rec_q[b0 + w, r_i, s] = ql[s, w]
                    for s in range(3):
                        rec_v[b0 + w, r_i, s] = vl[s, w]
                    if ekf:
                        for s in range(6):
                            rec_calib[b0 + w, r_i, s] = calib_l[s, w]
            if direct and m == 3:
                _update_direct3(PXl, z, R, S, Sinv, K, WT, Tm, nu, W)
            else:
                _update(PXl, z, Hc, c_cols, R, S, Sinv, PHT, K, WT, Tm, work, nu, W)
            if ekf and k % reset_every == 0:
                # alignment._reset: velocity, attitude correction, accumulated calibration
                if not zupt:
                    for s in range(3):
                        for w in range(W):
                            vl[s, w] = vl[s, w] - PXl[12, s, w]
                for s in range(3):
                    for w in range(W):
                        phi[s, w] = PXl[12, 3 + s, w]
                _quat_from_rotvec(phi, rq, W)
                for w in range(W):
                    lw, lx, ly, lz = rq[0, w], rq[1, w], rq[2, w], rq[3, w]
                    qw, qx, qy, qz = ql[0, w], ql[1, w], ql[2, w], ql[3, w]
                    ql[0, w] = lw * qw - lx * qx - ly * qy - lz * qz
                    ql[1, w] = lw * qx + lx * qw + ly * qz - lz * qy
                    ql[2, w] = lw * qy - lx * qz + ly * qw + lz * qx
                    ql[3, w] = lw * qz + lx * qy - ly * qx + lz * qw
                _normalise(ql, W)
                _C_from_quat(ql, Cl, W)
                for s in range(4):
                    for w in range(W):
                        pl[s, w] = ql[s, w]
                j = 0
                if zupt:
                    for s in range(3):
                        for w in range(W):
                            vl[s, w] = 0.0
                for s in range(6):
                    for w in range(W):
                        calib_l[s, w] = calib_l[s, w] + PXl[12, 6 + s, w]
                for s in range(12):
                    for w in range(W):
                        PXl[12, s, w] = 0.0
            if rec:
                for w in range(nb):
                    for s in range(13):
                        for t in range(12):
                            rec_post[b0 + w, r_i, s, t] = PXl[s, t, w]
                    for s in range(m):
                        rec_nu[b0 + w, r_i, s] = nu[s, w]
                        rec_S[b0 + w, r_i, s] = S[s, s, w]
                    if ekf:
                        for s in range(4):
                            rec_q_post[b0 + w, r_i, s] = ql[s, w]
                        for s in range(6):
                            rec_calib_post[b0 + w, r_i, s] = calib_l[s, w]
                r_i += 1
        # scatter the state back
        for w in range(nb):
            bb = b0 + w
            for s in range(6):
                calib[bb, s] = calib_l[s, w]
            for s in range(4):
                q[bb, s] = ql[s, w]
                p[bb, s] = pl[s, w]
            for s in range(3):
                v[bb, s] = vl[s, w]
                for t in range(3):
                    C[bb, s, t] = Cl[s, t, w]
            for s in range(13):
                for t in range(12):
                    PX[bb, s, t] = PXl[s, t, w]
        j_end = j
    return j_end
