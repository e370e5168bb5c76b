"""Consistency statistics: NEES/ANEES, χ² bands, 3σ containment, verdicts, block-wise reading."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest

from insalign.analysis import consistency as cs
from insalign.analysis import results as rs
from insalign.analysis import summary as sm
from insalign.core.states import N_STATES
from insalign.physics.triad import steady_state_misalignment


def test_nees_and_anees_hand_computed():
    # run 0: e = (1, 2), σ = (1, 2) → 1 + 1 = 2;  run 1: e = (3, 0), σ = (1, 1) → 9
    err = np.array([[1.0, 2.0], [3.0, 0.0]])
    sig = np.array([[1.0, 2.0], [1.0, 1.0]])
    np.testing.assert_allclose(cs.nees_diag(err, sig), [2.0, 9.0])
    assert cs.anees_diag(err, sig) == pytest.approx(5.5)
    # with a time axis (N, K, n): ANEES per record
    err3 = np.stack([err, 2 * err], axis=1)          # record 1 has errors doubled → NEES × 4
    sig3 = np.stack([sig, sig], axis=1)
    np.testing.assert_allclose(cs.anees_diag(err3, sig3), [5.5, 22.0])


@pytest.mark.parametrize(("n_runs", "n_states", "lo", "hi"), [
    (50, 2, 1.48, 2.59),        # Bar-Shalom, Li & Kirubarajan §5.4 example
    (100, 12, 11.06, 12.98),
    (50, 12, 10.68, 13.40),
])
def test_chi2_band_published_values(n_runs, n_states, lo, hi):
    b_lo, b_hi = cs.chi2_band(n_states, n_runs)
    assert b_lo == pytest.approx(lo, abs=0.006)
    assert b_hi == pytest.approx(hi, abs=0.006)


def test_gaussian_fractions():
    assert [round(100 * cs.gaussian_fraction(k), 2) for k in (1, 2, 3)] == [68.27, 95.45, 99.73]


def _synthetic(scale: float, n_runs=400, n_rec=200, n=3, seed=7):
    rng = np.random.default_rng(seed)
    sigma = np.broadcast_to(np.array([1e-3, 2.0, 5e-6]), (n_runs, n_rec, n))      # mixed magnitudes
    err = scale * sigma * rng.standard_normal((n_runs, n_rec, n))
    return err, np.array(sigma)


def test_containment_of_gaussian_errors_with_the_filter_sigma():
    err, sig = _synthetic(1.0)
    frac = cs.containment_fraction(err, sig)
    # 80 000 samples per state: binomial sd 0.018 %; allow 5 sd
    np.testing.assert_allclose(frac, 0.9973, atol=0.0009)
    res = cs.assess_arrays(err, sig)
    assert res["verdict"] == ["consistent"] * 3
    lo, hi = cs.rms_ratio_band(400)
    assert np.all((res["rms_ratio"] > lo) & (res["rms_ratio"] < hi))


def test_errors_twice_the_filter_sigma_are_optimistic():
    err, sig = _synthetic(2.0)
    res = cs.assess_arrays(err, sig)
    np.testing.assert_allclose(res["inside_fraction"], math.erf(1.5 / math.sqrt(2)), atol=0.005)  # 86.6 %
    assert res["verdict"] == ["optimistic"] * 3


def test_errors_half_the_filter_sigma_are_pessimistic():
    err, sig = _synthetic(0.5)
    res = cs.assess_arrays(err, sig)
    assert np.all(res["inside_fraction"] > 0.9999)
    assert res["verdict"] == ["pessimistic"] * 3


def test_containment_alone_flags_heavy_tails():
    # right RMS at the final record but 5 % of samples far outside 3σ → optimistic by containment
    err, sig = _synthetic(1.0, n_runs=100)
    err[:, 1:11] = 10 * sig[:, 1:11]           # 10 of 199 counted records are outliers
    res = cs.assess_arrays(err, sig)
    assert np.all(res["inside_fraction"] < cs.containment_threshold(100))
    assert res["verdict"] == ["optimistic"] * 3


def test_verdict_rule_thresholds():
    lo, hi = cs.rms_ratio_band(50)
    assert lo < 1 < hi
    c_ok = cs.gaussian_fraction(3)
    assert cs.verdicts([1.0, hi * 1.01, lo * 0.99, 1.0, float("nan")],
                       [c_ok, c_ok, c_ok, cs.containment_threshold(50) - 1e-6, c_ok], 50) == [
        "consistent", "optimistic", "pessimistic", "optimistic", "undetermined"]


def test_steady_state_misalignment_level_north():
    g, lat = 9.8, math.radians(-23.2)
    omega = 7.292115e-5
    site = {"gravity_mps2": np.float64(g), "latitude_rad": np.float64(lat),
            "C_body_from_ned": np.eye(3), "accel_bias_body_mps2": np.array([1e-3, -2e-3, 5e-3]),
            "gyro_drift_body_rps": np.array([0.0, 1e-8, 0.0]),
            "earth_rate_ned_rps": omega * np.array([math.cos(lat), 0.0, -math.sin(lat)])}
    psi = rs.site_steady_state(site)
    np.testing.assert_allclose(psi, [-2e-3 / g, -1e-3 / g,
                                     1e-8 / (omega * math.cos(lat)) - math.tan(lat) * (-2e-3) / g])
    # yaw 90° (body x = east): ∇_b = (1, 0, 0) mg is an east bias → ψ_N = ∇_E/g > 0
    C_body_from_ned = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    site.update(C_body_from_ned=C_body_from_ned, accel_bias_body_mps2=np.array([1e-3, 0.0, 0.0]),
                gyro_drift_body_rps=np.zeros(3))
    np.testing.assert_allclose(rs.site_steady_state(site)[:2], [1e-3 / g, 0.0], atol=1e-15)
    # explicit (e.g. mean drawn) bias and drift override the scenario's site values
    np.testing.assert_allclose(rs.site_steady_state(site, np.array([0.0, 2e-3, 0.0]), np.zeros(3))[:2],
                               [0.0, 2e-3 / g], atol=1e-15)
    # the formula itself takes plain SI values (physics layer); the site reader only picks them
    np.testing.assert_array_equal(
        steady_state_misalignment(C_body_from_ned, np.array([1e-3, 0.0, 0.0]), np.zeros(3), g, lat,
                                  site["earth_rate_ned_rps"]),
        rs.site_steady_state(site))


def test_display_units():
    assert cs.display_unit("misalignment", math.radians(2.0))[0] == "deg"
    assert cs.display_unit("misalignment", math.radians(0.1))[0] == "arcmin"
    assert cs.display_unit("accel_bias", 9.80665e-3)[0] == "mg"
    label, k = cs.display_unit("accel_bias", 9.80665e-6 * 50)
    assert label == "µg" and 50 * 9.80665e-6 * k == pytest.approx(50)
    assert cs.display_unit("gyro_drift", 1e-9)[0] == "deg/h"


def _fake_results(path, N=7, K=50, done=None, seed=3, full_nees=False):
    """A minimal file with the run datasets the statistics read (no format attribute needed)."""
    rng = np.random.default_rng(seed)
    data = {n: rng.standard_normal((N, K, N_STATES)) for n in ("error_prior", "error_post", "truth")}
    data.update({n: 0.5 + rng.random((N, K, N_STATES)) for n in ("sigma_prior", "sigma_post")})
    if full_nees:
        data["nees_post"] = N_STATES * rng.random((N, K))
    done = np.ones(N, bool) if done is None else np.asarray(done)
    with h5py.File(path, "w") as f:
        f["time_s"] = np.arange(K) * 0.2
        for n, a in data.items():
            f.create_dataset(f"runs/{n}", data=a, chunks=(min(N, 16), min(K, 1024), *a.shape[2:]))
        f["runs/done"] = done
    return data, done


def test_blockwise_scan_matches_in_memory_and_skips_unfinished_runs(tmp_path):
    done = np.array([1, 0, 1, 1, 0, 1, 1], bool)
    data, done = _fake_results(tmp_path / "x.h5", done=done)
    e, s = data["error_post"][done], data["sigma_post"][done]
    with h5py.File(tmp_path / "x.h5", "r") as f:
        # a budget of ~3 records per block: many blocks, including ragged ones
        c = rs.scan_consistency(f, budget=3 * 7 * N_STATES * 8 * 2)
        m = rs.read_moments(f, budget=7 * 7 * N_STATES * 8)
    assert c.n_runs == 5
    np.testing.assert_allclose(c.nees_states, ((e / s) ** 2).mean(axis=0))
    np.testing.assert_allclose(c.anees, cs.anees_diag(e, s))
    np.testing.assert_allclose(c.anees_group(slice(3, 6)), cs.anees_diag(e[..., 3:6], s[..., 3:6]))
    np.testing.assert_array_equal(c.inside_counts, (np.abs(e[:, 1:]) <= 3 * s[:, 1:]).sum(axis=(0, 1)))
    assert c.n_samples == 5 * 49
    np.testing.assert_array_equal(c.final_err, e[:, -1])
    assert c.anees_full is None
    mean, std = cs.across_run_moments(data["truth"][done])
    np.testing.assert_allclose(m["truth_mean"], mean)
    np.testing.assert_allclose(m["truth_std"], std)
    np.testing.assert_allclose(m["sigma_prior_mean"], data["sigma_prior"][done].mean(axis=0))


def test_full_covariance_nees_is_used_when_stored(tmp_path):
    done = np.array([0, 1, 1, 1, 1, 0, 1], bool)
    data, done = _fake_results(tmp_path / "x.h5", done=done, full_nees=True)
    with h5py.File(tmp_path / "x.h5", "r") as f:
        c = rs.scan_consistency(f, budget=4 * 7 * N_STATES * 8 * 2)
    np.testing.assert_allclose(c.anees_full, data["nees_post"][done].mean(axis=0))
    np.testing.assert_allclose(c.anees, cs.anees_diag(data["error_post"][done], data["sigma_post"][done]))


def test_no_finished_runs_is_a_results_error(tmp_path):
    from insalign.io.store import ResultsError

    _fake_results(tmp_path / "x.h5", done=np.zeros(7, bool))
    with h5py.File(tmp_path / "x.h5", "r") as f, pytest.raises(ResultsError, match="no finished runs"):
        rs.scan_consistency(f)


def test_time_blocks_cover_every_record_once():
    for K, N, budget in ((1, 3, 10), (3001, 50, 64 * 2**20), (3001, 1000, 2**20), (10, 1, 1)):
        blocks = rs._time_blocks(K, N, 2, budget)
        assert blocks[0][0] == 0 and blocks[-1][1] == K
        assert all(a[1] == b[0] for a, b in zip(blocks, blocks[1:], strict=False))


def test_velocity_is_shown_without_an_axis_multiplier():
    assert cs.display_unit("velocity", 4e-5) == ("µm/s", 1e6)
    assert cs.display_unit("velocity", 3e-3) == ("mm/s", 1e3)
    assert cs.display_unit("velocity", 2.0)[0] == "m/s"


def _random_spd(rng, n):
    A = rng.standard_normal((n, n))
    return A @ A.T + n * np.eye(n)


def test_null_space_limits_are_the_prior_conditioned_on_every_observable_functional(rng):
    """σ∞ and e∞ equal a Kalman update that observes every functional aᵀx with aᵀN = 0 exactly
    (H spans the annihilator of the null basis N, R = 0)."""
    n, k = 7, 2
    P0 = _random_spd(rng, n)
    N = rng.standard_normal((n, k))
    u, _, _ = np.linalg.svd(N, full_matrices=True)
    H = u[:, k:].T                                   # rows ⟂ N: the observable functionals
    e0 = rng.standard_normal(n)
    K = P0 @ H.T @ np.linalg.inv(H @ P0 @ H.T)
    P_post = (np.eye(n) - K @ H) @ P0
    e_post = (np.eye(n) - K @ H) @ e0
    floor, e_inf = sm.null_space_limits(N, P0, e0)
    np.testing.assert_allclose(floor, np.sqrt(np.diag(P_post)), rtol=1e-9)
    np.testing.assert_allclose(e_inf, e_post, rtol=1e-9, atol=1e-12)
    # what is left lies on the null space: no observable functional of it is non-zero
    np.testing.assert_allclose(H @ e_inf, 0.0, atol=1e-10)
    # the basis of the null space, not its scaling or order, sets the limits
    f2, e2 = sm.null_space_limits(N @ np.array([[2.0, 1.0], [0.0, -3.0]]), P0, e0)
    np.testing.assert_allclose(f2, floor, rtol=1e-9)
    np.testing.assert_allclose(e2, e_inf, rtol=1e-9, atol=1e-12)


def test_null_space_limits_of_an_observable_state_are_exactly_zero():
    P0 = np.diag([4.0, 1.0, 9.0])
    floor, e_inf = sm.null_space_limits(np.array([[0.0], [1.0], [0.0]]), P0, np.array([1.0, -2.0, 3.0]))
    np.testing.assert_array_equal(floor, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(e_inf, [0.0, -2.0, 0.0])
    floor, e_inf = sm.null_space_limits(np.zeros((3, 0)), P0, np.ones(3))
    assert not floor.any() and not e_inf.any()


def test_functional_nees_does_not_depend_on_the_basis_of_the_functionals(rng):
    N_runs, n, m = 5, 6, 3
    P = np.stack([_random_spd(rng, n) for _ in range(N_runs)])
    e = rng.standard_normal((N_runs, n))
    A = rng.standard_normal((m, n))
    T = rng.standard_normal((m, m)) + 3 * np.eye(m)
    np.testing.assert_allclose(cs.functional_nees(e, P, T @ A), cs.functional_nees(e, P, A), rtol=1e-9)
    # the identity functionals give the full NEES eᵀ P⁻¹ e
    full = np.einsum("ri,ri->r", e, np.linalg.solve(P, e[..., None])[..., 0])
    np.testing.assert_allclose(cs.functional_nees(e, P, np.eye(n)), full, rtol=1e-10)


def test_band_of_one_draw_contains_the_band_of_n_draws():
    for n in (1, 3, 6, 9, 12):
        lo1, hi1 = cs.chi2_band(n, 1)
        for N in (2, 6, 50, 1000):
            lo, hi = cs.chi2_band(n, N)
            assert lo1 < lo < n < hi < hi1


def test_fixed_truth_needs_the_band_of_one_draw():
    """Runs that share one draw of the truth: e_r = m + d_r, m ~ N(0, C) common to the N runs,
    d_r ~ N(0, D) per run, filter P = C + D. Over many such experiments the ANEES falls inside
    the band of one draw in ≥ 95 % of them (binomial tolerance), and far less often inside the
    χ²(N n) band the independent-runs hypothesis gives."""
    rng = np.random.default_rng(2019)
    n, N, trials = 6, 20, 2000
    C = np.diag([4.0, 2.0, 1.0, 3.0, 0.5, 2.0])          # the part the truth sets
    D = 0.05 * np.eye(n)                                  # the run-to-run noise
    P = np.broadcast_to(C + D, (N, n, n))
    lo1, hi1 = cs.chi2_band(n, 1)
    loN, hiN = cs.chi2_band(n, N)
    inside_one = inside_n = 0
    for _ in range(trials):
        m = rng.standard_normal(n) * np.sqrt(np.diag(C))
        e = m + rng.standard_normal((N, n)) * np.sqrt(np.diag(D))
        a = cs.functional_nees(e, P, np.eye(n)).mean()
        inside_one += lo1 <= a <= hi1
        inside_n += loN <= a <= hiN
    p = 0.95
    assert inside_one / trials >= p - 3 * math.sqrt(p * (1 - p) / trials)
    assert inside_n / trials < 0.5
    assert cs.band_verdict(hi1 * 1.01, (lo1, hi1)) == "optimistic"
    assert cs.band_verdict(lo1 * 0.99, (lo1, hi1)) == "pessimistic"
    assert cs.band_verdict(float(n), (lo1, hi1)) == "consistent"


def test_honest_groups_are_every_group_but_velocity():
    from insalign.core.states import LAYOUT, SECOND_ORDER, VELOCITY, layout_for

    assert VELOCITY not in cs.honest_groups(LAYOUT)
    assert [g.name for g in cs.honest_groups(LAYOUT)] == ["misalignment", "accel_bias", "gyro_drift"]
    wide = layout_for(second_order=True)
    assert cs.honest_groups(wide)[-1] is SECOND_ORDER
    idx = cs.group_indices(wide, cs.honest_groups(wide))
    assert list(idx) == list(range(3, wide.n))


def test_file_layout_and_truth_come_from_the_file(tmp_path):
    from insalign.core.states import layout_for

    wide = layout_for(second_order=True)
    with h5py.File(tmp_path / "x.h5", "w") as f:
        f.attrs["state_names"] = np.array(wide.names, dtype="S")
        f.attrs["config_yaml"] = "imu: {accel_bias_sigma_mg: 0.1}\n"
        assert rs.file_layout(f) == wide
        assert rs.truth_of(f) == ("drawn", "config_yaml imu.*_sigma keys")
        f.attrs["truth_mode"] = "fixed"
        assert rs.truth_of(f)[0] == "fixed"
        f.attrs["state_names"] = np.array(["a", "b", "c"], dtype="S")
        from insalign.io.store import ResultsError

        with pytest.raises(ResultsError, match="not a sequence of known state groups"):
            rs.file_layout(f)
