"""``motion.kind: poses``: a hand-placed pose sequence simulated by ``align imu`` (issue 35). The hand
rotations end exactly on the next pose, sense |g| throughout and integrate to the pose-to-pose
rotation; the poses' up directions cover the sphere (every axis near up and near down); the
sequence is one per seed; and the acceptance check through the console script: ``align imu`` of
the shipped hand-poses-mems scenario (raw counts, ±5 % scale errors, 1–2° misalignments) →
``align calibrate`` → every pose senses |f| = g within 3σ of its mean, the rotations integrated
from the calibrated gyros match the accelerometers' within 0.1°, and the terms lie within their
σ bands of the export's truth."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy import stats

from insalign.core import units
from insalign.core.rotations import rotvec_from_C
from insalign.physics.motion import PosesSpec, cover_sphere, poses_profile, sensed_rates
from insalign.physics.pose_log import random_attitudes
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs/calibration/hand-poses-mems.yaml"
ALIGN = str(Path(sys.executable).with_name("align"))
#: family-wise probability that a correct implementation fails one of a test's statistical checks
ALPHA = 0.01


def test_a_hand_rotation_ends_on_the_next_pose_and_integrates_to_it():
    """Without Earth rate the gyro's mean rates of a rotation sum to Θ u exactly (a fixed axis: no
    coning), the attitude at its end is the next pose, |f| = g in every sample, and the rate is 0
    at both ends (the first and last sample's mean rate is O(T²) of the peak)."""
    T, g = 0.01, 9.8
    first = random_attitudes(1, np.random.default_rng(1))[0]
    prof = poses_profile(PosesSpec(6, (1.0, 2.0), 1.5), first, 7, T)
    r = sensed_rates(prof, 0, prof.n_steps, T, np.zeros(3), np.array([0.0, 0.0, g]))
    # |f| = g to rounding: the attitude is composed over the profile's hundreds of steps, so allow
    # ~ n_steps ulp of g (1.5e-12 = 700 ulp seen on a 1724-step profile)
    assert np.allclose(np.linalg.norm(r[:, 3:6], axis=1), g, rtol=0, atol=prof.n_steps * np.spacing(g))
    rotations = [s for s in prof.segments if s.rate_rps != 0]
    assert len(rotations) == 5 and all(s.smooth for s in rotations)
    for s, C_next in zip(rotations, prof.positions[1:], strict=True):
        phi = r[s.start_step:s.end_step, 0:3].sum(axis=0) * T
        assert np.allclose(phi, rotvec_from_C(s.C_start.T @ C_next), rtol=0, atol=1e-12)
        assert np.allclose(prof.attitude(s.end_step * T - 1e-12), C_next, rtol=0, atol=1e-9)
        peak = 2.0 * np.linalg.norm(phi) / (s.n_steps * T)          # θ̇ max = 2Θ / D
        ends = np.linalg.norm(r[[s.start_step, s.end_step - 1], 0:3], axis=1)
        assert np.all(ends < peak * (2 * np.pi * T / (s.n_steps * T)) ** 2)


@pytest.mark.parametrize("n", [6, 29, 100])
def test_the_poses_cover_the_sphere_every_axis_near_up_and_down(n):
    """The up directions are a turned Fibonacci lattice: its covering radius is ≈ 2.73/√n rad
    (n ≥ 5), so each body axis is within 2.8/√n of up and of down in some pose, whatever the draw."""
    worst = np.cos(2.8 / np.sqrt(n))
    for seed in range(20):
        up = np.einsum("kji,j->ki", cover_sphere(n, np.random.default_rng(seed)), [0.0, 0.0, -1.0])
        assert np.all(up.max(axis=0) >= worst) and np.all(up.min(axis=0) <= -worst)


def test_the_sequence_is_one_per_seed_and_gives_the_scenario_its_length():
    s = load_scenario(SCENARIO)
    p = make_plan(s)
    assert p.motion.n_steps * p.step_dt_s == pytest.approx(s.duration_s, abs=1e-9)
    assert np.allclose(p.motion.positions[0], p.C_body_from_ned.T)      # the first pose: the attitude
    again = make_plan(load_scenario(SCENARIO))
    assert all(np.array_equal(a, b) for a, b in zip(p.motion.positions, again.motion.positions, strict=True))
    other = make_plan(load_scenario(SCENARIO, {"monte_carlo.seed": 36}))
    assert not np.allclose(other.motion.positions[1], p.motion.positions[1])
    dwell = [sg.n_steps * p.step_dt_s for sg in p.motion.segments if sg.rate_rps == 0]
    lo, hi = s.motion.poses.dwell_range_s
    assert len(dwell) == 30 and min(dwell) >= lo - p.step_dt_s / 2 and max(dwell) <= hi + p.step_dt_s / 2


def test_align_imu_of_hand_poses_then_align_calibrate(tmp_path):
    log = tmp_path / "poses.h5"
    r = subprocess.run([ALIGN, "imu", str(SCENARIO), "-o", str(log)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    with h5py.File(log) as f:
        T = f.attrs["dt_s"]
        counts = f["imu/dtheta_rad"][...] / (0.01 * units.DEG * T), f["imu/dv_mps"][...] / (units.MILLI_G * T)
        t = {k: f["truth"][k][...] for k in ("accel_scale_factor", "accel_misalignment", "accel_turn_on_bias_mps2",
                                             "gyro_scale_factor", "gyro_misalignment", "gyro_turn_on_bias_rps")}
    for c in counts:                                                   # raw counts: whole numbers
        assert np.allclose(c, np.round(c), rtol=0, atol=1e-6)
    cal_file = tmp_path / "cal.yaml"
    r = subprocess.run([ALIGN, "calibrate", str(log), "--calibration-out", str(cal_file)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "30 static poses" in r.stdout and "29 rotations" in r.stdout
    m = re.search(r"every pose's \|f\| − g within ([\d.]+) σ of its mean.*within ([\d.e+-]+)° of the accel", r.stdout)
    assert m, r.stdout
    assert float(m.group(1)) <= 3.0 and float(m.group(2)) < 0.1

    from insalign.analysis.static_poses import read_calibration

    cal = read_calibration(cal_file)
    pairs = [("accel_scale", "accel_scale_factor"), ("accel_misalignment", "accel_misalignment"),
             ("accel_bias", "accel_turn_on_bias_mps2"), ("gyro_scale", "gyro_scale_factor"),
             ("gyro_misalignment", "gyro_misalignment"), ("gyro_bias", "gyro_turn_on_bias_rps")]
    z = stats.norm.ppf(1 - ALPHA / (2 * 21))                          # 21 terms, family-wise ALPHA
    for attr, key in pairs:
        e = getattr(cal, attr) - t[key]
        assert np.all(np.abs(e) <= z * cal.sigma[attr]), (attr, e / cal.sigma[attr])


# --------------------------------------------------------------------------------------------- named slews

ABSOLUTE = [(0, 0, 0), (90, 0, 0), (0, 0, 0), (0, 60, 0), (0, -60, 0), (0, 0, 0), (0, 0, 120), (0, 0, 220)]
#: the same turns named: each a rotation about one body axis (3-2-1: x turns roll; y, at roll 0, pitch;
#: z, at roll and pitch 0, yaw)
NAMED = [("x", 90), ("x", -90), ("y", 60), ("y", -120), ("y", 60), ("z", 120), ("z", 100)]


def _turntable(positions):
    from insalign.scenario.config import scenario_from_dict

    return make_plan(scenario_from_dict({"name": "t", "monte_carlo": {"runs": 1},
                                         "motion": {"kind": "positions", "positions": positions}}))


def test_a_named_slew_gives_the_profile_of_its_absolute_angles():
    """Where both forms apply (every turn below 180° about one body axis), the same segments:
    lengths, start attitudes, axes and rates to rounding, and the same sensed rates."""
    absolute = [{"roll_deg": r, "pitch_deg": p, "yaw_deg": y, "dwell_s": 2.0} for r, p, y in ABSOLUTE]
    named = [absolute[0]] + [{"slew": {"axis": a, "angle_deg": d}, "dwell_s": 2.0} for a, d in NAMED]
    pa, pn = _turntable(absolute), _turntable(named)
    assert pa.n_steps == pn.n_steps and len(pa.motion.segments) == len(pn.motion.segments) == 15
    for a, b in zip(pa.motion.segments, pn.motion.segments, strict=True):
        assert (a.start_step, a.n_steps) == (b.start_step, b.n_steps)
        assert np.allclose(a.C_start, b.C_start, rtol=0, atol=1e-12) and np.allclose(a.axis_body, b.axis_body,
                                                                                    rtol=0, atol=1e-12)
        assert a.rate_rps == pytest.approx(b.rate_rps, rel=1e-12)
    n = pa.n_steps * pa.n_sub
    args = (pa.imu_dt_s, pa.earth_rate_ned_rps, pa.gravity_ned)
    assert np.allclose(sensed_rates(pa.motion, 0, n, *args), sensed_rates(pn.motion, 0, n, *args), rtol=0, atol=1e-12)
    # mixed: a slew with the angles it reaches is accepted and changes nothing
    mixed = [absolute[0], {**absolute[1], "slew": {"axis": "x", "angle_deg": 90}}] + absolute[2:]
    assert _turntable(mixed).motion.segments[1].rate_rps == pytest.approx(pa.motion.segments[1].rate_rps, rel=1e-12)


def test_a_named_full_turn_is_turned_and_sensed():
    """A 360° slew about z, which the absolute form cannot name (no rotation between equal
    attitudes): the gyro's mean rates integrate to 2π about z plus the Earth rate."""
    first = {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0, "dwell_s": 2.0}
    p = _turntable([first, {"slew": {"axis": "z", "angle_deg": 360.0}, "dwell_s": 2.0}])
    turn = p.motion.segments[1]
    assert turn.n_steps * p.step_dt_s == pytest.approx(36.0) and np.allclose(p.motion.positions[1], np.eye(3))
    n0, n = turn.start_step * p.n_sub, turn.n_steps * p.n_sub
    w = sensed_rates(p.motion, n0, n, p.imu_dt_s, np.zeros(3), p.gravity_ned)[:, 0:3]
    assert np.allclose(w.sum(axis=0) * p.imu_dt_s, [0.0, 0.0, 2 * np.pi], rtol=0, atol=1e-12)
