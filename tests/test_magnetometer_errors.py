"""The magnetometer with its real errors (issue 34): hard iron, soft iron, the field model's
declination error, noise in nT; the filter's δD and hard-iron states; design and observability."""

import h5py
import numpy as np
import pytest
from scipy import stats

from insalign.core import units
from insalign.core.seeds import run_streams
from insalign.core.states import DECLINATION, HARD_IRON
from insalign.engine.batch import run_batch
from insalign.engine.covariance import riccati
from insalign.engine.design import run_design
from insalign.engine.design_space import make_space
from insalign.engine.montecarlo import run_monte_carlo
from insalign.engine.observability import analyse
from insalign.physics.geomag import declination_sigma_deg
from insalign.physics.measurements import Aiding, rotate_about_down
from insalign.scenario.plan import make_plan

from .conftest import make_scenario

REALISTIC = {"enabled": True, "model_errors": "realistic", "hard_iron_sigma_nT": 300.0,
             "soft_iron_sigma_ppm": 10_000.0}
#: truth drawn per run from the filter's own prior (configs/assignment/drawn-triad.yaml's IMU and P(0))
DRAWN = {"imu": {"accel_bias_mg": 0.0, "accel_bias_sigma_mg": 0.1, "gyro_drift_dph": 0.0,
                 "gyro_drift_sigma_dph": 0.001},
         "ins": {"velocity_noise_mps": 1e-4},
         "filter": {"velocity_sigma_mps": 1e-4,
                    "p0": {"from": "triad", "velocity_mps": 1e-6, "accel_bias_mg": 0.1, "gyro_drift_dph": 0.001}}}


def test_wmm_declination_error_model_at_the_default_site():
    # WMM2025: σ_D = sqrt(0.26² + (5417/H)²) deg; the default site's H = 17 177 nT → 0.409°
    plan = make_plan(make_scenario(magnetometer={"enabled": True, "model_errors": "realistic"}))
    H = float(np.hypot(*plan.mag_field_ned_nT[:2]))
    assert plan.mag_errors.declination_sigma_rad / units.DEG == pytest.approx(np.hypot(0.26, 5417.0 / H), rel=1e-12)
    assert 0.38 < plan.mag_errors.declination_sigma_rad / units.DEG < 0.44          # "about 0.4°" (issue 34)
    # towards the magnetic poles H falls and σ_D grows without bound (capped at 180°)
    assert declination_sigma_deg(2000.0) > declination_sigma_deg(H) > declination_sigma_deg(40_000.0) > 0.26
    # δD is a state, and so is the constant its rotation's second-order part leaves in body axes
    assert plan.layout.has(DECLINATION) and plan.layout.has(HARD_IRON)


def test_realistic_with_zero_errors_reproduces_the_assignment_model():
    base = make_scenario(magnetometer={"enabled": True}, duration_s=4.0)
    zero = make_scenario(magnetometer={"enabled": True, "model_errors": "realistic", "declination_sigma_deg": 0.0},
                         duration_s=4.0)
    pb, pz = make_plan(base), make_plan(zero)
    assert pb.layout.n == 12 and pb.mag_errors is None and pz.layout.n == 12
    a, b = run_batch(pb, np.arange(3)), run_batch(pz, np.arange(3))
    for k in ("error_post", "sigma_post", "innovation"):     # the same to rounding (the sample's sum differs)
        np.testing.assert_allclose(a.arrays[k], b.arrays[k], rtol=1e-9, atol=1e-15)
    # noise_nT is the same R as heading_sigma_deg = noise / H
    H = float(np.hypot(*pb.mag_field_ned_nT[:2]))
    pn = make_plan(make_scenario(magnetometer={"enabled": True, "noise_nT": pb.mag_sigma_nT}))
    assert pn.mag_sigma_nT == pytest.approx(H * 0.1 * units.DEG, rel=1e-12)


def test_the_samples_are_the_linear_model_plus_the_hard_iron_truth_exactly():
    # m̃_b − n = D_b^t (m + δD e_D × m) + b with b the recorded hard-iron truth: the filter's H is exact
    plan = make_plan(make_scenario(magnetometer={**REALISTIC, "hard_iron_nT": [50.0, -20.0, 10.0],
                                                 "noise_nT": 1e-3}))
    aid = Aiding.of(plan.aiding_spec)
    mag = aid.part("magnetometer")
    streams = [run_streams(7, r) for r in range(5)]
    aid.draw_constants(streams)
    x = mag.simulate([s["mag"] for s in streams], 1)[:, 0]                     # (B, 3), noise 1e-3 nT
    truth = aid.true_states()
    i_d, i_h = plan.layout.slice(DECLINATION).start, plan.layout.slice(HARD_IRON).start
    dD = truth[i_d]
    b = np.stack([truth[i_h + k] for k in range(3)], axis=1)
    m = plan.mag_field_ned_nT
    C_bn = plan.C_body_from_ned
    lin = (m + dD[:, None] * np.array([-m[1], m[0], 0.0])) @ C_bn.T + b
    np.testing.assert_allclose(x, lin, atol=0.01)                              # 10 σ of the noise
    # … and the H columns are these: ∂z/∂δD = e_D × m, ∂z/∂h = D_t^b (z = D_p^b m̃ − m at ψ = 0)
    H = aid.H[3:6]
    z = x @ C_bn - m
    x_state = np.zeros((5, plan.layout.n))
    x_state[:, i_d], x_state[:, i_h:i_h + 3] = dD, b
    np.testing.assert_allclose(z, x_state @ H.T, atol=0.01)
    # the draws differ run to run and the rotation is a rotation
    assert np.std(dD) > 0 and np.allclose(np.linalg.norm(rotate_about_down(m, dD), axis=-1), np.linalg.norm(m))


def _bands(n_runs: int, n_states: int, alpha: float = 0.01):
    """Family-wise α over the ANEES and the n_states per-state counts (Bonferroni): the two-sided
    χ² band of the ANEES and the largest count k of runs outside ±3σ a consistent filter reaches."""
    a = alpha / (n_states + 1)
    lo, hi = stats.chi2.ppf([a / 2, 1 - a / 2], n_runs * n_states) / n_runs
    k = int(stats.binom.ppf(1 - a, n_runs, 2 * stats.norm.sf(3.0)))
    return lo, hi, k


@pytest.mark.parametrize("kind", ["lkf", "ekf"])
def test_monte_carlo_with_hard_soft_iron_and_declination_drawn_is_consistent(tmp_path, kind):
    runs = 40
    s = make_scenario(magnetometer=REALISTIC, duration_s=300.0, monte_carlo={"runs": runs, "n_jobs": 1},
                      output={"record_every": 125}, **{**DRAWN, "filter": {**DRAWN["filter"], "kind": kind}})
    path = run_monte_carlo(s, tmp_path / f"{kind}.h5", progress=False).path
    with h5py.File(path) as f:
        e, sig = f["runs/error_post"][:, -1], f["runs/sigma_post"][:, -1]
        nees = f["runs/nees_hidden_post"][:, -1]
        dD = f["runs/truth"][:, -1, make_plan(s).layout.slice(DECLINATION).start]
    n_hidden = e.shape[-1] - 3                     # the velocity is measured directly (its σ is pessimistic)
    lo, hi, k = _bands(runs, n_hidden)
    assert lo <= nees.mean() <= hi, (nees.mean(), lo, hi)
    outside = (np.abs(e / sig) > 3.0).sum(axis=0)[3:]
    assert outside.max() <= k, (outside, k)
    # the errors are drawn, not zero: δD is a random constant the filter barely sees on a still base
    assert np.std(dD) > 0.2 * units.DEG


def _design(imu: str):
    base = make_scenario(magnetometer={"enabled": True, "model_errors": "realistic"}, duration_s=900.0)
    space = make_space(base, targets=["heading_deg=0.2"], imus=[f"preset:{imu}"],
                       procedures=["magnetometer", "static"], max_time_s=900.0)
    cases = {c.procedure: c for c in run_design(base, space, n_jobs=1).cases}
    sd = make_plan(base).mag_errors.declination_sigma_rad / units.DEG
    return cases["magnetometer"], cases["static"], sd


def test_design_heading_never_below_the_declination_sigma_without_gyrocompassing():
    mag, static, sd = _design("tactical")
    gc = static.sigma_end["heading_deg"]
    assert gc > 5 * sd                                 # a tactical IMU cannot gyrocompass below σ_D
    floor = (sd ** -2 + gc ** -2) ** -0.5              # σ_D combined with all the gyrocompass can add
    assert np.min(mag.heading_plot) / units.DEG >= 0.999 * floor >= 0.98 * sd
    assert not mag.met


def test_design_heading_tends_to_gyrocompassing_for_a_navigation_imu():
    mag, static, sd = _design("navigation")
    end, gc = mag.sigma_end["heading_deg"], static.sigma_end["heading_deg"]
    assert gc < sd / 5                                 # the Earth rate observes the declination
    assert gc * 0.9 <= end <= gc * 1.0001


def test_observability_reports_hard_iron_unobservable_on_a_still_base():
    rep = analyse(make_scenario(magnetometer=REALISTIC, duration_s=60.0))
    case = rep.cases[-1]                                # velocity + magnetometer, one attitude
    rows = {r.name: r for r in case.states}
    assert all(not rows[n].observable for n in HARD_IRON.names)
    assert any("hard iron" in n and "unobservable" in n for n in rep.notes)
    assert case.layout.has(DECLINATION)


def test_reference_engine_and_covariance_mode_agree_with_the_compiled_monte_carlo():
    # the new columns of H reach both backends and the Riccati recursion alike
    s = make_scenario(magnetometer=REALISTIC, duration_s=2.0, filter={"kind": "ekf"})
    plan = make_plan(s)
    a, b = run_batch(plan, np.arange(3)), run_batch(plan, np.arange(3), engine="reference")
    for k in ("error_post", "sigma_post", "innovation"):
        np.testing.assert_allclose(a.arrays[k], b.arrays[k], rtol=1e-7, atol=1e-12)
    lin = make_scenario(magnetometer=REALISTIC, duration_s=2.0)     # LKF: P does not depend on the data
    sig = riccati(make_plan(lin)).sigma_post[-1]
    mc = run_batch(make_plan(lin), np.arange(2)).arrays["sigma_post"][:, -1]
    # the Monte Carlo's P(0) is each run's own TRIAD map; the recursion's the true attitude's
    np.testing.assert_allclose(mc, np.broadcast_to(sig, mc.shape), rtol=0.05)
