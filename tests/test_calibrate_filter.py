"""``align calibrate --filter`` (issue 35): the least-squares calibration from the static poses, then
the EKF through the rotations on the compensated log, combined. CI size of
``scripts/calibrate_check.py``: ``align imu`` of a twelve-position sequence (20-s dwells, truth
drawn per seed: misalignments 60″, scale factors 300 ppm, k₂ 30 µg/g²) exported as a log, then
``align calibrate``; the NEES of all 24 terms against the final covariance is inside its χ² 99 %
band (one seed; the script runs five at full size). The filter is the 33-state EKF variant tests/test_misalignment.py
compiles (diagonal Q_d, second order, every calibration state)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from scipy.stats import chi2

from insalign.analysis import calibration_filter as cf
from insalign.physics.calibration import Calibration, from_yaml

ALIGN = str(Path(sys.executable).with_name("align"))
TWELVE = ((0, 0, 0), (180, 0, 0), (90, 0, 0), (-90, 0, 0), (0, 90, 0), (0, -90, 90), (0, 0, 0), (45, 0, 0),
          (45, 45, 0), (-45, -45, 0), (0, 45, 90), (135, -45, 0))
DWELL_S = 20.0


def scenario(seed: int, **imu) -> dict:
    return {"name": "twelve-ci", "monte_carlo": {"runs": 1, "n_jobs": 1, "seed": seed},
            "site": {"latitude_deg": -23.2, "longitude_deg": -45.86, "height_m": 600.0},
            # the default noise (0.01 °/h, 0.05 mg per sample) and Q_d σ (matched to it)
            "imu": {"accel_bias_mg": 0.0, "gyro_drift_dph": 0.0, "accel_bias_sigma_mg": 1.0,
                    "gyro_drift_sigma_dph": 0.01,
                    "accel_scale_factor_sigma_ppm": 300.0, "gyro_scale_factor_sigma_ppm": 300.0,
                    "gyro_misalignment_sigma_arcsec": 60.0, "accel_misalignment_sigma_arcsec": 60.0,
                    "accel_k2_sigma_ug_per_g2": 30.0, **imu},
            "ins": {"triad_window_s": 10.0},
            "filter": {"kind": "ekf", "second_order": True, "estimate_scale_factors": True,
                       "estimate_misalignment": True, "estimate_k2": True,
                       "p0": {"from": "triad", "accel_bias_mg": 1.0, "gyro_drift_dph": 0.01,
                              "accel_scale_factor_ppm": 300.0, "gyro_scale_factor_ppm": 300.0}},
            "motion": {"kind": "positions", "slew_rate_dps": 10.0, "positions": [
                {"roll_deg": r, "pitch_deg": p, "yaw_deg": y, "dwell_s": DWELL_S} for r, p, y in TWELVE]},
            "output": {"path": "unused.h5", "record_every": 125}}


def export(tmp: Path, seed: int) -> tuple[Path, Path]:
    """The scenario file and its ``align imu`` log (in-process: the same functions)."""
    from insalign.io.imu_export import simulate_recording, write_recording
    from insalign.scenario.config import scenario_from_dict
    from insalign.scenario.plan import make_plan

    cfg = tmp / f"twelve-{seed}.yaml"
    cfg.write_text(yaml.safe_dump(scenario(seed)))
    plan = make_plan(scenario_from_dict(scenario(seed)))
    log = tmp / f"twelve-{seed}.h5"
    write_recording(log, simulate_recording(plan, plan.scenario.duration_s + 10.0))
    return cfg, log


def truth(path: Path) -> np.ndarray:
    with h5py.File(path, "r") as f:
        t = f["truth"]
        return cf.to_vector(Calibration(
            accel_scale=t["accel_scale_factor"][...], gyro_scale=t["gyro_scale_factor"][...],
            accel_misalignment=t["accel_misalignment"][...], gyro_misalignment=t["gyro_misalignment"][...],
            accel_k2=t["accel_k2_per_mps2"][...], accel_bias=t["accel_turn_on_bias_mps2"][...],
            gyro_bias=t["gyro_turn_on_bias_rps"][...]))


def run_align(*args):
    return subprocess.run([ALIGN, *map(str, args)], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("calfilter")
    out = []
    for seed in (11,):                    # one seed: the script runs five (docs/calibrate.md)
        cfg, log = export(tmp, seed)
        cal, res = tmp / f"cal-{seed}.yaml", tmp / f"cal-{seed}.h5"
        r = run_align("calibrate", log, "--scenario", cfg, "--filter", "--k2", "-o", res, "--calibration-out", cal)
        assert r.returncode == 0, r.stderr
        out.append((cfg, log, cal, res, r.stdout))
    return out


def test_the_nees_of_every_term_is_inside_its_band(calibrated):
    """Both stages together: e = final − truth over the 24 terms, NEES against the results file's
    final covariance inside the χ²(24) 99 % band (family-wise over the seeds); the σ the file
    gives is the covariance's."""
    a = 0.01 / len(calibrated)
    lo, hi = chi2.ppf([a / 2, 1 - a / 2], cf.N_TERMS)
    for _cfg, log, cal, res, _ in calibrated:
        final = from_yaml(cal.read_text(), str(cal))
        with h5py.File(res, "r") as f:
            P = np.asarray(f.attrs["calibration_final_covariance"])
            assert f.attrs["mode"] == "recorded"
        e = cf.to_vector(final) - truth(log)
        nees = float(e @ np.linalg.solve(P, e))
        assert lo <= nees <= hi, (nees, lo, hi)
        np.testing.assert_allclose(np.concatenate([final.sigma[k] for k, _ in cf.VECTOR]), np.sqrt(np.diag(P)),
                                   rtol=1e-6)


def test_the_table_and_files(calibrated):
    from insalign import open_results

    _cfg, _log, cal, res, stdout = calibrated[0]
    assert "σ: the EKF's" in stdout and "gyro misalignment" in stdout and "results:" in stdout
    with open_results(res) as ds:                     # the schema of align process
        assert ds.attrs["filter_kind"] == "ekf"
    doc = yaml.safe_load(cal.read_text())
    assert doc["provenance"]["stages"].startswith("least squares")


def test_composition_is_exact_for_the_linear_part(rng):
    """compose(L, F) is the model of the least-squares compensation of a sensor whose compensated
    output has the residual terms F: K = K_L K_F, b = b_L + K_L b_F (k₂ to first order)."""
    from insalign.physics.calibration import apply, sense

    L = cf.to_vector(Calibration(accel_scale=rng.normal(0, 0.05, 3), accel_misalignment=rng.normal(0, 0.03, 3),
                                 accel_bias=rng.normal(0, 0.1, 3), gyro_scale=rng.normal(0, 0.05, 3),
                                 gyro_misalignment=rng.normal(0, 0.03, 6), gyro_bias=rng.normal(0, 1e-3, 3)))
    F = rng.normal(0, 3e-4, cf.N_TERMS)
    F[cf.SLICES["accel_k2"]] = 0.0
    total = cf.from_vector(cf.compose(L, F))
    w, f = rng.normal(0, 1.0, (50, 3)), rng.normal(0, 9.8, (50, 3))
    w_s, f_s = sense(total, w, f)                        # what the sensor outputs
    w_c, f_c = apply(cf.from_vector(L), w_s, f_s)       # the least-squares compensation
    w_f, f_f = sense(cf.from_vector(F), w, f)           # the residual model of the compensated output
    np.testing.assert_allclose(w_c, w_f, rtol=0, atol=1e-13)
    np.testing.assert_allclose(f_c, f_f, rtol=0, atol=1e-12)


def test_refusals(tmp_path):
    cfg = tmp_path / "s.yaml"
    data = scenario(1, gyro_misalignment_sigma_arcsec=0.0, accel_misalignment_sigma_arcsec=0.0,
                    accel_k2_sigma_ug_per_g2=0.0)
    data["filter"].update(estimate_misalignment=False, estimate_k2=False)
    cfg.write_text(yaml.safe_dump(data))
    log = tmp_path / "log.h5"
    log.write_bytes(b"")
    r = run_align("calibrate", log, "--scenario", cfg, "--filter", "--calibration-out", tmp_path / "c.yaml")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert "imu.accel_misalignment_sigma_arcsec" in r.stderr and "P(0)" in r.stderr
    r = run_align("calibrate", log, "-o", tmp_path / "r.h5")
    assert r.returncode == 2 and "add --filter" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.h5", "s.yaml"]


def test_slews_too_fast_or_clipped_are_refused():
    from insalign.core.errors import BadInputError
    from insalign.engine.calibrate_log import slew_check

    dt = 0.01
    rng = np.random.default_rng(3)
    rate = rng.normal(0, 1e-4, (2000, 3))
    slew_check(rate, dt, "log")                             # still: nothing to say
    fast = rate.copy()
    fast[500:600, 1] += np.radians(300.0)                   # 3° per sample
    with pytest.raises(BadInputError, match="rotations too fast for the sample rate"):
        slew_check(fast, dt, "log")
    clipped = rate.copy()
    clipped[500:550, 0] += np.radians(np.linspace(0, 49, 50))
    clipped[550:700, 0] = np.radians(50.0)                  # held at the range's end
    with pytest.raises(BadInputError, match="gyro x saturated"):
        slew_check(clipped, dt, "log")
    slew_check(clipped, dt, "log", noisy=False)             # a noise-free simulation repeats its values


def test_axis_aligned_poses_skip_the_least_squares_and_too_few_are_refused():
    """Positions with every axis up and down and nothing between (the 19-position sequence's kind):
    |f| = g sees an accelerometer misalignment only to second order, so the least squares cannot
    separate its terms and is skipped (the filter starts from the priors); three poses are refused."""
    from insalign.core.errors import BadInputError
    from insalign.io.imu_export import simulate_recording
    from insalign.scenario.config import scenario_from_dict
    from insalign.scenario.plan import make_plan

    data = scenario(3)
    data["motion"]["positions"] = [{"roll_deg": r, "pitch_deg": p, "yaw_deg": 0.0, "dwell_s": 12.0} for r, p in (
        (0, 0), (0, 90), (180, 0), (180, -90), (180, 0), (0, 90), (0, 0), (90, 0), (180, 0), (270, 0))]
    plan = make_plan(scenario_from_dict(data))
    rec = simulate_recording(plan, plan.scenario.duration_s + 10.0)
    rate, force = rec.dtheta_rad / plan.imu_dt_s, rec.dv_mps / plan.imu_dt_s
    kw = {"gravity_mps2": plan.gravity_mps2, "min_pose_s": 1.0, "latitude_rad": plan.latitude_rad, "where": "log"}
    ls = cf.least_squares_stage(rate, force, plan.imu_dt_s, **kw)
    assert ls.fit is None and "not observable" in ls.note and len(ls.segmentation.poses) == 10
    assert not cf.to_vector(ls.calibration).any()
    n = int(round((10.0 + 3 * 12.0 + 2 * 18.0) / plan.imu_dt_s))          # window, three poses, two slews
    with pytest.raises(BadInputError, match="needs at least 10 poses"):
        cf.least_squares_stage(rate[:n], force[:n], plan.imu_dt_s, **kw)
