"""``align imu``: the documented layout, and that the file holds its own truth — the increments
minus the recorded truth are the white noise of the recorded spec."""

from __future__ import annotations

import math

import h5py
import numpy as np
import yaml
from scipy.stats import chi2

from insalign.cli import main
from insalign.io.imu_export import FORMAT, read_spec
from insalign.scenario.config import scenario_from_dict

ALPHA = 1e-3


def test_imu_export_is_self_describing_and_consistent_with_its_truth(tmp_path, capsys):
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump({"name": "imu-test", "imu": {"preset": "industrial-mems"}}))
    out, fig = tmp_path / "imu.h5", tmp_path / "allan.png"
    assert main(["imu", str(cfg), "--duration-s", "30", "--out", str(out), "--csv", "--allan", str(fig)]) == 0
    printed = capsys.readouterr().out
    assert str(out) in printed and str(fig) in printed and fig.stat().st_size > 0
    with h5py.File(out) as f:
        assert f.attrs["format"] == FORMAT and f.attrs["n_samples"] == 3000
        dt = f.attrs["dt_s"]
        t = f["imu/time_s"][...]
        np.testing.assert_allclose(t, np.arange(1, 3001) * dt, rtol=1e-15)
        dth, dv = f["imu/dtheta_rad"][...], f["imu/dv_mps"][...]
        assert dth.shape == dv.shape == (3000, 3)
        assert f["truth"].attrs["varies"]
        w = f["truth/true_rate_body_rps"][...]
        fb = f["truth/true_specific_force_body_mps2"][...]
        eps = f["truth/gyro_bias_history_rps"][...]
        nab = f["truth/accel_bias_history_mps2"][...]
        spec = read_spec(f["spec"])
        s = scenario_from_dict(yaml.safe_load(f.attrs["scenario"]))
        assert s.imu.preset == "industrial-mems"
        # the effective constant errors are the turn-on bias plus the scale factor at rest
        np.testing.assert_allclose(f["truth/gyro_bias_rps"][...],
                                   f["truth/gyro_turn_on_bias_rps"][...] + f["truth/gyro_scale_factor"][...] * w,
                                   rtol=1e-12)
    # residual = the white noise: N/√T per sample, per axis (χ² band of the sample variance)
    resid = np.concatenate([dth / dt - (w + eps), dv / dt - (fb + nab)], axis=1)
    sigma = spec.white / math.sqrt(dt)
    n = resid.shape[0]
    ratio = (resid**2).sum(axis=0) / sigma**2
    lo, hi = chi2.ppf(ALPHA / 12, n), chi2.ppf(1 - ALPHA / 12, n)
    assert np.all((ratio > lo) & (ratio < hi)), ratio / n
    csv = np.loadtxt(out.with_suffix(".csv"), delimiter=",", skiprows=1)
    np.testing.assert_array_equal(csv[:, 1:4], dth)
    np.testing.assert_array_equal(csv[:, 4:7], dv)


def test_the_default_scenario_exports_constant_errors_without_histories(tmp_path):
    out = tmp_path / "imu.h5"
    cfg = tmp_path / "s.yaml"
    cfg.write_text("name: d\n")
    assert main(["imu", str(cfg), "--duration-s", "1", "--out", str(out)]) == 0
    with h5py.File(out) as f:
        assert not f["truth"].attrs["varies"] and "gyro_bias_history_rps" not in f["truth"]
        np.testing.assert_allclose(f["truth/accel_bias_mps2"][...], np.array([1.0, -0.5, 0.8]) * 9.80665e-3,
                                   rtol=1e-15)
    assert main(["imu", str(cfg), "--duration-s", "1", "--out", str(out)]) == 2       # exists, no --force


def test_without_duration_the_log_is_the_scenarios_whole_run(tmp_path):
    """No --duration-s: the coarse window and duration_s, the samples ``align run`` simulates."""
    from insalign.scenario.config import load_scenario
    from insalign.scenario.plan import make_plan

    out, cfg = tmp_path / "imu.h5", tmp_path / "s.yaml"
    cfg.write_text("name: d\nduration_s: 12.0\nins: {triad_window_s: 3.0}\n")
    assert main(["imu", str(cfg), "--out", str(out)]) == 0
    plan = make_plan(load_scenario(cfg))
    with h5py.File(out) as f:
        assert f["imu/dtheta_rad"].shape[0] == plan.n_coarse + plan.n_sub * plan.n_steps == 1500
