"""Covariance mode: same Riccati recursion as the engine, the results layout, sweeps, CLI errors."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import yaml

from insalign import cli
from insalign.core.states import N_STATES
from insalign.engine import covariance as cov
from insalign.engine.montecarlo import run_monte_carlo
from insalign.io.store import open_results
from insalign.scenario.config import ConfigError, load_scenario, scenario_from_dict
from insalign.scenario.plan import make_plan

PERFECT = {
    "imu": {"gyro_noise_dph": 0.0, "gyro_drift_dph": 0.0, "accel_noise_mg": 0.0, "accel_bias_mg": 0.0},
    "ins": {"alignment": "given", "initial_misalignment_deg": [0.0, 0.0, 0.0]},
    "duration_s": 60.0, "monte_carlo": {"runs": 2}, "output": {"record_every": 5},
}


def _compare_with_engine(tmp_path, data, rtol):
    sc = scenario_from_dict(data)
    run_monte_carlo(sc, tmp_path / "mc.h5", n_jobs=1, progress=False)
    out = cov.run_cases(cov.plan_cases(sc, tmp_path / "cov.h5"))[0]
    with h5py.File(tmp_path / "mc.h5", "r") as mc, h5py.File(out.path, "r") as cf:
        np.testing.assert_array_equal(mc["time_s"][...], cf["time_s"][...])
        for name in ("sigma_prior_mean", "sigma_post_mean"):
            a, b = mc["stats"][name][...], cf["stats"][name][...]
            assert a.shape == b.shape == (sc.duration_s * 25 // 5 + 1, N_STATES)
            np.testing.assert_allclose(b, a, rtol=rtol, atol=0.0)
        # σ actually changes over the run (the comparison is not between two constant arrays)
        assert np.all(cf["stats/sigma_post_mean"][-1, :3] < 0.9 * cf["stats/sigma_post_mean"][0, :3])
        assert np.ptp(cf["stats/sigma_post_mean"][:, 3:], axis=0).max() > 0


@pytest.mark.parametrize("mag, kind, p0", [(False, "lkf", "diagonal"), (True, "lkf", "diagonal"),
                                           (False, "ekf", "diagonal"), (False, "lkf", "triad")],
                         ids=["velocity", "velocity+mag", "ekf", "p0-triad"])
def test_equals_engine_with_perfect_ins(tmp_path, mag, kind, p0):
    """No sensor errors and ψ0 = 0: the INS attitude is the truth, both linearisations coincide
    (EKF: the estimates stay 0, so the resets leave the attitude at the truth; p0-triad: TRIAD
    with perfect sensors is exact and P(0) is the full TRIAD-map covariance)."""
    data = dict(PERFECT, filter={"kind": kind, "p0": {"from": p0}})
    if p0 == "triad":
        data["ins"] = {"alignment": "triad"}
    if mag:
        data["magnetometer"] = {"enabled": True, "field_ned_nT": [15900.0, -6500.0, -15100.0]}
    _compare_with_engine(tmp_path, data, rtol=1e-9)


def test_close_to_engine_with_default_noisy_scenario(tmp_path):
    """TRIAD + noise (LKF): the engine linearises at an INS attitude a few arcmin off the truth;
    the σ agree to ~1 % (∇_z worst: its observability comes from the small tilt of the body z axis).
    (The EKF is not compared here: its moving linearisation point gains information along the
    unobservable directions, see docs/observability.md.)"""
    _compare_with_engine(tmp_path, {"duration_s": 60.0, "monte_carlo": {"runs": 3}, "output": {"record_every": 5}},
                         rtol=2e-2)


def test_file_layout_and_record_every(tmp_path):
    sc = scenario_from_dict({"duration_s": 20.0, "output": {"record_every": 7}})
    plan = make_plan(sc)
    (case,) = cov.run_cases(cov.plan_cases(sc, tmp_path / "a.h5"))
    with open_results(case.path) as f:
        assert f.attrs["format"] == "insalign-results" and int(f.attrs["format_version"]) == 1
        assert f.attrs["mode"] == "covariance" and int(f.attrs["runs_planned"]) == 0
        assert "runs" not in f
        assert set(f["site"]) >= {"gravity_mps2", "earth_rate_ned_rps", "C_body_from_ned", "latitude_rad"}
        np.testing.assert_allclose(f["time_s"][...], plan.time_s)
        assert f["stats/sigma_post_mean"].shape == (500 // 7 + 1, N_STATES)
        post7 = f["stats/sigma_post_mean"][...]
        assert yaml.safe_load(f.attrs["config_yaml"])["output"]["record_every"] == 7
    hist1 = cov.riccati(plan, record_every=1)
    np.testing.assert_array_equal(hist1.sigma_post[::7], post7)
    assert not (tmp_path / "a.h5.partial").exists()


def test_sweep_one_file_per_value_and_larger_p0_larger_early_sigma(tmp_path):
    sc = scenario_from_dict({"duration_s": 20.0})
    cases = cov.plan_cases(sc, tmp_path / "p.h5", "filter.p0.misalignment_deg=0.1,1,[0.1,0.1,5]")
    cov.run_cases(cases)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["p_misalignment_deg_0.1.h5", "p_misalignment_deg_0.1_0.1_5.h5", "p_misalignment_deg_1.h5"]
    early = {}
    for c in cases:
        with h5py.File(c.path, "r") as f:
            assert f.attrs["sweep"] == c.label
            cfg = yaml.safe_load(f.attrs["config_yaml"])
            early[c.label.split("=", 1)[1]] = (cfg["filter"]["p0"]["misalignment_deg"],
                                               f["stats/sigma_post_mean"][[1, 25]])   # t = 0.04 s, 1 s
    assert early["0.1"][0] == [0.1, 0.1, 0.1] and early["[0.1,0.1,5]"][0] == [0.1, 0.1, 5.0]
    s01, s1, s5 = early["0.1"][1], early["1"][1], early["[0.1,0.1,5]"][1]
    assert np.all(s1[0, 3:6] > 1.5 * s01[0, 3:6])        # after the first update every ψ is larger
    assert np.all(s1[:, 5] > 5.0 * s01[:, 5])            # heading: still ~10× larger after 1 s
    assert np.all(s5[:, 5] > 3.0 * s1[:, 5])             # and larger again with 5°
    np.testing.assert_allclose(s5[:, 3:5], s01[:, 3:5], rtol=0.05)   # tilts barely feel the heading P(0)


def test_parse_sweep():
    key, vals = cov.parse_sweep("filter.p0.misalignment_deg=0.1, [1,1,5] ,2")
    assert key == "filter.p0.misalignment_deg" and [v for _, v in vals] == [0.1, [1, 1, 5], 2]
    for bad in ("nokey", "a=1,,2", "a=[1,2", "a=1]", "=1"):
        with pytest.raises(ConfigError):
            cov.parse_sweep(bad)
    with pytest.raises(ConfigError, match="same file name"):
        cov.sweep_paths(cov.Path("x.h5"), "a.b", ["[1,2]", "1_2"])


def _cfg(tmp_path, **data):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump({"duration_s": 8.0, **data}))
    return str(p)


def test_cli_writes_file_then_refuses_to_overwrite(tmp_path, capsys):
    cfg = _cfg(tmp_path)
    out = tmp_path / "c.h5"
    assert cli.main(["covariance", cfg, "--out", str(out)]) == 0
    assert out.exists() and "ψ_D" in capsys.readouterr().out
    assert cli.main(["covariance", cfg, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "--force" in err and err.count("\n") == 1
    assert cli.main(["covariance", cfg, "--out", str(out), "--force"]) == 0
    # default name derives from output.path
    assert cov.default_output(load_scenario(cfg)).name == "default.cov.h5"


@pytest.mark.parametrize("sweep, words", [
    ("filter.p0.misalignment_deg=0.1,-1", "filter.p0.misalignment_deg"),
    ("filter.p0.nope=1,2", "filter.p0.nope"),
    ("filter.p0.misalignment_deg", "expected KEY=V1,V2"),
    ("filter.p0.misalignment_deg=[1,2", "unbalanced"),
])
def test_cli_bad_sweep_is_one_line_exit_2(tmp_path, capsys, sweep, words):
    out = tmp_path / "c.h5"
    assert cli.main(["covariance", _cfg(tmp_path), "--out", str(out), "--sweep", sweep]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and words in err and err.count("\n") == 1
    assert list(tmp_path.glob("c*.h5")) == []            # nothing written for a bad sweep


def test_plot_and_summary_read_a_covariance_file(tmp_path):
    import json

    from insalign.cli import main
    from insalign.engine.covariance import plan_cases, run_cases
    from insalign.scenario.config import scenario_from_dict

    s = scenario_from_dict({"duration_s": 20.0, "output": {"record_every": 25}})
    cases = plan_cases(s, tmp_path / "c.h5", None)
    run_cases(cases)
    assert main(["plot", str(tmp_path / "c.h5"), "--out", str(tmp_path / "fig"), "--format", "png"]) == 0
    pngs = sorted((tmp_path / "fig").glob("*.png"))
    assert len(pngs) == 4 and all(p.stat().st_size > 10_000 for p in pngs)
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["summary", str(tmp_path / "c.h5"), "--json"]) == 0
    d = json.loads(buf.getvalue())
    assert d["mode"] == "covariance"
    assert d["sigma_post_final_si"]["dV_N"] == cases[0].history.sigma_post[-1, 0]


@pytest.mark.parametrize("filter_", [{"second_order": True}, {"second_order": True, "estimate_scale_factors": True}])
def test_summary_json_of_an_extended_covariance_file_names_its_own_states(tmp_path, filter_):
    """15 or 21 states: the JSON pairs each σ with the file's state names, not the 12-state layout."""
    import contextlib
    import io
    import json

    from insalign.core.states import layout_for

    s = scenario_from_dict({"duration_s": 8.0, "output": {"record_every": 25}, "filter": filter_})
    case = cov.run_cases(cov.plan_cases(s, tmp_path / "c.h5", None))[0]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert cli.main(["summary", str(tmp_path / "c.h5"), "--json"]) == 0
    sig = json.loads(buf.getvalue())["sigma_post_final_si"]
    names = layout_for(filter_.get("second_order", False), filter_.get("estimate_scale_factors", False)).names
    assert list(sig) == list(names) and len(names) > N_STATES
    assert [sig[n] for n in names] == list(case.history.sigma_post[-1])


@pytest.mark.parametrize("stop_at", [0, 2])
def test_an_interrupted_sweep_names_exactly_the_files_it_replaced(tmp_path, capsys, monkeypatch, stop_at):
    """Every case is computed before the first file is written; a stop while writing the k-th
    file leaves the first k replaced and says so, the others as they were."""
    from insalign import cli
    from insalign.engine import covariance as cov

    out = tmp_path / "c.h5"
    real = cov.write_covariance_file
    calls = []

    def stopping(target, *a, **k):
        if len(calls) == stop_at:
            raise KeyboardInterrupt
        calls.append(target)
        return real(target, *a, **k)

    monkeypatch.setattr(cov, "write_covariance_file", stopping)
    paths = cov.sweep_paths(out, "filter.p0.misalignment_deg", ["0.1", "1", "5"])
    for p in paths:
        p.write_bytes(b"old")
    code = cli.main(["covariance", _cfg(tmp_path), "--out", str(out), "--force", "-q",
                     "--sweep", "filter.p0.misalignment_deg=0.1,1,5"])
    err = capsys.readouterr().err
    assert code == 130 and err.count("\n") == 1, err
    changed = [p for p in paths if p.read_bytes() != b"old"]
    assert len(changed) == stop_at
    if stop_at:
        said = err.split("written ", 1)[1].split(";", 1)[0].split(", ")
        assert said == [str(p) for p in changed]
    else:
        assert "nothing written" in err
