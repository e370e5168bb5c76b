"""Inertial-frame coarse alignment (issue 24): exact at rest, cancels a sway that ruins TRIAD, and
its linearised error model (P(0) of the fine filter, ``p0: from: coarse``) matches Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from insalign.core import earth
from insalign.core.rotations import C_ned_from_body_euler, rotvec_from_C
from insalign.core.units import DEG
from insalign.physics.base_motion import BaseMotionSpec
from insalign.physics.inertial_frame import (
    error_model,
    inertial_frame_alignment,
    noise_covariance,
    static_increments,
)
from insalign.physics.triad import error_jacobians, triad_from_increments

T = 0.01


def psi_of(C_est, C_true_ned_from_body):
    """Misalignment ψ (rad, NED) of estimates (B, 3, 3): D_p^t = exp(−[ψ×])."""
    return -rotvec_from_C(C_est @ np.swapaxes(C_true_ned_from_body, -1, -2))


@pytest.mark.parametrize("lat_deg, euler", [(34.0, (2.0, -3.0, 60.0)), (-60.0, (-10.0, 20.0, 250.0)),
                                            (5.0, (0.0, 0.0, 0.0))])
def test_exact_at_rest_with_perfect_sensors(lat_deg, euler):
    """Noise-free increments of a base at rest give the attitude at the window's end to 1e-8 rad
    (60 s: the heading comes from gravity turning by Ω cos λ t ≈ 2e-3 rad in inertial space, so
    rounding of 1e-12 in the vectors' directions is 1e-9 rad of heading)."""
    lat = lat_deg * DEG
    g, w = earth.gravity_ned(lat, 0.0), earth.earth_rate_ned(lat)
    C_nb = C_ned_from_body_euler(*(np.array(euler) * DEG))
    a, f = static_increments(C_nb.T, 6000, T, g, w)
    C = inertial_frame_alignment(a, f, T, g, w)
    assert np.linalg.norm(psi_of(C, C_nb[None])) < 1e-8


def sway_increments(window_s: float, runs: int = 4):
    lat = 34.0 * DEG
    g, w = earth.gravity_ned(lat, 0.0), earth.earth_rate_ned(lat)
    spec = BaseMotionSpec(np.array([5.0, 3.0, 2.0]) * DEG, 2 * np.pi / np.array([15.0, 12.0, 30.0]),
                          np.array([1.0, 1.0, 0.5]), 2 * np.pi / np.array([8.0, 9.0, 10.0]), True,
                          np.array([1.0, 0.5, -2.0]), 0.0, 0.5, window_s)
    m = spec.draw([np.random.default_rng(100 + i) for i in range(runs)], np.array([2.0, -3.0, 60.0]) * DEG, w, g)
    n = int(round(window_s / T))
    r = m.sensed_rates(-n, n, T)
    return m, r[..., 0:3] * T, r[..., 3:6] * T, g, w


def test_cancels_a_sway_that_ruins_triad():
    """Issue 24 acceptance: perfect sensors on the sway (5°/3°/2° at 15/12/30 s, 1/1/0.5 m of
    surge/sway/heave, lever arm 2.3 m): the inertial-frame heading error after 300 s < 0.01°
    (tilt < 0.001°), while TRIAD over the same window is off by more than 0.5° (the sway is in
    its averaged rates)."""
    m, a, f, g, w = sway_increments(300.0)
    C_end = m.attitude(np.zeros(1))[:, 0]
    psi = psi_of(inertial_frame_alignment(a, f, T, g, w), C_end)
    assert np.abs(psi[:, 2]).max() < 0.01 * DEG, psi / DEG
    assert np.abs(psi[:, 0:2]).max() < 0.001 * DEG
    C_mid = m.attitude(np.array([-150.0]))[:, 0]          # TRIAD's best case: the window's middle
    psi_triad = psi_of(triad_from_increments(a, f, T, g, w), C_mid)
    assert np.linalg.norm(psi_triad, axis=1).min() > 0.5 * DEG


def test_constant_errors_map_as_triads():
    """To first order a constant accelerometer bias or gyro drift gives TRIAD's misalignment
    (ψ_N = ∇_E/g, ψ_E = −∇_N/g, ψ_D ≈ ε_E/(Ω cos λ) − tan λ ∇_E/g): J_f and J_w's heading row
    within 1 % of TRIAD's; the tilt rows of J_w (the drift integrated over the window, which TRIAD
    does not have) are at most the window's length."""
    lat = 34.0 * DEG
    g, w = earth.gravity_ned(lat, 0.0), earth.earth_rate_ned(lat)
    C_bn = C_ned_from_body_euler(2 * DEG, -3 * DEG, 60 * DEG).T
    J_f, J_w, N_f, N_w = error_model(C_bn, 12000, T, g, w)
    Tf, Tw = error_jacobians(C_bn, g, w)
    np.testing.assert_allclose(J_f, Tf, rtol=0.0, atol=0.01 * np.abs(Tf).max())
    np.testing.assert_allclose(J_w[2], Tw[2], rtol=0.0, atol=0.01 * np.abs(Tw[2]).max())
    # a drift tilts the window's end by no more than it integrates to over the window (rad per rad/s)
    assert np.abs(J_w[0:2]).max() <= 12000 * T
    assert np.all(np.linalg.eigvalsh(noise_covariance(N_f, N_w, np.ones(3), np.ones(3))) > 0)


def test_noise_model_matches_monte_carlo():
    """The window noise's P_ψψ (:func:`error_model`) against 160 runs of white noise alone at the
    model's attitude: each ψ component's sample variance (zero mean known) inside its χ²(N)
    99.9 % band."""
    lat = -23.2 * DEG
    g, w = earth.gravity_ned(lat, 0.0), earth.earth_rate_ned(lat)
    C_nb = C_ned_from_body_euler(2 * DEG, -3 * DEG, 60 * DEG)
    n, N = 6000, 160
    sg, sa = 2e-6, 2e-4                               # rad/s, m/s² per sample: the noise dominates
    _, _, N_f, N_w = error_model(C_nb.T, n, T, g, w)
    P = noise_covariance(N_f, N_w, np.full(3, sa ** 2), np.full(3, sg ** 2))
    a0, f0 = static_increments(C_nb.T, n, T, g, w)
    rng = np.random.default_rng(2024)
    a = a0 + rng.standard_normal((N, n, 3)) * sg * T
    f = f0 + rng.standard_normal((N, n, 3)) * sa * T
    psi = psi_of(inertial_frame_alignment(a, f, T, g, w), C_nb[None])
    lo, hi = chi2.ppf([0.0005, 0.9995], N)
    for i in range(3):
        stat = float(np.sum(psi[:, i] ** 2) / P[i, i])
        assert lo <= stat <= hi, (i, stat, lo, hi)
