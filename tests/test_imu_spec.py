"""The IMU datasheet model: presets and keys, the Allan-variance theory, the Van Loan process
noise, the Gauss–Markov transition, and that the simulated sensor is the sensor of its spec.

Allan checks: the overlapping ADEV estimate σ̂ at τ obeys ``edf σ̂²/σ² ~ χ²(edf)`` with
Greenhall's equivalent degrees of freedom. Each test chooses the shortest recording whose
two-sided interval at a family-wise level of 1e-3 (Bonferroni over the checks of the test)
lies inside the acceptance band, asserts that it does, then asserts the estimate is inside.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from insalign.core import units
from insalign.io.imu_export import adev_interval, overlapping_adev, simulate_recording
from insalign.physics.error_model import Discretisation, sensor_block, system_matrix
from insalign.physics.imu_spec import (
    FLICKER_FLOOR,
    GM_PEAK_RATIO,
    GM_PEAK_TAU_RATIO,
    PRESETS,
    gm_allan_variance,
    gm_sigma_from_bias_instability,
    van_loan,
)
from insalign.scenario.config import ConfigError, scenario_from_dict
from insalign.scenario.plan import make_plan

FAMILY_ALPHA = 1e-3


def _plan(imu: dict, **sections):
    return make_plan(scenario_from_dict({"imu": imu, **sections}))


def _shortest(tau_s, dt_s, alpha, band, level, candidates):
    """Shortest sample count of ``candidates`` whose σ̂/σ interval lies inside [1 − band, 1 + band]."""
    for n in candidates:
        lo, hi = adev_interval(tau_s, dt_s, n, alpha, level)
        if lo >= 1.0 - band and hi <= 1.0 + band:
            return n, (lo, hi)
    raise AssertionError(f"no length up to {candidates[-1]} samples supports ±{band:.0%} at τ = {tau_s} s")


# --- keys, presets --------------------------------------------------------------------------

def test_a_preset_fills_the_keys_and_explicit_keys_override_it():
    s = scenario_from_dict({"imu": {"preset": "tactical", "gyro_bias_correlation_s": 42.0}})
    keys = PRESETS["tactical"].keys
    assert s.imu.gyro_arw_deg_rthr == (keys["gyro_arw_deg_rthr"],) * 3
    assert s.imu.gyro_bias_correlation_s == (42.0,) * 3
    # a per-sample noise key replaces the preset's density of that sensor only
    s = scenario_from_dict({"imu": {"preset": "tactical", "accel_noise_mg": 0.1}})
    assert s.imu.accel_vrw_mps_rthr is None and s.imu.gyro_arw_deg_rthr is not None
    # the dumped scenario reads back to the same scenario
    import yaml

    assert scenario_from_dict(yaml.safe_load(s.to_yaml())) == s


@pytest.mark.parametrize("imu, field", [
    ({"gyro_noise_dph": 0.01, "gyro_arw_deg_rthr": 0.1}, "gyro_noise_dph and gyro_arw_deg_rthr"),
    ({"gyro_bias_instability_dph": 0.1}, "gyro_bias_correlation_s"),
    ({"preset": "bogus"}, "imu.preset"),
])
def test_inconsistent_imu_keys_are_refused(imu, field):
    with pytest.raises(ConfigError, match=field):
        scenario_from_dict({"imu": imu})


def test_gauss_markov_filter_needs_correlation_times():
    with pytest.raises(ConfigError, match="gauss_markov needs"):
        scenario_from_dict({"filter": {"bias_model": "gauss_markov"}})


def test_densities_and_per_sample_sigmas_are_the_same_noise():
    """σ per sample = N/√T: a density given as N gives the per-sample σ of the original key."""
    T = 0.01
    plan_sigma = _plan({"gyro_noise_dph": 0.5, "accel_noise_mg": 0.2})
    N_g = 0.5 * units.DEG_PER_HOUR * math.sqrt(T) / (units.DEG / 60.0)      # deg/√h
    N_a = 0.2 * units.MILLI_G * math.sqrt(T) * 60.0                          # (m/s)/√h
    plan_density = _plan({"gyro_arw_deg_rthr": N_g, "accel_vrw_mps_rthr": N_a})
    np.testing.assert_allclose(plan_density.gyro_noise_rps, plan_sigma.gyro_noise_rps, rtol=1e-14)
    np.testing.assert_allclose(plan_density.accel_noise_mps2, plan_sigma.accel_noise_mps2, rtol=1e-14)


# --- theory ---------------------------------------------------------------------------------

def test_gauss_markov_allan_variance_has_its_known_limits_and_peak():
    sigma, tc = 2.0, 50.0
    # τ ≪ τ_c: a rate random walk of K² = 2σ²/τ_c; τ ≫ τ_c: white noise of N² = 2σ²τ_c
    for tau in (1e-4, 1e-2):
        np.testing.assert_allclose(gm_allan_variance(sigma, tc, tau), 2 * sigma**2 / tc * tau / 3, rtol=2e-4)
    np.testing.assert_allclose(gm_allan_variance(sigma, tc, 1e6), 2 * sigma**2 * tc / 1e6, rtol=1e-4)
    from scipy.optimize import minimize_scalar

    peak = minimize_scalar(lambda x: -gm_allan_variance(sigma, tc, x * tc), bounds=(0.5, 5.0), method="bounded",
                           options={"xatol": 1e-10})
    assert abs(peak.x - GM_PEAK_TAU_RATIO) < 1e-6                   # a flat maximum: x to √ε
    np.testing.assert_allclose(math.sqrt(-peak.fun) / sigma, GM_PEAK_RATIO, rtol=1e-12)
    # the convention: the bump's peak is the flicker floor 0.664 B of the coefficient B
    B = 3.0
    np.testing.assert_allclose(GM_PEAK_RATIO * gm_sigma_from_bias_instability(B), FLICKER_FLOOR * B, rtol=1e-12)


def test_van_loan_reproduces_the_closed_forms():
    T = 0.04
    # random walk: Q = q T; Gauss–Markov: Q = σ²(1 − e^{−2T/τ}); integrated white noise (V from
    # a random-walk bias): Q = q [[T³/3, T²/2], [T²/2, T]]
    Phi, Q = van_loan(np.zeros((1, 1)), np.array([[3.0]]), T)
    np.testing.assert_allclose(Q, [[3.0 * T]], rtol=1e-14)
    tau, sigma = 7.0, 0.3
    Phi, Q = van_loan(np.array([[-1 / tau]]), np.array([[2 * sigma**2 / tau]]), T)
    np.testing.assert_allclose(Phi, [[math.exp(-T / tau)]], rtol=1e-14)
    np.testing.assert_allclose(Q, [[sigma**2 * (1 - math.exp(-2 * T / tau))]], rtol=1e-12)
    F = np.array([[0.0, 1.0], [0.0, 0.0]])
    Phi, Q = van_loan(F, np.diag([0.0, 5.0]), T)
    np.testing.assert_allclose(Q, 5.0 * np.array([[T**3 / 3, T**2 / 2], [T**2 / 2, T]]), rtol=1e-12)
    np.testing.assert_allclose(Phi, expm(F * T), rtol=1e-14)


def test_gauss_markov_transition_is_the_zero_order_hold_of_its_F(rng):
    plan = _plan({"preset": "industrial-mems"}, filter={"bias_model": "gauss_markov"})
    rates = plan.bias_rate_rps
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, bias_rate_rps=rates)
    from insalign.core.rotations import C_from_rotvec

    C = C_from_rotvec(rng.standard_normal((3, 3)))
    Phi = disc.transition(C)
    for b in range(3):
        F = system_matrix(plan.earth_rate_ned_rps, plan.gravity_ned, C[b], bias_rate_rps=rates)
        np.testing.assert_allclose(Phi[b], expm(F * plan.step_dt_s), rtol=0, atol=1e-15)
    # and the factorisation Φ = Φ' diag(scale) the compiled predict uses
    scale, Gammas = disc.predict_factors()
    B = sensor_block(C[0])
    for j in range(6):
        np.testing.assert_allclose(Phi[0][:6, 6 + j], scale[6 + j] * (Gammas[j] @ B[:, j]), rtol=0, atol=1e-15)
        assert Phi[0][6 + j, 6 + j] == scale[6 + j]


def test_qd_from_the_default_imu_matches_the_documented_typed_qd():
    """The typed default Q_d (docs/scenario.md: 2σT per step) is the white-noise part of the
    Van Loan Q_d of the same sensor; the rest (f×ψ coupling, bias random walk) is below 1 %."""
    plan = _plan({}, filter={"qd": "from_imu"})
    got = np.sqrt(np.diag(plan.process_noise))
    # the figures of docs/scenario.md, two significant digits (rounding ≤ 0.5/56 < 1 %)
    np.testing.assert_allclose(got[:3], 9.8e-6, rtol=0.01)
    np.testing.assert_allclose(got[3:6], 5.6e-8 * units.DEG, rtol=0.01)
    T = plan.imu_dt_s
    np.testing.assert_allclose(got[:3], 2 * plan.accel_noise_mps2 * T, rtol=1e-2)
    np.testing.assert_allclose(got[3:6], 2 * plan.gyro_noise_rps * T, rtol=1e-6)
    assert np.all(got[6:] == 0)                                   # random constants, no random walk


# --- the simulated sensor is the sensor of its spec -------------------------------------------

def test_allan_deviation_at_one_second_is_the_white_noise_of_each_preset():
    """ARW/VRW: ADEV(1 s) within 5 % of the spec's curve (≈ N; white FM, α = 0) on every axis
    of every preset."""
    checks = len(PRESETS) * 6
    level = 1.0 - FAMILY_ALPHA / checks
    dt = 0.01
    n, (lo, hi) = _shortest(1.0, dt, 0, 0.05, level, [int(k * 6e4) for k in range(1, 40)])
    for name in PRESETS:
        plan = _plan({"preset": name})
        rec = simulate_recording(plan, n * dt)
        _, adev = overlapping_adev(rec.rate, dt, [1.0])
        theory = plan.sensor_spec.allan_deviation([1.0])[0]
        white = plan.sensor_spec.white
        assert np.all(np.abs(theory / white - 1) < 0.01), name          # τ = 1 s is the white-noise regime
        ratio = adev[0] / theory
        assert np.all((ratio > 1 - 0.05) & (ratio < 1 + 0.05)), (name, ratio, n, lo, hi)


def test_bias_instability_bump_follows_the_gauss_markov_curve():
    """A Gauss–Markov-dominated sensor: ADEV at the bump τ = 1.89 τ_c within 15 % of the theory
    (α = −1 at the flat top), every axis; τ_c short so that the statistics need few samples."""
    imu = {"gyro_arw_deg_rthr": 1e-3, "accel_vrw_mps_rthr": 1e-4,
           "gyro_bias_instability_dph": [2.0, 5.0, 10.0], "gyro_bias_correlation_s": [0.5, 1.0, 2.0],
           "accel_bias_instability_mg": [0.05, 0.1, 0.2], "accel_bias_correlation_s": [2.0, 1.0, 0.5],
           "gyro_drift_dph": 0, "accel_bias_mg": 0}
    plan = _plan(imu)
    sp = plan.sensor_spec
    dt = plan.imu_dt_s
    peaks = np.round(sp.gm_peak_tau_s() / dt) * dt
    level = 1.0 - FAMILY_ALPHA / 6
    n = max(_shortest(t, dt, -1, 0.15, level, [int(k * 2e4) for k in range(1, 60)])[0] for t in peaks)
    rec = simulate_recording(plan, n * dt)
    for c in range(6):
        _, adev = overlapping_adev(rec.rate[:, c:c + 1], dt, [peaks[c]])
        theory = sp.allan_deviation([peaks[c]])[0, c]
        gm_share = math.sqrt(gm_allan_variance(sp.gm_sigma[c], sp.gm_tau_s[c], peaks[c])) / theory
        assert gm_share > 0.95                           # the bump is the Gauss–Markov term
        assert abs(adev[0, 0] / theory - 1) < 0.15, (c, adev[0, 0] / theory)


def test_rate_random_walk_gives_its_half_slope():
    """RRW alone: ADEV = K √(τ/3) (α = −2) at τ = 0.1 s and 1 s within a 10 % band each, so the
    log-slope is 0.5 within the propagated ±0.09."""
    plan = _plan({"gyro_noise_dph": 0.0, "accel_noise_mg": 0.0, "gyro_rrw_dph_rthr": 50.0,
                  "accel_rrw_mps2_rthr": 0.01, "gyro_drift_dph": 0, "accel_bias_mg": 0})
    dt = plan.imu_dt_s
    taus = [0.1, 1.0]
    level = 1.0 - FAMILY_ALPHA / 12
    n = max(_shortest(t, dt, -2, 0.10, level, [int(k * 2e4) for k in range(1, 80)])[0] for t in taus)
    rec = simulate_recording(plan, n * dt)
    got_taus, adev = overlapping_adev(rec.rate, dt, taus)
    theory = plan.sensor_spec.allan_deviation(got_taus)
    assert np.all(np.abs(adev / theory - 1) < 0.10)
    slope = np.log(adev[1] / adev[0]) / np.log(got_taus[1] / got_taus[0])
    band = math.log(1.1 / 0.9) / math.log(10.0)
    assert np.all(np.abs(slope - 0.5) < band), slope


def test_scale_factor_adds_its_constant_at_rest_and_is_drawn_per_run():
    plan = _plan({"gyro_noise_dph": 0, "accel_noise_mg": 0, "gyro_drift_dph": 0, "accel_bias_mg": 0,
                  "accel_scale_factor_ppm": [100.0, -200.0, 300.0]})
    rec = simulate_recording(plan, 0.1)
    f = plan.C_body_from_ned @ -plan.gravity_ned
    np.testing.assert_allclose(rec.rate[:, 3:].mean(axis=0), f * (1 + np.array([1e-4, -2e-4, 3e-4])),
                               rtol=1e-12)
    drawn = _plan({"accel_scale_factor_sigma_ppm": 100.0})
    s = [simulate_recording(drawn, 0.02, run=r).scale_factor[3:] for r in range(400)]
    z = np.asarray(s) / 1e-4                                  # standard normals if drawn right
    from scipy.stats import chi2

    dof = z.size
    assert chi2.ppf(FAMILY_ALPHA / 2, dof) < (z**2).sum() < chi2.ppf(1 - FAMILY_ALPHA / 2, dof)
