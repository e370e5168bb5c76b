"""Magnetometer aiding (assignment Part 1 c)."""

import h5py
import numpy as np
import pytest

from insalign.core import units
from insalign.core.rotations import C_from_rotvec
from insalign.engine.batch import run_batch
from insalign.engine.montecarlo import run_monte_carlo
from insalign.physics import error_model
from insalign.physics.measurements import Aiding
from insalign.scenario.plan import make_plan

from .conftest import make_scenario


def test_plan_takes_the_field_from_wmm_and_sigma_from_the_horizontal_intensity():
    plan = make_plan(make_scenario(magnetometer={"enabled": True}))
    N, E, D = plan.mag_field_ned_nT
    assert 15000 < N < 17000 and -7500 < E < -5500 and D < -14000      # vertical component points up here
    assert plan.mag_sigma_nT == pytest.approx(np.hypot(N, E) * 0.1 * units.DEG)
    assert 29 < plan.mag_sigma_nT < 31
    assert plan.mag_info["model"].startswith("WMM")


def test_linearised_residual_matches_the_nonlinear_one_with_the_velocity_model_sign():
    plan = make_plan(make_scenario(magnetometer={"enabled": True}))
    m = plan.mag_field_ned_nT
    H = Aiding.of(plan.aiding_spec).H
    F = error_model.system_matrix(plan.earth_rate_ned_rps, plan.gravity_ned, plan.C_body_from_ned.T)
    f_ned = -plan.gravity_ned
    for psi in (np.array([1e-4, 0, 0]), np.array([0, 0, 2e-4]), np.array([-3e-4, 2e-4, 5e-4])):
        D_p_from_t = C_from_rotvec(-psi)              # D_p^t = exp(−[ψ×])
        x = np.zeros(12)
        x[3:6] = psi
        # a vector v of the true NED frame as the INS resolves it, minus v: ≈ [v×] ψ
        nonlinear_m = D_p_from_t @ m - m
        linear_m = (H @ x)[3:6]
        assert np.linalg.norm(linear_m - nonlinear_m) <= 0.01 * np.linalg.norm(nonlinear_m)
        assert np.linalg.norm(nonlinear_m) > 0
        # the same construction for the specific force gives the velocity model's [f×] ψ
        nonlinear_f = D_p_from_t @ f_ned - f_ned
        assert np.linalg.norm((F @ x)[0:3] - nonlinear_f) <= 0.01 * np.linalg.norm(nonlinear_f) + 1e-15


def _heading_after_60_s(tmp_path, tag, magnetometer):
    s = make_scenario(magnetometer=magnetometer, duration_s=60.0,
                      monte_carlo={"runs": 16, "n_jobs": 1}, output={"record_every": 25})
    path = run_monte_carlo(s, tmp_path / f"{tag}.h5", progress=False).path
    with h5py.File(path) as f:
        out = {"sigma": f["stats/sigma_post_mean"][-1, 5], "err": f["runs/error_post"][:, -1, 5]}
        if magnetometer.get("enabled"):
            assert f["runs/innovation"].shape[-1] == 6
            nu = f["runs/innovation"][:, 1:, 3:6] / f["runs/innovation_sigma"][:, 1:, 3:6]
            out["nu_std"] = np.std(nu)
            assert f["site/mag_field_ned_nT"].shape == (3,) and f["site"].attrs["mag_model"]
    return out


def test_magnetometer_speeds_up_heading_and_the_field_inclination_limits_it(tmp_path):
    off = _heading_after_60_s(tmp_path, "off", {"enabled": False})
    on = _heading_after_60_s(tmp_path, "on", {"enabled": True})
    # the same horizontal intensity with no vertical component (a site on the magnetic equator)
    H = float(np.hypot(*make_plan(make_scenario(magnetometer={"enabled": True})).mag_field_ned_nT[:2]))
    flat = _heading_after_60_s(tmp_path, "flat", {"enabled": True, "field_ned_nT": [H, 0.0, 0.0]})
    assert on["sigma"] < off["sigma"] / 1.5
    # rotation about the field stays unobservable: with the field inclined 41° its ψ_D part is only
    # bounded by the bias/drift priors; a horizontal field leaves ψ_D to the sensor noise alone
    assert flat["sigma"] < off["sigma"] / 10
    assert flat["sigma"] < on["sigma"] / 5
    for r in (on, flat):
        assert abs(r["err"].mean()) < 3 * r["sigma"]             # MC mean error of ψ_D inside ±3σ
        assert np.mean(np.abs(r["err"]) < 3 * r["sigma"]) >= 0.95
        assert 0.7 < r["nu_std"] < 1.3                           # innovations ≈ N(0, 1)


def test_field_override_and_lkf_ekf_both_accept_the_magnetometer():
    for kind in ("lkf", "ekf"):
        s = make_scenario(magnetometer={"enabled": True, "field_ned_nT": [20000.0, 0.0, 10000.0]},
                          filter={"kind": kind}, duration_s=4.0)
        plan = make_plan(s)
        assert plan.mag_sigma_nT == pytest.approx(20000.0 * 0.1 * units.DEG)
        r = run_batch(plan, np.arange(2))
        assert np.isfinite(r.error_post).all() and r.innovation.shape[-1] == 6
