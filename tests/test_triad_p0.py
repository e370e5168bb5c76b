"""P(0) from the TRIAD error model and truth drawn per run (consistent by construction)."""

import numpy as np
import pytest
from scipy.stats import chi2

from insalign.core import units
from insalign.core.seeds import run_streams
from insalign.core.states import BIAS, DRIFT, N_STATES, PSI, V
from insalign.engine.batch import run_batch
from insalign.engine.setup import initial_attitude
from insalign.physics.error_model import misalignment
from insalign.physics.imu import ImuSimulator, draw_truth
from insalign.physics.triad import error_jacobians
from insalign.scenario.plan import make_plan

from .conftest import make_scenario

DRAWN = {"accel_bias_mg": 0.0, "accel_bias_sigma_mg": 1.0, "gyro_drift_dph": 0.0, "gyro_drift_sigma_dph": 0.01}
# A grade where TRIAD's second-order error (|∇|²/g² ≈ 1e-8 rad) is far below the window-noise
# width of the unobservable subspace (σ_a/(g√N) ≈ 1.6e-6 rad): the linear P(0) is then exact.
FINE = {"accel_bias_mg": 0.0, "accel_bias_sigma_mg": 0.1, "gyro_drift_dph": 0.0, "gyro_drift_sigma_dph": 0.001}


def test_jacobians_match_the_closed_form():
    plan = make_plan(make_scenario())
    J_f, J_w = error_jacobians(plan.C_body_from_ned, plan.gravity_ned, plan.earth_rate_ned_rps)
    C_nb = plan.C_body_from_ned.T
    g, lat, W = plan.gravity_mps2, plan.latitude_rad, np.linalg.norm(plan.earth_rate_ned_rps)
    # closed form in NED: ψ = A_n ∇_n + B_n ε_n
    A_n = np.array([[0, 1 / g, 0], [-1 / g, 0, 0], [0, -np.tan(lat) / g, 0]])
    B_n = np.array([[0, 0, 0], [0, 0, 0], [0, 1 / (W * np.cos(lat)), 0]])
    assert J_f == pytest.approx(A_n @ C_nb, abs=1e-7 / g)
    assert J_w == pytest.approx(B_n @ C_nb, abs=1e-4 / W)


def test_triad_p0_matches_the_sample_covariance_of_simulated_triad_solutions():
    s = make_scenario(imu=DRAWN, filter={"p0": "triad"}, monte_carlo={"runs": 3000})
    plan = make_plan(s)
    runs = range(3000)
    streams = [run_streams(1, r) for r in runs]
    bias, drift = draw_truth(plan.imu_truth, [st["truth"] for st in streams])
    imu = ImuSimulator(plan.imu_site, [st["imu"] for st in streams], bias, drift)
    psi0 = misalignment(initial_attitude(plan, imu), plan.q_ned_from_body)
    x0 = np.concatenate([psi0, bias, drift], axis=1)            # states 3..11
    S = np.cov(x0.T)
    P = plan.P0[3:, 3:]
    # standard error of a sample covariance element: √((P_ii P_jj + P_ij²)/N)
    se = np.sqrt((np.outer(np.diag(P), np.diag(P)) + P**2) / len(x0))
    z = np.abs(S - P) / se
    assert z.max() < 4.5, np.unravel_index(z.argmax(), z.shape)
    # the cross-terms are really there (ψ_N with the bias, ψ_D with the drift)
    corr = P / np.sqrt(np.outer(np.diag(P), np.diag(P)))
    assert np.abs(corr[0:3, 3:]).max() > 0.5


def _mc(p0, runs=100, duration=60.0, imu=FINE):
    """Drawn truth matching the filter's prior; the measured velocity carries the white noise R
    assumes, so that every state, velocity included, can be tested for consistency."""
    if p0 == "triad":
        p0 = {"from": "triad", "velocity_mps": 1e-6, "accel_bias_mg": imu["accel_bias_sigma_mg"],
              "gyro_drift_dph": imu["gyro_drift_sigma_dph"]}
    s = make_scenario(imu=imu, ins={"velocity_noise_mps": 1e-4}, filter={"p0": p0, "velocity_sigma_mps": 1e-4},
                      duration_s=duration, monte_carlo={"runs": runs, "seed": 11}, output={"record_every": 25})
    plan = make_plan(s)
    return plan, run_batch(plan, np.arange(runs))


def test_drawn_truth_with_triad_p0_is_consistent():
    plan, r = _mc("triad")
    N = r.nees_post.shape[0]
    lo, hi = chi2.ppf([0.025, 0.975], N * N_STATES) / N
    anees = r.nees_post.mean(axis=0)[1:]                       # after the first second
    assert np.mean((anees > lo) & (anees < hi)) >= 0.90
    inside = np.abs(r.error_post[:, 1:]) <= 3 * r.sigma_post[:, 1:]
    # Bias and drift errors are nearly constant in time, so the samples of a state are ~100
    # independent ones (one per run): with p = 0.27 % outside, 2 of 100 happen 3 % of the time.
    # 98 % keeps the false-alarm rate at 0.3 % while a σ 20 % too small (p ≈ 1.2 %) still fails often.
    assert inside.mean(axis=(0, 1)).min() >= 0.98               # every state


def test_at_one_mg_the_second_order_triad_error_breaks_the_linear_p0():
    """The documented limit: with 1 mg / 0.01 °/h the ANEES drifts above its band."""
    _, r = _mc("triad", imu=DRAWN)
    N = r.nees_post.shape[0]
    hi = chi2.ppf(0.975, N * N_STATES) / N
    assert r.nees_post.mean(axis=0)[-1] > hi


def test_drawn_truth_with_a_diagonal_p0_of_the_same_sigma_is_optimistic():
    plan_t, _ = _mc("triad", runs=1)
    sig = plan_t.p0_sigma
    p0 = {"velocity_mps": sig[V].tolist(), "misalignment_deg": (sig[PSI] / units.DEG).tolist(),
          "accel_bias_mg": (sig[BIAS] / units.MILLI_G).tolist(),
          "gyro_drift_dph": (sig[DRIFT] / units.DEG_PER_HOUR).tolist()}
    plan, r = _mc(p0)
    assert np.allclose(plan.p0_sigma, sig)                      # same marginal σ, no correlations
    N = r.nees_post.shape[0]
    hi = chi2.ppf(0.975, N * N_STATES) / N
    anees = r.nees_post.mean(axis=0)[1:]
    assert np.mean(anees > hi) > 0.5                            # above the band: optimistic
    # and it is the misalignment that shows it: MC spread of ψ exceeds the filter's σ
    ratio = r.error_post[:, -1, 3:6].std(axis=0) / r.sigma_post[:, -1, 3:6].mean(axis=0)
    assert ratio.max() > 1.3
