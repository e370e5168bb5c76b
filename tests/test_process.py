"""``align process``: a recorded static log through the engine's own path.

* an ``align imu`` export of run r is the Monte Carlo engine's run r (same draws: same seed
  streams, the engine's IMU kernel fed the recorded rates) — same estimates and σ;
* a log from an independent simulator (its own rotation code, noise and biases) aligns inside
  3σ, with the σ of ``align covariance`` for that IMU;
* CSV and HDF5 of the same data give identical results, whatever units the CSV declares;
* a vehicle that moves is reported with the time span of the motion.
"""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from scipy.stats import chi2

from insalign.analysis.innovations import innovation_test
from insalign.cli import main
from insalign.core import units
from insalign.core.moved import moved_spans
from insalign.core.seeds import run_streams
from insalign.core.states import BIAS, DRIFT, PSI
from insalign.engine.batch import run_batch
from insalign.engine.process import process
from insalign.engine.recorder import attitude_estimate
from insalign.io.logs import read_log
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan

SCENARIO = {"name": "rec", "duration_s": 40.0, "monte_carlo": {"runs": 3, "seed": 11, "n_jobs": 1},
            "output": {"record_every": 5}}
RUN = 2


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    """Run RUN of SCENARIO exported by `align imu` (TRIAD window + duration), HDF5 and CSV."""
    d = tmp_path_factory.mktemp("export")
    cfg = d / "s.yaml"
    cfg.write_text(yaml.safe_dump(SCENARIO))
    s = load_scenario(cfg)
    total = s.ins.triad_window_s + s.duration_s
    assert main(["imu", str(cfg), "--duration-s", f"{total:g}", "--run", str(RUN), "--out", str(d / "imu.h5"),
                 "--csv"]) == 0
    return d, cfg, s


def test_an_align_imu_export_reproduces_the_monte_carlo_run_of_the_same_seed(export):
    d, cfg, s = export
    mc = run_batch(make_plan(s), [RUN])
    out = process(read_log(d / "imu.h5"), s, d / "rec.h5")
    assert out.warnings == []                                # at rest: no motion reported
    with h5py.File(out.path) as f:
        assert f.attrs["mode"] == "recorded" and f.attrs["has_truth"]
        r = {k: f["runs"][k][0] for k in f["runs"] if k not in ("done", "failed_record")}
    sig = mc.sigma_post[0]
    np.testing.assert_allclose(r["sigma_post"], sig, rtol=1e-9)
    np.testing.assert_allclose(r["sigma_prior"], mc.sigma_prior[0], rtol=1e-9)
    # the estimates (x̂ = error + truth in the Monte Carlo run) to rounding, relative to σ
    x_mc = mc.error_post[0] + mc.truth[0]
    assert np.nanmax(np.abs(r["estimate_post"] - x_mc) / sig) < 1e-6
    assert np.nanmax(np.abs(r["error_post"] - mc.error_post[0]) / sig) < 1e-6
    np.testing.assert_allclose(r["innovation"][1:], mc.innovation[0][1:], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(r["nees_post"][1:], mc.nees_post[0][1:], rtol=1e-6)


def test_an_ekf_with_time_varying_biases_reproduces_its_monte_carlo_run(tmp_path):
    """The tactical preset (Gauss–Markov biases: the file's bias history is the truth; Q_d from the
    spec at the nominal attitude, TRIAD's here and the scenario's in the Monte Carlo run)."""
    cfg = tmp_path / "tac.yaml"
    root = Path(__file__).parents[1]
    cfg.write_text(yaml.safe_dump({"base": str(root / "configs" / "imu" / "tactical.yaml"), "name": "tac",
                                   "filter": {"kind": "ekf"}, "duration_s": 30.0,
                                   "monte_carlo": {"runs": 2, "seed": 5, "n_jobs": 1}}))
    s = load_scenario(cfg)
    assert main(["imu", str(cfg), "--duration-s", f"{s.ins.triad_window_s + s.duration_s:g}", "--run", "1",
                 "--out", str(tmp_path / "imu.h5")]) == 0
    mc = run_batch(make_plan(s), [1])
    out = process(read_log(tmp_path / "imu.h5"), s, tmp_path / "rec.h5")
    with h5py.File(out.path) as f:
        assert f["runs/truth"].shape == mc.truth.shape
        sig = mc.sigma_post[0]
        assert np.nanmax(np.abs(f["runs/sigma_post"][0] / sig - 1)) < 1e-8
        assert np.nanmax(np.abs(f["runs/error_post"][0] - mc.error_post[0]) / sig) < 1e-6
        # the EKF's sensor estimate is its accumulated calibration
        est = f["runs/estimate_post"][0]
        assert np.nanmax(np.abs(est[:, 6:12] - mc.calibration[0]) / sig[:, 6:12]) < 1e-6


def test_the_reference_engine_processes_a_log_as_the_compiled_one(export, monkeypatch):
    d, cfg, s = export
    a = process(read_log(d / "imu.h5"), s, d / "a.h5", engine="compiled")
    b = process(read_log(d / "imu.h5"), s, d / "b.h5", engine="reference")
    with h5py.File(a.path) as fa, h5py.File(b.path) as fb:
        sig = fa["runs/sigma_post"][0]
        np.testing.assert_allclose(fb["runs/sigma_post"][0], sig, rtol=1e-9)
        assert np.nanmax(np.abs(fb["runs/estimate_post"][0] - fa["runs/estimate_post"][0]) / sig) < 1e-6


def test_csv_and_hdf5_inputs_give_identical_results(export):
    d, cfg, s = export
    a = process(read_log(d / "imu.h5"), s, d / "h.h5")
    b = process(read_log(d / "imu.csv"), s, d / "c.h5")
    with h5py.File(a.path) as fa, h5py.File(b.path) as fb:
        assert "error_post" in fa["runs"] and "error_post" not in fb["runs"]   # the CSV has no truth
        assert not fb.attrs["has_truth"] and "nees_post" not in fb["runs"]
        for k in fb["runs"]:
            np.testing.assert_array_equal(fb["runs"][k][...], fa["runs"][k][...], err_msg=k)
        assert fa.attrs["config_yaml"] == fb.attrs["config_yaml"]             # same nominal (TRIAD) attitude


def test_a_csv_of_rates_in_engineering_units_gives_the_same_alignment(export):
    d, cfg, s = export
    log = read_log(d / "imu.csv")
    T = 1.0 / s.imu.rate_hz
    path = d / "rates.csv"
    cols = np.column_stack([log.time_s * 1e3, log.dtheta_rad / T / units.DEG, log.dv_mps / T / units.MILLI_G])
    np.savetxt(path, cols, delimiter=",", fmt="%.17g", comments="",
               header="# a bench log: rates in deg/s, specific force in mg\ntime_ms,gyro_x_dps,gyro_y_dps,gyro_z_dps,"
                      "accel_x,accel_y,accel_z")
    a = process(read_log(d / "imu.csv"), s, d / "ref.h5")
    b = process(read_log(path, accel_unit="mg"), s, d / "rates.h5")
    with h5py.File(a.path) as fa, h5py.File(b.path) as fb:
        sig = fa["runs/sigma_post"][0]
        np.testing.assert_allclose(fb["runs/sigma_post"][0], sig, rtol=1e-6)
        assert np.nanmax(np.abs(fb["runs/estimate_post"][0] - fa["runs/estimate_post"][0]) / sig) < 1e-4


# --- an independent simulator ------------------------------------------------------------------

def _dcm_body_to_ned(roll, pitch, yaw):
    """Its own rotation code: R_z(yaw) R_y(pitch) R_x(roll) from elementary rotations."""
    def rx(a):
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def ry(a):
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    return rz(yaw) @ ry(pitch) @ rx(roll)


def _independent_log(path, lat_deg, height_m, euler_deg, seconds, rate_hz, gyro_sigma_dph, accel_sigma_mg,
                     bias_mg, drift_dph, seed):
    """A static CSV log from a few lines of numpy: Somigliana gravity, WGS-84 Earth rate, white noise
    per sample, constant biases; rates in deg/h and specific force in m/s²."""
    lat = math.radians(lat_deg)
    s2 = math.sin(lat) ** 2
    g = 9.7803253359 * (1 + 0.00193185265241 * s2) / math.sqrt(1 - 0.00669437999013 * s2)
    g -= 3.086e-6 * height_m                                   # free-air, enough at 600 m
    omega = 7.292115e-5
    C_nb = _dcm_body_to_ned(*np.radians(euler_deg))
    f_b = C_nb.T @ np.array([0.0, 0.0, -g])
    w_b = C_nb.T @ np.array([omega * math.cos(lat), 0.0, -omega * math.sin(lat)])
    n = int(round(seconds * rate_hz))
    rng = run_streams(seed, 0)["imu"]
    gyro = w_b + np.asarray(drift_dph) * math.pi / 180 / 3600 + rng.standard_normal((n, 3)) * gyro_sigma_dph * (
        math.pi / 180 / 3600)
    accel = f_b + np.asarray(bias_mg) * 9.80665e-3 + rng.standard_normal((n, 3)) * accel_sigma_mg * 9.80665e-3
    t = np.arange(1, n + 1) / rate_hz
    np.savetxt(path, np.column_stack([t, gyro / (math.pi / 180 / 3600), accel]), delimiter=",", fmt="%.17g",
               header="time_s,gyro_x_dph,gyro_y_dph,gyro_z_dph,accel_x_mps2,accel_y_mps2,accel_z_mps2", comments="")


def test_an_independent_static_recording_aligns_inside_3_sigma_with_the_covariance_sigma(tmp_path):
    euler = (1.5, -2.0, 137.0)
    duration = 300.0
    sc = {"name": "bench", "site": {"latitude_deg": -23.2, "longitude_deg": -45.86, "height_m": 600.0},
          "imu": {"gyro_noise_dph": 0.01, "accel_noise_mg": 0.05, "gyro_drift_dph": 0.0, "accel_bias_mg": 0.0},
          "filter": {"p0": {"velocity_mps": 1e-3, "misalignment_deg": 0.1, "accel_bias_mg": 1.0,
                            "gyro_drift_dph": 0.01}},
          "duration_s": duration, "output": {"record_every": 25}}
    cfg = tmp_path / "bench.yaml"
    # the scenario's attitude is the truth for `align covariance` (process uses TRIAD's)
    cfg.write_text(yaml.safe_dump({**sc, "attitude": dict(zip(("roll_deg", "pitch_deg", "yaw_deg"), euler,
                                                              strict=True))}))
    # the biases: one draw from the P(0) the filter assumes (1 mg, 0.01 deg/h)
    rng = run_streams(4242, 1)["truth"]
    bias_mg, drift_dph = rng.standard_normal(3) * 1.0, rng.standard_normal(3) * 0.01
    log_path = tmp_path / "bench.csv"
    s = load_scenario(cfg)
    _independent_log(log_path, -23.2, 600.0, euler, s.ins.triad_window_s + duration, 100.0, 0.01, 0.05,
                     bias_mg, drift_dph, seed=4242)
    assert main(["process", str(log_path), "--scenario", str(cfg), "--out", str(tmp_path / "r.h5"), "-q"]) == 0
    assert main(["covariance", str(cfg), "--out", str(tmp_path / "cov.h5")]) == 0
    with h5py.File(tmp_path / "r.h5") as f, h5py.File(tmp_path / "cov.h5") as c:
        att, att_sig = f["runs/attitude_post"][0, -1], f["runs/attitude_sigma_post"][0, -1]
        sig = f["runs/sigma_post"][0, -1]
        est = f["runs/estimate_post"][0, -1]
        sig_cov = c["stats/sigma_post_mean"][-1]
        P_cov = c["stats/P_post_final"][...]
    err = (att - np.radians(euler) + math.pi) % (2 * math.pi) - math.pi
    assert np.all(np.abs(err) <= 3 * att_sig), (err / att_sig)
    # σ of ψ (the states) and of roll, pitch, heading against the covariance analysis at the true attitude
    np.testing.assert_allclose(sig[PSI], sig_cov[PSI], rtol=0.05)
    q_true = _quat_of(_dcm_body_to_ned(*np.radians(euler)))
    _, att_sig_cov = attitude_estimate(q_true, np.zeros(3), P_cov[PSI, PSI])
    np.testing.assert_allclose(att_sig, att_sig_cov, rtol=0.05)
    # the observable sensor errors: their estimates within 3σ of what the simulator put in
    true_sensor = np.concatenate([bias_mg * units.MILLI_G, drift_dph * units.DEG_PER_HOUR])
    sensor = np.r_[BIAS, DRIFT]
    e = est[sensor] - true_sensor
    assert np.all(np.abs(e) <= 3 * sig[sensor]), e / sig[sensor]


def _quat_of(C):
    from insalign.core.rotations import quat_from_C

    return quat_from_C(C)


# --- motion ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["imu.h5", "imu.csv"])
def test_scale_factor_states_with_a_recording(export, name):
    """``--set filter.estimate_scale_factors=true``: a recording knows no turn-on values apart from
    its scale factors; with a truth the bias states' truth is the effective constant and the
    scale factors' truth 0 (the same sensed values at rest)."""
    d, cfg, s = export
    out = d / f"sf-{name}.h5"
    assert main(["process", str(d / name), "--scenario", str(cfg), "--set", "filter.estimate_scale_factors=true",
                 "--out", str(out), "-q"]) == 0
    with h5py.File(out) as f:
        names = [str(n) for n in f.attrs["state_names"]]
        assert len(names) == 18 and f.attrs["has_truth"] == (name == "imu.h5")
        if name == "imu.h5":
            truth = f["runs/truth"][0]
            np.testing.assert_array_equal(truth[:, 12:18], 0.0)
            assert f.attrs["filter_kind"] == "lkf"                 # no calibration taken off the truth
            with h5py.File(d / "imu.h5") as g:
                bias = g["truth/accel_bias_mps2"][...]
            np.testing.assert_array_equal(truth[:, BIAS], np.broadcast_to(bias, (len(truth), 3)))
            # the groups beyond the 12 states are drawn in their own units, with mathtext labels
            assert main(["plot", str(out), "--out", str(d / "sf-fig"), "--format", "png"]) == 0
            drawn = {q.stem.split("_", 1)[1] for q in (d / "sf-fig").glob("*.png")}
            assert {"accel_scale", "gyro_scale", "innovations"} <= drawn


def test_a_vehicle_that_moved_is_reported_with_the_time_span(export, capsys):
    d, cfg, s = export
    log = read_log(d / "imu.h5")
    T = 1.0 / s.imu.rate_hz
    # a push at t = 25 s: 0.5 s at 0.02 m/s² (2 mg) along body x, then 0.5 s back (5 mm of travel)
    j0 = int(round(25.0 / T))
    k = int(round(0.5 / T))
    log.dv_mps[j0:j0 + k, 0] += 0.02 * T
    log.dv_mps[j0 + k:j0 + 2 * k, 0] -= 0.02 * T
    out = process(log, s, d / "moved.h5")
    assert len(out.warnings) == 1, out.warnings
    spans = [tuple(map(float, w.split("between t = ")[1].split(" s (log")[0].split(" s and "))) for w in out.warnings]
    t0, t1 = spans[0]
    assert t0 <= 25.0 + 1.0 and t1 >= 25.0 and t1 - t0 < 3 * 10.0, spans
    assert main(["summary", str(d / "moved.h5")]) == 0
    assert "moved: t = " in capsys.readouterr().out


def test_static_innovations_pass_their_chi2_bound_and_a_shifted_one_fails():
    """The test statistics themselves: white N(0, 1) innovations stay under the bound (no span), a
    window of σ-sized offsets does not; the whole-log mean (ν/σ)² is inside its χ² band."""
    rng = run_streams(5, 0)["imu"]
    K, m = 3001, 3
    t = np.arange(K) * 0.2
    nu = rng.standard_normal((K, m))
    nu[0] = np.nan
    sig = np.ones((K, m))
    assert moved_spans(t, nu, sig) == []
    res = innovation_test(nu, sig, level=0.999)
    assert res["band"][0] <= res["mean_nis"] <= res["band"][1]
    lo, hi = chi2.ppf([0.0005, 0.9995], (K - 1) * m) / ((K - 1) * m)
    assert res["band"] == pytest.approx([lo, hi])
    nu[1000:1050] += 2.0
    spans = moved_spans(t, nu, sig)
    assert len(spans) == 1 and spans[0][0] <= t[1050] and spans[0][1] >= t[1000]


def test_align_plot_of_a_recording_draws_estimates_and_innovations(export, tmp_path):
    d, cfg, s = export
    target = tmp_path / "r.h5"
    assert main(["process", str(d / "imu.csv"), "--scenario", str(cfg), "--out", str(target), "-q"]) == 0
    assert main(["plot", str(target), "--out", str(tmp_path / "fig"), "--format", "png"]) == 0
    names = sorted(p.name for p in (tmp_path / "fig").iterdir())
    assert names == sorted(f"rec_{g}.png" for g in ("velocity", "misalignment", "accel_bias", "gyro_drift",
                                                      "innovations"))
    assert main(["summary", str(target), "--json"]) == 0


def test_an_hdf5_log_with_the_documented_datasets_needs_no_format_attribute(export, tmp_path):
    """Only imu/time_s, imu/dtheta_rad, imu/dv_mps (no attributes, no truth): read as the export's increments."""
    d, cfg, s = export
    bare = tmp_path / "bare.h5"
    with h5py.File(d / "imu.h5") as src, h5py.File(bare, "w") as dst:
        for name in ("time_s", "dtheta_rad", "dv_mps"):
            dst[f"imu/{name}"] = src[f"imu/{name}"][...]
    full, log = read_log(d / "imu.h5"), read_log(bare)
    assert log.truth is None and log.site is None and log.kind == "hdf5"
    np.testing.assert_array_equal(log.dtheta_rad, full.dtheta_rad)
    np.testing.assert_array_equal(log.dv_mps, full.dv_mps)
    assert main(["process", str(bare), "--scenario", str(cfg), "--out", str(tmp_path / "r.h5"), "-q"]) == 0
