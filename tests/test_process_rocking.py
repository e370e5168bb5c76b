"""``align process`` on a rocking parked vehicle (issue 24), through the console script: the
inertial-frame alignment gives an attitude inside its printed 3σ; TRIAD on the same log is
flagged, not printed as a clean table."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml

from insalign.core.rotations import euler_from_C_ned_from_body
from insalign.core.seeds import run_streams
from insalign.physics.imu import make_simulator
from insalign.scenario.plan import make_plan

from .bad_inputs import run_align
from .conftest import make_scenario

SITE = {"latitude_deg": 34.0, "longitude_deg": 0.0, "height_m": 0.0}
NAV = {"gyro_drift_dph": 0.0, "accel_bias_mg": 0.0, "gyro_drift_sigma_dph": 0.01, "accel_bias_sigma_mg": 0.1}
WINDOW_S, LOG_S = 300.0, 300.0


@pytest.fixture(scope="module")
def rocking_log(tmp_path_factory):
    """A simulated log of a parked vehicle rocking at 0.05 °/s RMS (0.05–0.5 Hz), the IMU 1.2 m
    above the roll centre (a lever arm the processing is not told), navigation grade; the true
    attitude at the log's end. Generated (no public parked-vehicle log with a licence that lets us
    ship it was found; the simulator's increments are the exact integrals of the motion)."""
    d = tmp_path_factory.mktemp("rocking")
    s = make_scenario(site=SITE, imu=NAV, ins={"alignment": "inertial_frame", "coarse_window_s": WINDOW_S},
                      motion={"disturbance": {"angular_rate_dps": 0.05, "bandwidth_hz": 0.5},
                              "lever_arm_m": [0.3, 0.0, -1.2]},
                      duration_s=LOG_S, monte_carlo={"runs": 1, "seed": 7})
    plan = make_plan(s)
    n = plan.n_coarse + plan.n_sub * plan.n_steps
    imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, [run_streams(7, 0)], total_samples=n)
    a, f = imu.increments(n)
    T = plan.imu_dt_s
    np.savetxt(d / "parked.csv", np.column_stack([np.arange(1, n + 1) * T, a[0] / T, f[0] / T]), delimiter=",",
               fmt="%.17g", comments="", header="time_s,gyro_x_rps,gyro_y_rps,gyro_z_rps,accel_x_mps2,accel_y_mps2,"
                                                "accel_z_mps2")
    C = imu.base_motion.attitude(np.array([LOG_S]))[0, 0]
    true = np.degrees(euler_from_C_ned_from_body(C))
    scen = {"name": "parked", "site": {**SITE, "date": "2026-12-01"},
            "imu": {"rate_hz": 100, "gyro_noise_dph": 0.01, "accel_noise_mg": 0.05, **NAV},
            "ins": {"alignment": "inertial_frame", "coarse_window_s": WINDOW_S},
            "filter": {"p0": {"from": "coarse", "accel_bias_mg": 0.1, "gyro_drift_dph": 0.01}}}
    (d / "parked.yaml").write_text(yaml.safe_dump(scen))
    return d, true


def flat(text: str) -> str:
    """The text with its line wrapping undone (rich wraps table titles)."""
    return " ".join(text.split())


def attitude_and_sigma(path):
    with h5py.File(path) as f:
        att = np.degrees(f["runs/attitude_post"][0, -1])
        sig = np.degrees(f["runs/attitude_sigma_post"][0, -1])
        return att, sig, str(f.attrs["attitude_trust"])


def test_inertial_frame_attitude_is_inside_its_printed_3_sigma(rocking_log):
    d, true = rocking_log
    r = run_align(["process", "parked.csv", "--scenario", "parked.yaml", "--out", "a.h5"], d)
    assert r.returncode == 0, r.stderr
    att, sig, trust = attitude_and_sigma(d / "a.h5")
    err = att - true
    err[2] = (err[2] + 180.0) % 360.0 - 180.0
    assert np.all(np.abs(err) <= 3 * sig), (err, sig)
    # the rocking is in the innovations: R comes from the record, and the output says so
    assert trust == "R from the record"
    assert "R was estimated from the record" in r.stderr and "R estimated from the record" in flat(r.stdout)
    # and the answer is a navigation engineer's: tilt within 0.02°, heading within 0.15°
    assert np.all(np.abs(err[0:2]) < 0.02) and abs(err[2]) < 0.15


def test_triad_on_the_same_log_is_realigned_in_the_inertial_frame(rocking_log):
    """TRIAD over 10 s of rocking starts the filter far off: its result does not fit, so the log is
    aligned again in the inertial frame, and the warning says so; the answer is that one's."""
    d, true = rocking_log
    r = run_align(["process", "parked.csv", "--scenario", "parked.yaml", "--out", "t.h5", "--set",
                   "ins.alignment=triad", "--set", "filter.p0.from=triad"], d)
    assert r.returncode == 0, r.stderr
    assert "aligned again with ins.alignment: inertial_frame" in flat(r.stderr)
    att, sig, trust = attitude_and_sigma(d / "t.h5")
    err = att - true
    err[2] = (err[2] + 180.0) % 360.0 - 180.0
    assert trust == "R from the record" and np.all(np.abs(err) <= 3 * sig), (err, sig)


def test_triad_without_room_for_the_inertial_frame_is_flagged(rocking_log):
    """When the log is too short for the inertial-frame window, TRIAD's result stays — marked
    inconsistent where the attitude is printed, in the JSON, with the fix named."""
    d, true = rocking_log
    r = run_align(["process", "parked.csv", "--scenario", "parked.yaml", "--out", "u.h5", "--set",
                   "ins.alignment=triad", "--set", "filter.p0.from=triad", "--set", "ins.coarse_window_s=1200"], d)
    assert r.returncode == 0, r.stderr
    att, sig, trust = attitude_and_sigma(d / "u.h5")
    err = att - true
    err[2] = (err[2] + 180.0) % 360.0 - 180.0
    # honest: either the attitude is inside its printed 3σ, or the result says it is not
    assert trust == "inconsistent" or np.all(np.abs(err) <= 3 * sig)
    assert not np.all(np.abs(err) <= 3 * sig)             # on this log TRIAD is degrees off (the rocking)
    assert trust == "inconsistent"
    assert "NOT CONSISTENT" in flat(r.stdout)
    assert "inertial_frame" in r.stderr
    summary = run_align(["summary", "u.h5", "--json"], d)
    assert summary.returncode == 0, summary.stderr
    assert json.loads(summary.stdout)["attitude_trust"] == "inconsistent"


@pytest.mark.parametrize("window_s", [None, 120.0], ids=["whole-log", "first-120s-window"])
def test_the_default_alignment_sees_the_rocking_and_aligns_in_the_inertial_frame(rocking_log, window_s):
    """``ins.alignment`` left out (auto, the default): the data checks see the rocking in TRIAD's
    window (the gyros' wander about their mean) and the log is aligned in the inertial frame from
    the start — no TRIAD pass; the result is inside its printed 3σ and not marked inconsistent."""
    d, true = rocking_log
    scen = yaml.safe_load((d / "parked.yaml").read_text())
    scen["ins"] = {} if window_s is None else {"coarse_window_s": window_s}
    scen["filter"]["p0"]["from"] = "coarse"
    (d / "auto.yaml").write_text(yaml.safe_dump(scen))
    r = run_align(["process", "parked.csv", "--scenario", "auto.yaml", "--out", "auto.h5", "--force"], d)
    assert r.returncode == 0, r.stderr
    said = flat(r.stderr)
    assert "ins.alignment: auto: the gyros say the base turned" in said
    assert "aligned again" not in said                         # chosen first, not after a TRIAD pass
    att, sig, trust = attitude_and_sigma(d / "auto.h5")
    err = att - true
    err[2] = (err[2] + 180.0) % 360.0 - 180.0
    assert trust != "inconsistent" and np.all(np.abs(err) <= 3 * sig), (err, sig, trust)
    with h5py.File(d / "auto.h5") as f:
        stored = yaml.safe_load(f.attrs["config_yaml"])["ins"]
    assert stored["alignment"] == "inertial_frame" and stored["alignment_auto"] is True


def test_triad_window_motion_is_silent_on_a_still_log_and_names_the_rocking():
    """The motion check at its edges: a still log of the same IMU (white noise only) passes it in
    every one of 20 seeds (the 5σ bound: a false alarm is a ≪ 1e-3 event per log), the rocking
    fails it by orders of magnitude."""
    from insalign.io.log_checks import triad_window_motion
    from insalign.io.logs import ImuLog

    s = make_scenario(site=SITE, imu=NAV, duration_s=1.0, monte_carlo={"runs": 20, "seed": 3})
    plan = make_plan(s)
    n = plan.n_coarse
    imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, [run_streams(3, r) for r in range(20)],
                         total_samples=n)
    a, f = imu.increments(n)
    for r in range(20):
        log = ImuLog(path="still.h5", kind="hdf5", time_s=np.arange(1, n + 1) * plan.imu_dt_s, dtheta_rad=a[r],
                     dv_mps=f[r], columns="increments")
        assert triad_window_motion(log, plan) is None, r
    rock = make_scenario(site=SITE, imu=NAV, duration_s=1.0, monte_carlo={"runs": 1, "seed": 3},
                         ins={"alignment": "triad"},
                         motion={"disturbance": {"angular_rate_dps": 0.05, "bandwidth_hz": 0.5}})
    rp = make_plan(rock)
    ri = make_simulator(rp.imu_site, rp.imu_truth, rp.sensor_spec, [run_streams(3, 0)], total_samples=n)
    ra, rf = ri.increments(n)
    log = ImuLog(path="rock.h5", kind="hdf5", time_s=np.arange(1, n + 1) * plan.imu_dt_s, dtheta_rad=ra[0],
                 dv_mps=rf[0], columns="increments")
    said = triad_window_motion(log, plan)
    assert said is not None and "the base moves" in said
