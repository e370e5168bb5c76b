"""``align design``: the compiled recursion is the covariance mode's, each time to target is the
one read off ``align covariance`` of the same scenario (to one step), the "never" floors are the
closed-form one-attitude limits, and the search covers, ranks and reports its space."""

from __future__ import annotations

import json
import math
import os
import subprocess

import h5py
import numpy as np
import pytest
import yaml

from insalign.cli import main
from insalign.core import units
from insalign.core.states import BIAS, DRIFT, PSI
from insalign.engine.covariance import riccati, sigma_history
from insalign.engine.design import met_from, run_design
from insalign.engine.design_space import case_overrides, case_scenario, make_space, parse_target
from insalign.scenario.config import ConfigError, load_scenario, scenario_from_dict
from insalign.scenario.plan import make_plan

from .bad_inputs import align_command
from .conftest import ROOT

DEFAULT = ROOT / "configs" / "default.yaml"
TWO_POSITION = {"kind": "positions", "slew_rate_dps": 10.0,
                "positions": [{"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0, "dwell_s": 8.0},
                              {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 150.0, "dwell_s": 8.0}]}


@pytest.mark.parametrize("overrides", [
    {"duration_s": 20.0},                                                       # velocity only, diagonal Q_d
    {"duration_s": 20.0, "magnetometer.enabled": True},                         # m = 6
    {"duration_s": 20.0, "imu": {"preset": "navigation"}, "filter.qd": "from_imu",
     "filter.p0.from": "triad", "filter.p0.biases": "from_imu"},                # full Q_d, joint P(0)
    {"duration_s": 20.0, "imu": {"preset": "tactical"}, "filter.qd": "from_imu", "filter.bias_model": "gauss_markov",
     "filter.p0.from": "triad", "filter.p0.biases": "from_imu"},                # Gauss–Markov decay in Φ
    {"duration_s": None, "attitude": None, "motion": TWO_POSITION, "filter.second_order": True},   # turning, n = 15
], ids=["velocity", "magnetometer", "full-qd", "gauss-markov", "two-position"])
def test_compiled_recursion_is_the_covariance_modes(overrides):
    plan = make_plan(scenario_from_dict(yaml.safe_load(DEFAULT.read_text()), overrides))
    h = riccati(plan, record_every=1)
    t, sig, P = sigma_history(plan, PSI)
    _, sig_ref, P_ref = sigma_history(plan, PSI, backend="reference")
    assert sig.shape == h.sigma_post[:, PSI].shape and np.allclose(t, h.time_s)
    # the plain twin is the covariance mode's own arithmetic; the kernel differs by the order of its sums
    np.testing.assert_array_equal(sig_ref, h.sigma_post[:, PSI])
    np.testing.assert_allclose(sig, h.sigma_post[:, PSI], rtol=1e-9)
    np.testing.assert_allclose(P, h.P_post_final, rtol=1e-7, atol=1e-12 * np.abs(h.P_post_final).max())
    np.testing.assert_array_equal(P_ref, h.P_post_final)


def test_met_from_is_the_step_from_which_the_target_holds_to_the_end():
    dt = 0.04
    sigma = np.array([5.0, 3.0, 1.0, 0.5, 1.5, 0.8, 0.6, 0.4])   # dips below 1 at step 3, back above at 4
    k, t = met_from(sigma, 1.0, dt)
    assert k == 5 and (k - 1) * dt < t <= k * dt
    assert t == pytest.approx((4 + (1.5 - 1.0) / (1.5 - 0.8)) * dt)
    assert met_from(sigma, 0.3, dt) is None                          # the last step is above
    assert met_from(sigma, 10.0, dt) == (0, 0.0)                     # met by P(0) already


def _crossing(sigma: np.ndarray, target: float) -> int | None:
    """Read off an ``align covariance`` history: the first record from which σ ≤ target to the end."""
    k = None
    for i in range(len(sigma) - 1, -1, -1):
        if sigma[i] > target:
            break
        k = i
    return k


def test_time_to_target_equals_align_covariance_of_the_same_scenario(tmp_path, capsys):
    argv = align_command() + ["design", "--scenario", str(DEFAULT), "--target", "heading_deg=0.1", "--target",
                              "tilt_arcmin=1", "--imu", "preset:navigation,preset:tactical", "--latitude-deg", "45",
                              "--procedure", "static,two-position", "--max-time-s", "120", "--switch-s", "30",
                              "--json", "-q"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    cases = out["cases"]
    assert len(cases) == 4 and [c["rank"] for c in cases] == [1, 2, 3, 4]
    met = [c for c in cases if c["met"]]
    assert met and len(met) < len(cases)                             # both kinds of answer are checked
    for c in cases:
        f = tmp_path / f"{c['imu']}-{c['procedure']}.h5"
        sets = [a for k, v in c["overrides"].items()
                for a in ("--set", f"{k}={yaml.safe_dump(v, default_flow_style=True, width=10_000).strip()}")]
        assert main(["covariance", str(DEFAULT), *sets, "-o", str(f)]) == 0        # `align covariance`, in-process
        with h5py.File(f, "r") as h:
            t, post = h["time_s"][:], h["stats/sigma_post_mean"][:, PSI]
        heading, tilt = post[:, 2], np.sqrt((post[:, 0] ** 2 + post[:, 1] ** 2) / 2)
        steps = [_crossing(heading, 0.1 * units.DEG), _crossing(tilt, units.ARCMIN)]
        for name, k in zip(("heading_deg", "tilt_arcmin"), steps, strict=True):
            got = c["per_target"][name]
            assert (got is None) == (k is None), (c["imu"], c["procedure"], name)
            if k is not None:
                assert abs(got["step"] - k) <= 1
                assert t[max(got["step"] - 1, 0)] <= got["time_s"] <= t[got["step"]]
        if c["met"]:
            assert abs(c["step"] - max(steps)) <= 1
            assert c["total_s"] == pytest.approx(c["time_s"] + 10.0)


def _closed_form(plan, P) -> tuple[float, float]:
    """Tilt and heading σ (rad) of ψ_N = ∇_E/g, ψ_E = −∇_N/g, ψ_D = ε_E/(Ω cos λ) − tan λ ∇_E/g
    with the bias covariance of P resolved in NED."""
    C = plan.C_body_from_ned.T
    Pb, Pe, Pbe = (C @ P[a, b] @ C.T for a, b in ((BIAS, BIAS), (DRIFT, DRIFT), (BIAS, DRIFT)))
    g, lat = plan.gravity_mps2, plan.latitude_rad
    w = np.linalg.norm(plan.earth_rate_ned_rps) * math.cos(lat)
    tilt = math.sqrt((Pb[0, 0] + Pb[1, 1]) / 2) / g
    tn = math.tan(lat)
    heading = math.sqrt(Pe[1, 1] / w**2 + tn**2 * Pb[1, 1] / g**2 - 2 * tn * Pbe[1, 1] / (w * g))
    return tilt, heading


@pytest.mark.parametrize(("imus", "quantities"), [((), ("tilt", "heading")),
                                                   (("preset:industrial-mems",), ("tilt", "heading")),
                                                   (("preset:tactical",), ("tilt",))])
def test_never_floors_are_the_closed_form_one_attitude_limits(imus, quantities):
    base = load_scenario(DEFAULT)
    space = make_space(base, targets=["heading_deg=1e-4", "tilt_arcmin=1e-4"], imus=list(imus),
                       latitudes=["-60,0,45,70"], procedures=["static"], max_time_s=1800)
    design = run_design(base, space)
    assert len(design.cases) == 4
    for c in design.cases:
        assert not c.met and "floor" in c.reason and "unobservable at one attitude" in c.reason
        plan = make_plan(case_scenario(base, c.overrides, {}))
        _, _, P_end = sigma_history(plan, PSI)
        tilt, heading = _closed_form(plan, P_end)
        assert c.floor["tilt_arcmin"] == pytest.approx(tilt / units.ARCMIN, rel=1e-9)
        assert c.floor["heading_deg"] == pytest.approx(heading / units.DEG, rel=1e-9)
        # the recursion has settled on them after 30 min (the acceptance band: 1 %)
        if "tilt" in quantities:
            assert c.sigma_end["tilt_arcmin"] == pytest.approx(tilt / units.ARCMIN, rel=0.01)
        if "heading" in quantities:
            assert c.sigma_end["heading_deg"] == pytest.approx(heading / units.DEG, rel=0.01)


def test_the_floor_follows_the_latitude_as_one_over_cos():
    base = load_scenario(DEFAULT)
    space = make_space(base, targets=["heading_deg=1e-4"], imus=["preset:industrial-mems"],
                       latitudes=["0,60"], procedures=["static"], max_time_s=10)
    c0, c60 = sorted(run_design(base, space).cases, key=lambda c: c.latitude_deg)
    # the drift term dominates (30 °/h against 2 mg): heading floor ∝ 1/cos λ
    assert c60.floor["drift_term_deg"] / c0.floor["drift_term_deg"] == pytest.approx(2.0, rel=1e-3)


def test_two_position_folds_the_accelerometer_scale_factor_into_the_bias():
    base = load_scenario(DEFAULT)
    space = make_space(base, targets=["heading_deg=0.1"], imus=["preset:tactical"], procedures=["static"],
                       max_time_s=60)
    imu = space.imus[0]
    static = make_plan(case_scenario(base, case_overrides(base, imu, -23.2, "static", space), {}))
    space2 = make_space(base, targets=["heading_deg=0.1"], imus=["preset:tactical"], procedures=["two-position"],
                        max_time_s=60, switch_s=20)
    case = run_design(base, space2).cases[0]
    assert "folded" in case.extra["note"]
    turned = make_plan(case_scenario(base, case.overrides, {}))
    assert turned.motion is not None and turned.scenario.imu.accel_scale_factor_sigma_ppm is None
    # yaw-only turn: s_a ⊙ f_b is the same constant in both positions, so P(0) of ∇ is unchanged
    np.testing.assert_allclose(np.diag(turned.P0)[BIAS], np.diag(static.P0)[BIAS], rtol=1e-9)
    assert turned.n_steps * turned.step_dt_s == pytest.approx(60.0, abs=turned.step_dt_s)


def test_search_covers_the_product_and_ranks_met_cases_by_time():
    base = load_scenario(DEFAULT)
    space = make_space(base, targets=["heading_deg=0.1", "tilt_arcmin=1"], imus=["preset:navigation,preset:tactical"],
                       latitudes=["0", "45"], procedures=["static,magnetometer"], max_time_s=120)
    design = run_design(base, space, n_jobs=2)
    assert space.n_cases == 8 == len(design.cases)
    assert {(c.imu, c.latitude_deg, c.procedure) for c in design.cases} == {
        (i, lat, p) for i in ("navigation", "tactical") for lat in (0.0, 45.0) for p in ("static", "magnetometer")}
    ranked = design.ranked()
    times = [c.time_s for c in ranked if c.met]
    assert times == sorted(times) and times
    assert all(c.met for c in ranked[:len(times)]) and not any(c.met for c in ranked[len(times):])
    for c in ranked:
        if c.met:   # each target holds from its step on, so the case's step is the latest of them
            assert c.step == max(v["step"] for v in c.per_target.values())
    mag = next(c for c in design.cases if c.procedure == "magnetometer")
    assert 0 < mag.extra["field_horizontal_nT"] and -90 < mag.extra["field_inclination_deg"] < 90
    text = json.dumps(design.to_dict(), allow_nan=False)
    assert '"command": "align covariance' in text


@pytest.mark.parametrize(("text", "words"), [("heading=0.1", "unknown target"), ("tilt_arcmin", "NAME=VALUE"),
                                             ("tilt_arcmin=x", "not a number"), ("heading_deg=inf", "finite")])
def test_bad_targets(text, words):
    with pytest.raises(ConfigError, match=words):
        parse_target(text)


def test_cli_table_figure_and_no_overwrite(tmp_path):
    fig = tmp_path / "design.png"
    argv = align_command() + ["design", "--target", "heading_deg=0.1", "--procedure", "static,magnetometer",
                              "--max-time-s", "5", "--plot", str(fig)]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "time to target" in r.stdout and "magnetometer" in r.stdout and f"figure: {fig}" in r.stdout
    assert "design: cases" in r.stderr                                 # the progress bar (no -q)
    png = fig.read_bytes()
    assert png.startswith(b"\x89PNG")
    r = subprocess.run(argv + ["-q"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr == f"error: {fig}: exists; pass --force to overwrite it\n"
    assert fig.read_bytes() == png


def test_the_reference_backend_gives_the_same_answers():
    base = load_scenario(DEFAULT)
    space = make_space(base, targets=["heading_deg=0.2", "tilt_arcmin=0.5"], imus=["preset:navigation"],
                       latitudes=["45"], procedures=["static,magnetometer"], max_time_s=40)
    fast, plain = (run_design(base, space, backend=b).cases for b in ("compiled", "reference"))
    for a, b in zip(fast, plain, strict=True):
        assert a.met and (a.step, a.per_target.keys()) == (b.step, b.per_target.keys())
        assert a.time_s == pytest.approx(b.time_s, rel=1e-9)
        assert a.sigma_end == pytest.approx(b.sigma_end, rel=1e-9)


def test_several_switch_times_are_one_case_each():
    base = load_scenario(DEFAULT)
    space = make_space(base, targets=["heading_deg=0.1"], imus=["preset:navigation"], latitudes=["70"],
                       procedures=["static,two-position"], max_time_s=400, switch_s=["30,120"])
    assert [v.label for v in space.variants] == ["static", "two-position 30 s", "two-position 120 s"]
    design = run_design(base, space)
    by = {c.label: c for c in design.cases}
    assert by["two-position 30 s"].switch_s == 30.0 and by["two-position 120 s"].switch_s == 120.0
    dwell = [c.overrides["motion"]["positions"][0]["dwell_s"] for c in (by["two-position 30 s"],
                                                                       by["two-position 120 s"])]
    assert dwell == [30.0, 120.0]
    # until the switch a two-position case is the static one (but for the gyro scale factor, left
    # out of its IMU: s_g ⊙ ω_ie, 5 ppm of Earth rate, in the drift σ)
    static, early = by["static"], by["two-position 30 s"]
    before = static.t_plot <= 29.0
    assert np.array_equal(early.t_plot[before], static.t_plot[before])
    np.testing.assert_allclose(early.heading_plot[before], static.heading_plot[before], rtol=1e-6)
    assert not np.allclose(early.heading_plot[-1], static.heading_plot[-1], rtol=0.05)     # then it is not


def test_a_magnetometer_case_the_site_cannot_have_is_reported_not_computed():
    base = scenario_from_dict({"site": {"longitude_deg": 140.0}})
    space = make_space(base, targets=["heading_deg=1"], latitudes=["85"], procedures=["static,magnetometer"],
                       max_time_s=2)
    static, mag = sorted(run_design(base, space).cases, key=lambda c: c.procedure != "static")
    assert static.sigma_end and static.rank == 1
    assert mag.error and "blackout zone" in mag.reason and not mag.met and mag.rank == 2
    assert mag.short.startswith("not computed: site: the WMM")


def test_design_refuses_a_plot_that_is_its_redirected_stdout_and_keeps_it(tmp_path):
    """``align design … --json --plot F --force > F``: the figure would replace the printed JSON."""
    fig = tmp_path / "f.png"
    argv = align_command() + ["design", "--target", "heading_deg=0.1", "--max-time-s", "2", "--json",
                              "--plot", str(fig), "--force", "-q"]
    with open(fig, "w") as stdout:
        r = subprocess.run(argv, stdout=stdout, stderr=subprocess.PIPE, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith(f"error: {fig}: --plot is also the standard output") and r.stderr.count("\n") == 1
    assert fig.read_bytes() == b""                    # nothing drawn into it
    other = tmp_path / "g.png"                        # a hard link of the redirected file is the same file
    os.link(fig, other)
    with open(fig, "w") as stdout:
        argv[argv.index(str(fig))] = str(other)
        r = subprocess.run(argv, stdout=stdout, stderr=subprocess.PIPE, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2 and "is also the standard output" in r.stderr


def test_a_target_p0_already_meets_is_said_not_timed():
    """A hand-typed P(0) σ at the target: no "0.08 s" time to target, the words instead (JSON and table)."""
    base = scenario_from_dict({"duration_s": 2.0}, {"filter.p0.misalignment_deg": 0.1})
    space = make_space(base, targets=["heading_deg=0.1", "tilt_arcmin=1000"], max_time_s=2)
    case = run_design(base, space, n_jobs=1).cases[0]
    assert case.met and case.met_by_p0 and set(case.p0_meets) == {"heading_deg", "tilt_arcmin"}
    d = case.to_dict()
    assert d["p0_meets_target"] is True and d["time_s"] is None and d["total_s"] is None and d["step"] is None
    assert d["per_target"]["heading_deg"] == {"step": None, "time_s": None, "p0_meets": True,
                                              "sigma_p0": pytest.approx(0.1)}
    assert d["p0_note"].startswith("P(0) already meets the target heading σ ≤ 0.1°")
    # a target below P(0)'s σ is timed as before, with no such words
    space = make_space(base, targets=["tilt_arcmin=0.1"], max_time_s=2)
    hard = run_design(base, space, n_jobs=1).cases[0]
    assert not hard.p0_meets and hard.to_dict()["p0_meets_target"] is False and hard.to_dict()["p0_note"] is None
