"""The loop's own phases: what the time loop does besides physics — start the Φ rows, copy the
records out, and the EKF reset — each a kernel with its plain twin (``*_numpy``) beside it.

Records (:class:`insalign.filter.loop.Records`, (B, r, …) per chunk) are written for run
``b0 + w`` of lane w < nb only (the lanes past the last run repeat it and are never stored).
"""

from __future__ import annotations

import numpy as np
from numba import literally

from insalign.core.jit import kernel
from insalign.core.states import N_NAV, PSI, V
from insalign.physics.error_model import reset_covariance_lanes, reset_covariance_lanes_numpy
from insalign.physics.strapdown import reset_lanes, reset_lanes_numpy


@kernel
def constant_rows_lanes(M0, M, W):
    """``M[:, :, w] ← M0`` (6, N − 6): the attitude-independent part of Φ's top block row."""
    for r in range(M0.shape[0]):
        for c in range(M0.shape[1]):
            for w in range(W):
                M[r, c, w] = M0[r, c]


def constant_rows_lanes_numpy(M0, M, W):
    M[...] = M0[..., None]


@kernel
def record_prior_lanes(rec, r_i, b0, nb, PX, q, v, calib, N):
    """Record r_i: the prior ``[P ; xᵀ]``, the INS attitude and velocity after the step and the
    EKF's accumulated calibration before the step's reset."""
    literally(N)
    for w in range(nb):
        for s in range(N + 1):
            for t in range(N):
                rec.prior[b0 + w, r_i, s, t] = PX[s, t, w]
        for s in range(4):
            rec.q[b0 + w, r_i, s] = q[s, w]
        for s in range(3):
            rec.v[b0 + w, r_i, s] = v[s, w]
        for s in range(calib.shape[0]):
            rec.calib[b0 + w, r_i, s] = calib[s, w]


def record_prior_lanes_numpy(rec, r_i, b0, nb, PX, q, v, calib, N):
    rec.prior[b0:b0 + nb, r_i] = np.moveaxis(PX[..., :nb], -1, 0)
    rec.q[b0:b0 + nb, r_i] = q[:, :nb].T
    rec.v[b0:b0 + nb, r_i] = v[:, :nb].T
    rec.calib[b0:b0 + nb, r_i] = calib[:, :nb].T


@kernel
def record_post_lanes(rec, r_i, b0, nb, PX, nu, S, N):
    """Record r_i: the posterior ``[P ; xᵀ]`` (before the EKF's reset), ν and diag S."""
    literally(N)
    m = nu.shape[0]
    for w in range(nb):
        for s in range(N + 1):
            for t in range(N):
                rec.post[b0 + w, r_i, s, t] = PX[s, t, w]
        for s in range(m):
            rec.nu[b0 + w, r_i, s] = nu[s, w]
            rec.S[b0 + w, r_i, s] = S[s, s, w]


def record_post_lanes_numpy(rec, r_i, b0, nb, PX, nu, S, N):
    rec.post[b0:b0 + nb, r_i] = np.moveaxis(PX[..., :nb], -1, 0)
    rec.nu[b0:b0 + nb, r_i] = nu[:, :nb].T
    rec.S[b0:b0 + nb, r_i] = np.diagonal(S, axis1=0, axis2=1)[:nb]


@kernel
def record_reset_lanes(rec, r_i, b0, nb, q, calib):
    """Record r_i: the attitude and the accumulated calibration after the step's reset."""
    for w in range(nb):
        for s in range(4):
            rec.q_post[b0 + w, r_i, s] = q[s, w]
        for s in range(calib.shape[0]):
            rec.calib_post[b0 + w, r_i, s] = calib[s, w]


def record_reset_lanes_numpy(rec, r_i, b0, nb, q, calib):
    rec.q_post[b0:b0 + nb, r_i] = q[:, :nb].T
    rec.calib_post[b0:b0 + nb, r_i] = calib[:, :nb].T


@kernel
def decay_calibration_lanes(calib, cal, scale, W):
    """``calib[s] ← φ calib[s]`` with φ = scale[cal[s]] the step's decay of the state fed back there: with
    ``bias_model: gauss_markov`` the EKF's compensation of a Gauss–Markov bias decays as the bias's
    mean does, so that the residual b − Σb̂ obeys the filter's own −1/τ (a constant compensation
    would add Σb̂/τ to it). φ = 1 elsewhere (leaves the values bit for bit)."""
    for s in range(cal.shape[0]):
        f = scale[cal[s]]
        if f != 1.0:
            for w in range(W):
                calib[s, w] = calib[s, w] * f


def decay_calibration_lanes_numpy(calib, cal, scale, W):
    calib *= scale[cal][:, None]


@kernel
def ekf_reset_lanes(PX, v, q, C, calib, phi, r4, zupt, fb, E, Gw, W, N):
    """The EKF's reset after an update: the velocity (``V ← V − ΔV̂``, or zero with ``zupt``), the
    attitude (``D ← exp([ψ̂×]) D``), the accumulated calibration (``Σ ← Σ + x̂`` of the states
    ``fb.cal``: [∇̂ | ε̂ (| ŝ_a | ŝ_g)]), and x̂ ← 0 for these; the second-order terms move to the
    new attitude and, with ``fb.jacobian``, P ← G P Gᵀ (:func:`insalign.physics.error_model.reset_jacobian`).
    The instability states keep their estimate (it decays with the model). fb: :class:`Feedback`."""
    literally(N)
    if not zupt:
        for s in range(3):
            for w in range(W):
                v[s, w] = v[s, w] - PX[N, s, w]
    for s in range(3):
        for w in range(W):
            phi[s, w] = PX[N, N_NAV - 3 + s, w]
    if fb.c0 >= 0 or fb.jacobian:
        reset_covariance_lanes(PX, phi, fb.c0, fb.f_ned, fb.jacobian, zupt, E, Gw, W, N)
    reset_lanes(phi, q, C, r4, W)
    if zupt:
        for s in range(3):
            for w in range(W):
                v[s, w] = 0.0
    for s in range(fb.cal.shape[0]):
        j = fb.cal[s]
        for w in range(W):
            calib[s, w] = calib[s, w] + PX[N, j, w]
            PX[N, j, w] = 0.0
    for s in range(N_NAV):
        for w in range(W):
            PX[N, s, w] = 0.0


def ekf_reset_lanes_numpy(PX, v, q, C, calib, phi, r4, zupt, fb, E, Gw, W, N):
    if not zupt:
        v -= PX[N, V]
    phi[...] = PX[N, PSI]
    if fb.c0 >= 0 or fb.jacobian:
        reset_covariance_lanes_numpy(PX, phi, fb.c0, fb.f_ned, fb.jacobian, zupt, E, Gw, W, N)
    reset_lanes_numpy(phi, q, C, r4, W)
    if zupt:
        v[...] = 0.0
    calib += PX[N, fb.cal]
    PX[N, fb.cal] = 0.0
    PX[N, :N_NAV] = 0.0
