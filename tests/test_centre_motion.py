"""The moving-base filter terms (issue 34): the centre's surge/sway/heave as oscillator states, Φ's
[f×] from the sensed specific force and the lever-arm velocity's ψ columns
(:mod:`insalign.physics.centre_motion`).

Each kernel against its plain twin (rounding), the oscillator against the sway's own kinematics,
and the filter's consistency at CI size on the shipped sway and rocking with lever arms up to
20 m, LKF and EKF: the hidden-state ANEES in its χ² band and the per-state count of runs outside
±3σ against its binomial bound, both family-wise at 1 % over everything the test judges.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.stats import binom, chi2

from insalign.core.seeds import run_streams
from insalign.core.states import CENTRE_GROUPS, V
from insalign.engine.batch import run_batch
from insalign.filter import kernels, plain
from insalign.physics.centre_motion import oscillator_step
from insalign.physics.error_model import Discretisation
from insalign.physics.measurements import Aiding
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan

from .conftest import ROOT

W = 5
SWAY = ROOT / "configs" / "assignment" / "sway-inertial.yaml"
ROCKING = ROOT / "configs" / "assignment" / "rocking-inertial.yaml"


def _both(name, *args):
    a1 = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
    a2 = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
    getattr(kernels, name)(*a1)
    getattr(plain, name)(*a2)
    return a1, a2


def _close(x, y, tol=1e-13):
    assert np.abs(x - y).max() <= tol * max(np.abs(y).max(), 1e-300)


def _px(rng, n):
    A = rng.standard_normal((W, n, n))
    P = A @ np.swapaxes(A, -1, -2)
    return np.ascontiguousarray(np.concatenate([np.moveaxis(P, 0, -1), rng.standard_normal((1, n, W))]))


def test_moving_base_kernels_equal_their_twins(rng):
    n = 18
    PX = _px(rng, n)
    idx = np.array([12, 14, 16])
    phi, q = oscillator_step(np.array([0.1, -0.7, 2.0]) / 0.04, 0.2, 0.04, np.array([0.3, 0.2, 0.05]))
    phi4, q3 = phi.reshape(-1, 4), np.stack([q[:, 0, 0], q[:, 0, 1], q[:, 1, 1]], -1)
    k, p = _both("step_pairs", PX, idx, phi4, q3, W)
    _close(k[0], p[0])
    assert np.abs(q3).min() > 0                                  # the noise is in the test
    K = rng.standard_normal((3, 3, W))
    k, p = _both("shear", PX, K, 1.0, W)
    _close(k[0], p[0])
    assert np.abs(k[0] - PX).max() > 0.1
    C = np.moveaxis(np.linalg.qr(rng.standard_normal((W, 3, 3)))[0], 0, -1).copy()
    fb, g = rng.standard_normal((3, W)) * 9.8, np.array([0.0, 0.0, 9.8])
    k, p = _both("dynamics_shear", C, fb, g, 0.04, np.empty((3, 3, W)), W)
    _close(k[4], p[4])
    samples = rng.standard_normal((W, 4, 3))
    k, p = _both("measurement_shear", C, samples, 2, 0, W, np.empty((3, 3, W)), W)
    _close(k[5], p[5])
    C1 = np.moveaxis(np.linalg.qr(rng.standard_normal((W, 3, 3)))[0], 0, -1).copy()
    w_ned, r = np.array([6e-5, 0.0, -4e-5]), np.array([12.0, -8.0, -20.0])
    zk, zp = _both("lever_earth_rate", np.zeros((3, W)), C, C1, w_ned, r, W)
    _close(zk[0], zp[0])
    ze, _ = _both("lever_earth_rate", np.zeros((3, W)), C, C.copy(), w_ned, r, W)
    assert np.abs(ze[0]).max() < 1e-18                           # at the coarse attitude: nothing to add
    # −[u×] ψ = ψ × u: the lever-arm velocity resolved with D_p = (I − [ψ×]) D_t
    u = np.einsum("rcw,wc->wr", C, samples[:, 2])
    psi = rng.standard_normal((W, 3))
    np.testing.assert_allclose(np.einsum("rcw,wc->wr", k[5], psi), np.cross(psi, u), rtol=1e-13, atol=1e-15)


def test_a_shear_and_its_inverse_restore_p_and_x(rng):
    """G = I + K with K only in the velocity rows' ψ columns: K² = 0, so G⁻¹ = I − K (the update
    on the sheared state is undone exactly)."""
    PX = _px(rng, 15)
    K = rng.standard_normal((3, 3, W))
    a = kernels.shear
    out = PX.copy()
    a(out, K, 1.0, W)
    a(out, K, -1.0, W)
    _close(out, PX, 1e-12)


def test_the_undamped_oscillator_steps_the_sways_own_centre_velocity():
    """With ``linear_damping_ratio: 0`` Φ's centre blocks carry each run's true [a ω cos, a ω sin]
    of the sway exactly from one step to the next (no process noise: the model is the
    kinematics), and H maps the in-phase states to the centre's NED velocity of :class:`BaseMotion`."""
    plan = make_plan(load_scenario(SWAY, {"duration_s": 10.0, "motion.sway.linear_damping_ratio": 0.0}))
    lay = plan.layout
    assert lay.centre_axes == (0, 1, 2) and lay.n == 18
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, lay,
                                **plan.centre_oscillators)
    Phi = disc.transition(plan.C_body_from_ned.T)
    a = plan.scenario.attitude
    euler = np.radians([a.roll_deg, a.pitch_deg, a.yaw_deg])
    motion = plan.base_motion.draw([np.random.default_rng(3), np.random.default_rng(4)], euler,
                                   plan.earth_rate_ned_rps, plan.gravity_ned)
    t = np.arange(6) * plan.step_dt_s
    x = motion.centre_states(t)                                   # (B, r, 3, 2)
    for k in range(3):
        sl = lay.slice(CENTRE_GROUPS[k])
        step = np.einsum("ij,brj->bri", Phi[sl, sl], x[:, :-1, k])
        np.testing.assert_allclose(step, x[:, 1:, k], atol=1e-14)
        assert np.all(Phi[:6, sl] == 0)                          # v_c enters z only
    H = Aiding.of(plan.aiding_spec).H
    vc_ned = motion._centre(t + motion.window_s)[0]
    state = np.zeros(x.shape[:2] + (lay.n,))
    for k in range(3):
        state[..., lay.slice(CENTRE_GROUPS[k])] = x[:, :, k]
    np.testing.assert_allclose(state @ H[0:3].T, vc_ned, atol=1e-14)


def test_the_damped_oscillators_step_is_van_loans_discretisation():
    """Φ and Q_d of ``d̈ + 2ζω ḋ + ω² d = w`` in ``[ḋ, ω d]`` (closed form, Q_d from stationarity)
    against Van Loan's ``expm([[−F, G q Gᵀ], [0, Fᵀ]] T)`` (an independent discretisation), and
    the stationary variance ½(a ω)² that fixes q = 4ζω σ² (P(0) is unchanged by the damping)."""
    w, z, T = np.array([2 * np.pi / 8, 2 * np.pi / 9, 2 * np.pi / 10]), 0.1, 0.04
    var = 0.5 * (np.array([1.0, 1.0, 0.5]) * w) ** 2
    phi, q = oscillator_step(w, z, T, var)
    for a in range(3):
        F = np.array([[-2 * z * w[a], -w[a]], [w[a], 0.0]])
        M = np.zeros((4, 4))
        M[:2, :2], M[:2, 2:], M[2:, 2:] = -F, np.diag([4 * z * w[a] * var[a], 0.0]), F.T
        E = expm(M * T)
        np.testing.assert_allclose(phi[a], E[2:, 2:].T, rtol=0, atol=1e-15)
        np.testing.assert_allclose(q[a], E[2:, 2:].T @ E[:2, 2:], rtol=0, atol=1e-12 * q[a, 0, 0])
        # the stationary covariance σ² I solves the continuous Lyapunov equation
        np.testing.assert_allclose(F * var[a] + var[a] * F.T + np.diag([4 * z * w[a] * var[a], 0.0]), 0, atol=1e-15)
    phi0, q0 = oscillator_step(w, 0.0, T, var)                    # undamped: the exact rotation, no noise
    assert np.all(q0 == 0) and np.all(phi0[:, 0, 0] == np.cos(w * T)) and np.all(phi0[:, 1, 0] == np.sin(w * T))


def test_the_random_centre_is_drawn_from_the_filters_own_model():
    """With the default damping the simulator's centre is the oscillator's Markov chain at the
    filter's steps: ``x_{k+1} − Φ x_k`` whitened by Q_d is white N(0, I) — its sum of squares in
    the χ²(dof) band (0.1 % two-sided), its lag-1 correlation within 4/√count, x_0 stationary —
    and between the steps the velocity the IMU senses is the line between them (the acceleration
    the chain's slope)."""
    plan = make_plan(load_scenario(SWAY, {"duration_s": 100.0}))
    assert plan.base_motion.linear_damping == 0.1 and plan.base_motion.centre_random
    B = 8
    streams = [run_streams(7, r) for r in range(B)]
    a = plan.scenario.attitude
    euler = np.radians([a.roll_deg, a.pitch_deg, a.yaw_deg])
    motion = plan.base_motion.draw([s["motion"] for s in streams], euler, plan.earth_rate_ned_rps, plan.gravity_ned,
                                   [s["centre_motion"] for s in streams])
    T = plan.step_dt_s
    x = motion.centre_states(np.arange(-int(motion.window_s / T), plan.n_steps + 1) * T)      # (B, r, 3, 2)
    o = plan.centre_oscillators
    phi, q = oscillator_step(o["centre_rate_rps"], o["centre_damping"], T, o["centre_variance"])
    e = []
    for k in range(3):
        r = x[:, 1:, k] - np.einsum("ij,brj->bri", phi[k], x[:, :-1, k])
        e.append(np.linalg.solve(np.linalg.cholesky(q[k]), r[..., None])[..., 0])
    e = np.stack(e, 2)                                            # (B, r − 1, 3, 2)
    dof = e.size
    lo, hi = chi2.ppf([0.0005, 0.9995], dof)
    assert lo <= np.sum(e ** 2) <= hi, (np.sum(e ** 2) / dof, lo / dof, hi / dof)
    rho = np.mean(e[:, 1:] * e[:, :-1])
    assert abs(rho) < 4 / np.sqrt(e[:, 1:].size), rho
    x0 = x[:, 0] / np.sqrt(o["centre_variance"])[:, None]
    lo0, hi0 = chi2.ppf([0.0005, 0.9995], x0.size)
    assert lo0 <= np.sum(x0 ** 2) <= hi0
    t = (np.arange(40) + 0.3) * T                         # inside steps: velocity linear, slope = acceleration
    v_lo, _ = motion._centre(t - 0.1 * T + motion.window_s)
    v_hi, _ = motion._centre(t + 0.1 * T + motion.window_s)
    _, acc = motion._centre(t + motion.window_s)
    np.testing.assert_allclose((v_hi - v_lo) / (0.2 * T), acc, rtol=1e-9, atol=1e-9)


def test_p0_correlates_the_velocity_error_with_the_centre_and_r_is_the_sensor_alone():
    """The INS starts at rest: ΔV(0) = −(C_level v_c + ω × r), so ΔV + C_level v_c carries only the
    lever arm's velocity variance (the centre's cancels); R holds σ_v² and the gyro noise of the
    lever-arm velocity (the centre is in the states), and ``centre_model: white_peak`` keeps the
    earlier peak-square R."""
    plan = make_plan(load_scenario(SWAY))
    H = Aiding.of(plan.aiding_spec).H[0:3]
    P = plan.P0
    S = H @ P @ H.T                                              # Cov of ΔV + C v_c
    lever = plan.base_motion.lever_arm_velocity_variance(plan.C_body_from_ned.T)
    np.testing.assert_allclose(np.diag(S), 1e-6 + lever, rtol=1e-9)
    # R: σ_v² and the gyro noise of ω̂ × r (white: each step its own samples), nothing of the centre
    np.testing.assert_allclose(Aiding.of(plan.aiding_spec).R, plan.velocity_sigma_mps ** 2 + plan.lever_noise_variance,
                               rtol=1e-15)
    noise = plan.lever_noise_variance
    assert np.all(noise > 0) and np.all(noise < 1e-2 * plan.velocity_sigma_mps ** 2)
    old = make_plan(load_scenario(SWAY, {"motion.centre_model": "white_peak"}))
    assert old.layout.n == 12 and not old.moving_base_model
    assert np.all(Aiding.of(old.aiding_spec).R > 0.09)          # (a ω)² of 0.5 m at 10 s, and more
    assert not make_plan(load_scenario(ROCKING)).layout.centre_axes     # the rocking centre does not move


#: (scenario, filter, lever arm m): the issue's lengths at their extremes, both filters, both bases
CASES = [(SWAY, "lkf", [12.0, -8.0, -20.0]), (SWAY, "ekf", [5.0, 0.0, -5.0]), (ROCKING, "lkf", [12.0, -8.0, -20.0])]
N_RUNS, DURATION_S, EARLY_S = 16, 180.0, 60.0


@pytest.fixture(scope="module")
def results():
    out = []
    for path, kind, lever in CASES:
        keys = {"motion.lever_arm_m": lever, "duration_s": DURATION_S, "filter.kind": kind,
                "monte_carlo.runs": N_RUNS}
        if kind == "ekf":
            keys["filter.velocity_reset"] = "estimate"
        plan = make_plan(load_scenario(path, keys))
        out.append((plan, run_batch(plan, range(N_RUNS))))
    return out


def test_moving_base_filters_are_consistent_early_and_late(results):
    """Hidden-state ANEES (every state after the measured velocity) at 60 s and at the end in its
    N-run χ² band, and per state and time the runs outside ±3σ within the binomial(N, 0.0027)
    bound — each family-wise at 1 % (Bonferroni over cases × times, and × states for the counts).
    Before (centre velocity as white noise at its peak square): 35.6 at 5 m and 366 at 20 m in the
    first minute, below the band at the end (docs/base-motion.md §4)."""
    times = 2
    n_tests = len(results) * times
    for plan, res in results:
        dof = plan.layout.n - V.stop
        early = int(np.argmin(np.abs(plan.time_s - EARLY_S)))
        lo, hi = chi2.ppf([0.005 / n_tests, 1 - 0.005 / n_tests], dof * N_RUNS) / N_RUNS
        hidden = slice(V.stop, plan.layout.n)
        k_max = binom.ppf(1 - 0.01 / (n_tests * dof), N_RUNS, chi2.sf(9.0, 1))
        for j in (early, -1):
            anees = res.nees_hidden_post[:, j].mean()
            assert lo <= anees <= hi, (plan.scenario.name, plan.kind, plan.time_s[j], anees, lo, hi)
            outside = (np.abs(res.error_post[:, j, hidden]) > 3 * res.sigma_post[:, j, hidden]).sum(axis=0)
            assert outside.max() <= k_max, (plan.scenario.name, plan.time_s[j], outside, k_max)
