"""``align calibrate``: IMU calibration from static poses joined by rotations (IMU-TK). Simulated
hand-placed MEMS logs with a known truth: the detection finds the poses, the calibrated poses sense
|g|, the rotations integrated from the calibrated gyros match the accelerometers', the estimates
lie inside bands derived from their own σ (χ²/F, family-wise), σ is honest over seeds, the
calibration file round-trips and ``align process --calibration`` applies it, and bad input gets
one line and exit 2 with nothing written."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from insalign.analysis import static_poses as sp
from insalign.core import units
from insalign.core.earth import normal_gravity
from insalign.core.errors import BadInputError
from insalign.core.rotations import C_from_rotvec
from insalign.io.logs import read_log
from insalign.physics import calibration as pc
from insalign.physics.pose_log import mems_truth, random_attitudes, simulate_pose_log, write_pose_csv

ALIGN = str(Path(sys.executable).with_name("align"))
#: family-wise probability that a correct calibration fails one of a test's statistical checks
ALPHA = 0.01
#: MEMS white noise: ARW 0.3 °/√h (rad/√s), VRW 0.1 (m/s)/√h ((m/s)/√s)
MEMS_NOISE = (0.3 * units.DEG / 60.0, 0.1 / 60.0)
#: raw counts: 0.01 °/s and 1 mg per count
COUNTS = (0.01 * units.DEG, units.MILLI_G)


def rng(*key) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([35, *key]))


def mems_log(seed: int, n_poses: int = 30, pose_s=(3.0, 10.0), rotation_s: float = 2.0):
    r = rng(seed)
    truth = mems_truth(r)                  # ±5 % scale factors, misalignments of 1–2°
    return simulate_pose_log(n_poses, pose_s, rotation_s, 100.0, truth, noise=MEMS_NOISE, seed=r, counts=COUNTS)


def nees(e: np.ndarray, P: np.ndarray) -> float:
    return float(e @ np.linalg.solve(P, e))


def run_align(*args, cwd=None, env=None):
    return subprocess.run([ALIGN, *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=300)


@pytest.fixture(scope="module")
def mems():
    log = mems_log(1)
    return log, sp.calibrate_log(log.rate_rps, log.specific_force_mps2, 0.01)


# --------------------------------------------------------------------------------------------- the model

def test_apply_inverts_the_model_k2_included():
    r = rng(0)
    cal = mems_truth(r)
    cal.accel_k2 = np.array([800.0, -500.0, 300.0]) * pc.UG_PER_G2
    w, f = r.normal(size=(50, 3)), r.normal(size=(50, 3)) * 9.8
    w2, f2 = pc.apply(cal, *pc.sense(cal, w, f))
    assert np.allclose(w2, w, rtol=0, atol=1e-14) and np.allclose(f2, f, rtol=0, atol=1e-11)


def test_the_accelerometer_matrix_is_lower_triangular_and_the_gyro_matrix_full():
    cal = mems_truth(rng(2))
    assert np.all(cal.M_a[np.triu_indices(3, 1)] == 0) and np.all(cal.M_a[np.tril_indices(3, -1)] != 0)
    assert np.all(cal.M_g != 0)
    assert cal.M_a[1, 0] == cal.accel_misalignment[0] and cal.M_g[0, 1] == cal.gyro_misalignment[0]


# --------------------------------------------------------------------------------------------- (i) one log

def test_the_detection_finds_every_pose_inside_its_true_span(mems):
    log, res = mems
    found, true = res.segmentation.poses, log.poses
    assert len(found) == len(true)
    assert np.all(found[:, 0] >= true[:, 0]) and np.all(found[:, 1] <= true[:, 1])
    assert np.all(found[:, 1] - found[:, 0] >= 0.8 * (true[:, 1] - true[:, 0]))


def test_every_calibrated_pose_senses_g_within_3_sigma_of_its_mean(mems):
    _, res = mems
    assert np.all(np.abs(res.gravity_error_mps2) <= 3.0 * res.gravity_sigma_mps2)


def test_the_rotations_from_the_calibrated_gyros_match_the_accelerometers_within_0_1_deg(mems):
    _, res = mems
    assert len(res.rotation_error_rad) == 29
    assert np.degrees(res.rotation_error_rad.max()) < 0.1


def test_the_estimates_lie_inside_the_bands_of_their_own_sigma(mems):
    """NEES of each block against its two-sided band: with σ² scaled by the residuals' s² the NEES
    over p terms is p·F(p, dof) (exact for the linear accelerometer model); the three blocks
    share the family-wise ALPHA (Bonferroni)."""
    log, res = mems
    cal, t = res.calibration, log.truth
    blocks = [(cal.accel_vector[:9] - t.accel_vector[:9], cal.covariance["accel"], res.accel.dof),
              (cal.gyro_vector - t.gyro_vector, cal.covariance["gyro"], res.gyro.dof),
              (cal.gyro_bias - t.gyro_bias, cal.covariance["gyro_bias"], len(log.poses) - 1)]
    a = ALPHA / len(blocks)
    for e, P, dof in blocks:
        p = len(e)
        lo, hi = p * stats.f.ppf([a / 2, 1 - a / 2], p, dof)
        assert lo <= nees(e, P) <= hi, (nees(e, P), lo, hi)


def test_the_printed_sigma_are_those_of_the_calibration_file(mems, tmp_path):
    _, res = mems
    back = pc.from_yaml(pc.to_yaml(res.calibration))
    for attr, s in res.calibration.sigma.items():
        assert np.allclose(back.sigma[attr], s, rtol=1e-7, atol=0)
        assert np.allclose(getattr(back, attr), getattr(res.calibration, attr), rtol=1e-7, atol=1e-30)


# --------------------------------------------------------------------------------------------- (ii) seeds

def test_sigma_is_honest_over_seeds():
    """Over 20 seeds the accelerometer errors whitened by their covariance have the variance the
    estimated s² gives them: Σ NEES_k ~ Σ 9·F(9, dof_k), its 99 % band drawn by Monte Carlo (a
    numpy Generator); the gyro terms (covariance with the accelerometers' error propagated) the
    same, the two sharing ALPHA."""
    seeds = range(100, 120)
    na, ng, dof_a, dof_g = [], [], [], []
    for s in seeds:
        log = mems_log(s, n_poses=24, pose_s=(2.0, 4.0), rotation_s=1.5)
        res = sp.calibrate_log(log.rate_rps, log.specific_force_mps2, 0.01)
        na.append(nees(res.accel.x - log.truth.accel_vector[:9], res.accel.P))
        ng.append(nees(res.gyro.x - log.truth.gyro_vector, res.gyro.P))
        dof_a.append(res.accel.dof)
        dof_g.append(res.gyro.dof)
    draws = rng(99)
    for total, dofs in ((sum(na), dof_a), (sum(ng), dof_g)):
        ref = sum(9 * draws.f(9, d, 200_000) for d in dofs)
        lo, hi = np.quantile(ref, [ALPHA / 4, 1 - ALPHA / 4])
        assert lo <= total <= hi, (total, lo, hi)
    # the same as the variance of the normalised (whitened) errors e/σ, 180 of them
    assert 0.7 < sum(na) / (9 * len(seeds)) < 1.5


# --------------------------------------------------------------------------------------------- Earth rate

SITE_LAT = -23.2 * units.DEG


def tactical_log(seed: int):
    """A tactical-grade pose log at the default site, the Earth rate in its gyros: 300 ppm / 60″
    errors, 5 °/h gyro biases, ARW 0.05 °/√h, VRW 0.03 (m/s)/√h."""
    from insalign.core.earth import earth_rate_ned

    r = rng(50, seed)
    truth = pc.Calibration(accel_scale=r.normal(0, 3e-4, 3), accel_misalignment=r.normal(0, 60 * units.ARCSEC, 3),
                           accel_bias=r.normal(0, 1e-2, 3), gyro_scale=r.normal(0, 3e-4, 3),
                           gyro_misalignment=r.normal(0, 60 * units.ARCSEC, 6),
                           gyro_bias=r.normal(0, 5, 3) * units.DEG_PER_HOUR)
    g = normal_gravity(SITE_LAT, 600.0)
    log = simulate_pose_log(24, (4.0, 8.0), 1.5, 100.0, truth, noise=(0.05 * units.DEG / 60, 0.03 / 60), seed=r,
                            gravity_mps2=g, earth_rate_ned=earth_rate_ned(SITE_LAT))
    return log, g


def test_with_the_site_the_earth_rate_is_taken_out_of_the_gyro_bias():
    """The poses' mean rates hold the Earth rate's projection (≤ 15 °/h): with the latitude the fit
    sees its horizontal part (|(u, v)| = 1 within 4 σ), finds the first pose's heading, and the
    bias error is inside its F band with a σ near the white-noise limit; without it the bias σ
    (from the poses' scatter) is several times larger and still covers the error."""
    log, g = tactical_log(0)
    with_site = sp.calibrate_log(log.rate_rps, log.specific_force_mps2, 0.01, gravity_mps2=g, latitude_rad=SITE_LAT)
    er = with_site.earth_rate
    assert er.resolved and er.consistent and "Earth rate taken out" in with_site.notes[0]
    assert abs(np.hypot(*er.uv) - 1.0) < 4 * er.uv_sigma.max()
    C0 = log.C_ned_from_body[0]
    heading = np.arctan2(C0[1, 0], C0[0, 0])
    assert abs(np.angle(np.exp(1j * (er.heading_rad - heading)))) < 4 * er.uv_sigma.max()
    cal = with_site.calibration
    e = cal.gyro_bias - log.truth.gyro_bias
    lo, hi = 3 * stats.f.ppf([ALPHA / 4, 1 - ALPHA / 4], 3, 3 * len(log.poses) - 5)
    assert lo <= nees(e, cal.covariance["gyro_bias"]) <= hi
    e = cal.gyro_vector - log.truth.gyro_vector
    lo, hi = 9 * stats.f.ppf([ALPHA / 4, 1 - ALPHA / 4], 9, with_site.gyro.dof)
    assert lo <= nees(e, cal.covariance["gyro"]) <= hi
    assert np.degrees(with_site.rotation_error_rad.max()) < 0.01

    # a log without the Earth rate in its gyros, calibrated with a latitude: the fit sees no Earth rate
    mems = mems_log(9)
    wrong = sp.calibrate_log(mems.rate_rps, mems.specific_force_mps2, 0.01, latitude_rad=SITE_LAT)
    assert not wrong.earth_rate.consistent and "do not fit it" in wrong.notes[0]

    no_site = sp.calibrate_log(log.rate_rps, log.specific_force_mps2, 0.01, gravity_mps2=g)
    s0, s1 = no_site.calibration.sigma["gyro_bias"], cal.sigma["gyro_bias"]
    assert np.all(s0 > 4 * s1) and no_site.earth_rate is None
    assert np.all(np.abs(no_site.calibration.gyro_bias - log.truth.gyro_bias) < 4 * s0)


# --------------------------------------------------------------------------------------------- refusals

def test_rotations_about_one_axis_only_leave_the_gyro_terms_unobservable():
    r = rng(3)
    truth = mems_truth(r)
    C0 = random_attitudes(1, r)[0]
    att = np.array([C0 @ C_from_rotvec(np.array([a, 0.0, 0.0])) for a in np.radians(np.arange(0, 720, 37))])
    log = simulate_pose_log(len(att), (2.0, 3.0), 1.5, 100.0, truth, noise=MEMS_NOISE, seed=r, attitudes=att)
    up = np.einsum("kji,j->ki", att, [0.0, 0.0, -1.0])
    with pytest.raises(BadInputError, match="the gyro fit: .*not observable.*gyro scale factor y"):
        sp.fit_gyro(log.rate_rps, 0.01, log.poses, up, np.full(len(up), 1e-5))
    with pytest.raises(BadInputError, match="the accelerometer fit: .*not observable"):
        sp.calibrate_log(log.rate_rps, log.specific_force_mps2, 0.01)


def test_too_few_poses_are_refused_naming_the_count():
    log = mems_log(4, n_poses=6, pose_s=(2.0, 3.0))
    with pytest.raises(BadInputError, match="6 static pose.*needs at least 10"):
        sp.calibrate_log(log.rate_rps, log.specific_force_mps2, 0.01)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("gyro_bias_dph_sigma"), "gyro_bias_dph_sigma: missing"),
    (lambda d: d.update(accel_bias_mg=[1.0, 2.0]), "accel_bias_mg: 2 values, expected a list of 3"),
    (lambda d: d.update(accel_scale_factor_ppm=[1.0, float("nan"), 0.0]),
     "accel_scale_factor_ppm: nan is not a finite"),
    (lambda d: d["gyro_misalignment_arcsec"].pop("zy"), "gyro_misalignment_arcsec: expected a mapping with the keys"),
    (lambda d: d.update(accel_k2_ug_per_g2_sigma=[-1.0, 0.0, 0.0]), "accel_k2_ug_per_g2_sigma: a σ below 0"),
    (lambda d: d.update(format="kalibr"), "format: 'kalibr', expected 'insalign-calibration'"),
])
def test_a_bad_calibration_file_is_one_line_naming_the_key(edit, message):
    import yaml

    doc = yaml.safe_load(pc.to_yaml(mems_truth(rng(5))))
    edit(doc)
    with pytest.raises(BadInputError, match=message.replace("(", r"\(")) as err:
        pc.from_yaml(yaml.safe_dump(doc), "cal.yaml")
    assert str(err.value).startswith("cal.yaml: ") and "\n" not in str(err.value)


# --------------------------------------------------------------------------------------------- (iii), (iv) the CLI

def _static_log(tmp_path: Path) -> tuple[Path, Path, Path]:
    """A 30 s static log at the default site with scale errors of 7–9 % (beyond align process's
    5 % gravity check), its truth as a calibration file, and an industrial-MEMS scenario."""
    truth = pc.Calibration(accel_scale=np.array([0.08, 0.07, 0.09]), accel_bias=np.array([0.02, -0.01, 0.03]),
                           gyro_bias=np.array([0.3, -0.2, 0.1]) * units.DEG)
    g = normal_gravity(-23.2 * units.DEG, 600.0)
    log = simulate_pose_log(1, (30.0, 30.0), 1.0, 100.0, truth, noise=(1e-4, 2e-4), seed=rng(6), gravity_mps2=g)
    csv = write_pose_csv(tmp_path / "static.csv", log)
    cal = tmp_path / "truth.yaml"
    cal.write_text(pc.to_yaml(truth))
    scen = tmp_path / "s.yaml"
    scen.write_text(f"name: s\nbase: {Path(__file__).resolve().parents[1] / 'configs/imu/industrial-mems.yaml'}\n"
                    "duration_s: 16\nmonte_carlo: {runs: 1, n_jobs: 1}\n")
    return csv, cal, scen


def test_compensate_log_gives_g_and_no_rate_at_rest(tmp_path):
    csv, cal, _ = _static_log(tmp_path)
    log = read_log(csv)
    assert abs(np.linalg.norm(log.dv_mps.mean(axis=0)) / normal_gravity(-23.2 * units.DEG, 600.0) - 1) > 0.05
    sp.compensate_log(log, sp.read_calibration(cal))
    assert np.linalg.norm(log.dv_mps.mean(axis=0)) == pytest.approx(normal_gravity(-23.2 * units.DEG, 600.0),
                                                                    abs=1e-4)
    assert np.all(np.abs(log.dtheta_rad.mean(axis=0)) < 1e-4)


def test_calibrate_writes_a_file_that_round_trips_and_process_applies_it(tmp_path):
    log = mems_log(7, n_poses=24, pose_s=(2.0, 4.0), rotation_s=1.5)
    csv = write_pose_csv(tmp_path / "poses.csv", log)
    r = run_align("calibrate", csv, "--calibration-out", tmp_path / "cal.yaml")
    assert r.returncode == 0, r.stderr
    assert "gyro misalignment" in r.stdout and "arcsec" in r.stdout and "°/h" in r.stdout
    back = sp.read_calibration(tmp_path / "cal.yaml")
    res = sp.calibrate_log(log.rate_rps, log.specific_force_mps2, 0.01)
    assert np.allclose(back.accel_vector, res.calibration.accel_vector, rtol=1e-6, atol=1e-12)
    assert np.allclose(back.gyro_vector, res.calibration.gyro_vector, rtol=1e-6, atol=1e-12)
    assert back.provenance["log_sha256"] == hashlib.sha256(csv.read_bytes()).hexdigest()
    assert back.provenance["n_poses"] == 24 and back.provenance["log"] == "poses.csv"

    static, cal, scen = _static_log(tmp_path)
    tactical = write_pose_csv(tmp_path / "tactical.csv", tactical_log(1)[0])
    r = run_align("calibrate", tactical, "--scenario", scen, "-q")
    assert r.returncode == 0, r.stderr
    assert "note: " in r.stderr and "Earth rate taken out of the gyro bias" in r.stderr
    site = sp.read_calibration(tmp_path / "tactical.calibration.yaml").provenance["site"]
    assert site["latitude_deg"] == -23.2 and site["height_m"] == 600.0

    env = dict(os.environ, INSALIGN_ENGINE="reference")        # no compilation: seconds
    r = run_align("process", static, "--scenario", scen, "--out", tmp_path / "r0.h5", "-q", env=env)
    assert r.returncode == 2 and "mean |f|" in r.stderr and not (tmp_path / "r0.h5").exists()
    r = run_align("process", static, "--scenario", scen, "--calibration", cal, "--out", tmp_path / "r1.h5", "-q",
                  env=env)
    assert r.returncode == 0, r.stderr
    assert f"compensated with {cal}" in r.stdout and (tmp_path / "r1.h5").exists()


def _one_error_line(r) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr, r.stderr


def test_bad_input_through_the_console_script(tmp_path):
    one = write_pose_csv(tmp_path / "one.csv", mems_log(8, n_poses=1, pose_s=(20.0, 20.0)))
    r = run_align("calibrate", one)
    _one_error_line(r)
    assert "1 static pose" in r.stderr and not (tmp_path / "one.calibration.yaml").exists()

    static, cal, scen = _static_log(tmp_path)
    cal.write_text("\n".join(line for line in cal.read_text().splitlines() if not line.startswith("gyro_bias_dph:")))
    r = run_align("process", static, "--scenario", scen, "--calibration", cal, "--out", tmp_path / "r.h5")
    _one_error_line(r)
    assert "gyro_bias_dph: missing" in r.stderr and not (tmp_path / "r.h5").exists()

    before = hashlib.sha256(static.read_bytes()).hexdigest()
    for extra in ([], ["--force"]):
        r = run_align("calibrate", static, "--calibration-out", static, *extra)
        _one_error_line(r)
        assert "is also the IMU log" in r.stderr
    assert hashlib.sha256(static.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.csv", "s.yaml", "static.csv", "truth.yaml"]
