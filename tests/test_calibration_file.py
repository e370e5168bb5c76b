"""A calibration file beyond ``align process`` (issue 35): what compensation leaves of a sensor
(``residual``) and what two compensations in turn amount to (``compose``), both exact for the
linear model; ``align run --calibration`` simulates the IMU with the errors the file leaves and
the file's σ; ``align calibrate --calibration`` starts from a previous calibration and composes
the result with it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import yaml

from insalign.analysis.static_poses import read_calibration
from insalign.core import units
from insalign.physics import calibration as pc
from insalign.physics.pose_log import mems_truth, simulate_pose_log, write_pose_csv
from insalign.scenario.calibrated import KEYS, calibrated_scenario, scenario_truth
from insalign.scenario.config import scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]
ALIGN = str(Path(sys.executable).with_name("align"))


def rng(*key) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([3535, *key]))


def with_sigma(cal: pc.Calibration, r: np.random.Generator) -> pc.Calibration:
    cal.sigma = {a: np.abs(r.normal(size=len(getattr(cal, a)))) * np.max(np.abs(getattr(cal, a))) * 1e-2 + 1e-9
                 for a in ("accel_scale", "accel_misalignment", "accel_bias", "accel_k2", "gyro_scale",
                           "gyro_misalignment", "gyro_bias")}
    return cal


def test_residual_and_compose_are_exact_for_the_linear_model():
    """Percent-level terms (MEMS), so a first-order subtraction would be off by ~1e-3: the sensed
    values compensated with another calibration are those of the residual sensor to rounding, and
    two compensations in turn are one of the composition."""
    r = rng(0)
    truth, estimate = mems_truth(r), mems_truth(r)
    w, f = r.normal(size=(40, 3)), r.normal(size=(40, 3)) * 9.8
    w1, f1 = pc.apply(estimate, *pc.sense(truth, w, f))
    w2, f2 = pc.sense(pc.residual(truth, estimate), w, f)
    assert np.allclose(w1, w2, rtol=0, atol=1e-14) and np.allclose(f1, f2, rtol=0, atol=1e-12)
    res = pc.residual(truth, estimate)
    assert np.all(res.M_a[np.triu_indices(3, 1)] == 0)             # still the accelerometer triad's frame
    x_w, x_f = pc.sense(truth, w, f)
    a_w, a_f = pc.apply(estimate, *pc.apply(truth, x_w, x_f))
    b_w, b_f = pc.apply(pc.compose(truth, estimate), x_w, x_f)
    assert np.allclose(a_w, b_w, rtol=0, atol=1e-14) and np.allclose(a_f, b_f, rtol=0, atol=1e-12)
    # a calibration composed with the residual it leaves is the truth
    back = pc.compose(estimate, pc.residual(truth, estimate))
    assert np.allclose(back.accel_vector, truth.accel_vector, rtol=0, atol=1e-15)
    assert np.allclose(back.gyro_vector, truth.gyro_vector, rtol=0, atol=1e-15)


def _scenario():
    return scenario_from_dict({"name": "t", "duration_s": 1.0, "monte_carlo": {"runs": 2, "n_jobs": 1},
                               "imu": {"preset": "tactical", "gyro_scale_factor_ppm": [300.0, -200.0, 100.0],
                                       "accel_misalignment_arcsec": [20.0, -10.0, 5.0]}})


def test_a_calibration_equal_to_the_truth_leaves_no_fixed_error_and_its_own_sigma():
    s = _scenario()
    cal = with_sigma(scenario_truth(s), rng(1))
    out = calibrated_scenario(s, cal, "cal.yaml")
    for key, (sigma_key, attr, si) in KEYS.items():
        assert np.allclose(getattr(out.imu, key), 0.0, rtol=0, atol=1e-9), key
        assert np.allclose(getattr(out.imu, sigma_key), cal.sigma[attr] / si, rtol=1e-12, atol=0), sigma_key
    assert out.imu.gyro_arw_deg_rthr == s.imu.gyro_arw_deg_rthr            # noise is no calibration term
    assert out.imu.accel_bias_instability_mg == s.imu.accel_bias_instability_mg


def test_align_run_with_a_calibration_simulates_what_it_leaves(tmp_path):
    s = _scenario()
    (tmp_path / "s.yaml").write_text(s.to_yaml())
    estimate = with_sigma(pc.Calibration(gyro_scale=np.array([290e-6, -190e-6, 90e-6]),
                                         accel_bias=np.array([0.9, -0.4, 0.7]) * units.MILLI_G), rng(2))
    (tmp_path / "cal.yaml").write_text(pc.to_yaml(estimate))
    r = subprocess.run([ALIGN, "run", "s.yaml", "--calibration", "cal.yaml", "-o", "r.h5", "-q"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, INSALIGN_ENGINE="reference"))      # no compilation: seconds
    assert r.returncode == 0, r.stderr
    with h5py.File(tmp_path / "r.h5") as f:
        imu = yaml.safe_load(f.attrs["config_yaml"])["imu"]
    want = pc.residual(scenario_truth(s), read_calibration(tmp_path / "cal.yaml"))
    assert np.allclose(imu["gyro_scale_factor_ppm"], want.gyro_scale / 1e-6, rtol=0, atol=1e-9)
    assert np.allclose(imu["accel_bias_mg"], want.accel_bias / units.MILLI_G, rtol=0, atol=1e-9)
    assert np.allclose(imu["accel_misalignment_arcsec"], want.accel_misalignment / units.ARCSEC, rtol=0, atol=1e-9)
    assert np.allclose(imu["gyro_scale_factor_sigma_ppm"], estimate.sigma["gyro_scale"] / 1e-6, rtol=1e-6)


def test_calibrate_from_a_previous_calibration_gives_the_same_terms(tmp_path):
    """The second fit sees the log compensated with the first: it estimates the first's error and
    the composition is the direct calibration. The two fits minimise the same residuals, the
    second's rescaled by (I + M₁)⁻¹ (≤ 5 %), so their estimates agree to ≈ 5 % of σ: within 0.1 σ."""
    r = rng(3)
    log = simulate_pose_log(24, (2.0, 4.0), 1.5, 100.0, mems_truth(r), noise=(0.3 * units.DEG / 60, 0.1 / 60), seed=r)
    csv = write_pose_csv(tmp_path / "poses.csv", log)
    one, two = tmp_path / "one.yaml", tmp_path / "two.yaml"
    for args in ([csv, "--calibration-out", one, "-q"], [csv, "--calibration", one, "--calibration-out", two, "-q"]):
        p = subprocess.run([ALIGN, "calibrate", *map(str, args)], capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
    a, b = read_calibration(one), read_calibration(two)
    for attr, s in a.sigma.items():
        if attr == "accel_k2":
            continue
        assert np.all(np.abs(getattr(b, attr) - getattr(a, attr)) <= 0.1 * s), attr
    assert b.provenance["previous_calibration"]["file"] == "one.yaml"
