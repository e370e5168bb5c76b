"""The truth of a moving-base log (issue 34): ``align imu`` of a swaying ship stores the attitude
and IMU velocity history, and ``align process`` of it compares each record's estimate with the
attitude at that record's time — through the engine's one truth path, ``ImuSource.true_motion``
(the simulator's motion in a Monte Carlo run, the stored history for a recording).

Before, the export held only the mean attitude: a 5° roll sway read as a roll error of
hundreds of σ. The scenario is the shipped ``sway-inertial`` (5°/3°/2° roll/pitch/yaw sway, IMU
2.3 m from the centre) with two changes the test needs: a 120 s coarse window and a 200 s log
(consistent at 120 s, docs/base-motion.md; the shipped 300 s window needs a longer log), and the
centre's surge/sway/heave at zero — the filter has no model of the centre's own velocity (only the
lever arm's, from the gyros), and with it R from the record is not honest (issue 34: several σ of
heading over 300 s of fine alignment), which is another question than the truth this file pins.
"""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest
from scipy.stats import norm

from insalign.core.rotations import C_from_quat, euler_from_C_ned_from_body
from insalign.core.seeds import run_streams
from insalign.core.states import PSI
from insalign.io.log_source import RecordedImu
from insalign.io.logs import read_log
from insalign.physics.imu import make_simulator
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan

from .bad_inputs import run_align
from .conftest import ROOT

SWAY = ROOT / "configs" / "assignment" / "sway-inertial.yaml"
DEFAULT = ROOT / "configs" / "default.yaml"
LOG_S = 200.0
#: the export's and the processing's keys (the processing drops the simulated motion it refuses)
EXPORT = {"ins.coarse_window_s": 120.0, "motion.sway.linear_amplitude_m": [0.0, 0.0, 0.0]}
PROCESS = {"ins.coarse_window_s": 120.0, "motion.sway": None}
#: family-wise false-alarm probability of the attitude checks; m = 6 two-sided tests (roll, pitch,
#: heading of the summary and ψ_N, ψ_E, ψ_D of the file) share it (Bonferroni): |e/σ| < 3.14
ALPHA = 0.01
N_TESTS = 6
BOUND = float(norm.ppf(1.0 - ALPHA / (2 * N_TESTS)))


def _sets(over: dict) -> list[str]:
    out = []
    for k, v in over.items():
        out += ["--set", f"{k}={'null' if v is None else json.dumps(v)}"]
    return out


def _ok(p) -> None:
    assert p.returncode == 0, p.stderr


@pytest.fixture(scope="module")
def sway(tmp_path_factory):
    """``align imu`` of the sway for LOG_S, then ``align process`` of its HDF5 and ``align summary --json``."""
    d = tmp_path_factory.mktemp("sway")
    _ok(run_align(["imu", str(SWAY), "--duration-s", f"{LOG_S:g}", "--out", "sway.h5", *_sets(EXPORT)], d))
    _ok(run_align(["process", "sway.h5", "--scenario", str(SWAY), "--out", "sway.aligned.h5", "-q",
                   *_sets(PROCESS)], d))
    p = run_align(["summary", "sway.aligned.h5", "--json"], d)
    _ok(p)
    return d, json.loads(p.stdout)


def test_a_swaying_log_is_compared_with_the_attitude_of_each_record(sway):
    d, summary = sway
    assert summary["attitude_trust"] != "inconsistent"
    att = summary["attitude"]
    ratios = {k: att[k]["error_arcmin"] / att[k]["sigma_arcmin"] for k in ("roll", "pitch", "heading")}
    assert all(abs(r) < BOUND for r in ratios.values()), (ratios, BOUND)
    with h5py.File(d / "sway.aligned.h5") as f:
        e, s = f["runs/error_post"][0, -1, PSI], f["runs/sigma_post"][0, -1, PSI]
        assert np.all(np.abs(e / s) < BOUND), (e / s, BOUND)
        assert f.attrs["true_attitude_time_s"] == pytest.approx(f["time_s"][-1])
        true_final = np.radians([f.attrs[f"true_{k}_deg"] for k in ("roll", "pitch", "yaw")])
    # a test the mean attitude fails: at the last record the sway is far outside the σ (the old
    # comparison, against the mean, read it as the error: 702σ of roll on the shipped scenario)
    with h5py.File(d / "sway.h5") as f:
        mean = np.radians([f["truth"].attrs[k] for k in ("roll_deg", "pitch_deg", "yaw_deg")])
    sway_sigma = np.abs(true_final - mean)[:2] / (np.array([att["roll"]["sigma_deg"], att["pitch"]["sigma_deg"]])
                                                  * math.pi / 180)
    assert np.max(sway_sigma) > 30 * BOUND, sway_sigma


def test_the_stored_history_is_the_simulators_truth(sway):
    """The file's history is the simulator's ``true_motion`` of the same seed and run at the end of
    every sample, and the recorded source hands the processing the same truth as the simulator
    hands a Monte Carlo run at every record of the processing's plan."""
    d, _ = sway
    with h5py.File(d / "sway.h5") as f:
        t_s = f["imu/time_s"][...]
        q = f["truth/q_ned_from_body_history"][...]
        v = f["truth/velocity_ned_history_mps"][...]
        assert f["truth"].attrs["moving"]
        seed, run = int(f.attrs["seed"]), int(f.attrs["run"])
    plan = make_plan(load_scenario(SWAY, EXPORT))
    imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, [run_streams(seed, run)])
    q_sim, v_sim = imu.true_motion(t_s - plan.n_coarse * plan.imu_dt_s)
    np.testing.assert_allclose(q, q_sim[0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(v, v_sim[0], rtol=0, atol=1e-15)
    # physical: the roll sways by its amplitude (5°) about the mean, the quaternions are unit
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-14)
    roll = euler_from_C_ned_from_body(C_from_quat(q))[:, 0] - math.radians(plan.scenario.attitude.roll_deg)
    assert math.radians(4.99) < np.max(np.abs(roll)) <= math.radians(5.0) + 1e-12
    # the recording's truth at the processing's records = the simulator's at the same times
    log = read_log(d / "sway.h5")
    pplan = make_plan(load_scenario(SWAY, {**EXPORT, "duration_s": LOG_S - 120.0}))
    times = pplan.time_s
    q_rec, v_rec = RecordedImu(log, pplan.imu_dt_s, pplan.n_coarse).true_motion(times)
    sim = make_simulator(pplan.imu_site, pplan.imu_truth, pplan.sensor_spec, [run_streams(seed, run)])
    q_mc, v_mc = sim.true_motion(times)
    np.testing.assert_allclose(q_rec, q_mc, rtol=0, atol=1e-15)
    np.testing.assert_allclose(v_rec, v_mc, rtol=0, atol=1e-15)


def test_a_still_log_keeps_its_single_truth(tmp_path):
    """A static export has no history: the recorded source gives no motion, the result's truth is
    the scenario's attitude (as before)."""
    _ok(run_align(["imu", str(DEFAULT), "--duration-s", "40", "--out", "still.h5"], tmp_path))
    with h5py.File(tmp_path / "still.h5") as f:
        assert not f["truth"].attrs["moving"]
        assert "q_ned_from_body_history" not in f["truth"] and "velocity_ned_history_mps" not in f["truth"]
    log = read_log(tmp_path / "still.h5")
    assert log.truth.q_history is None
    assert RecordedImu(log, 0.01, 1000).true_motion(np.array([0.0, 1.0])) is None
    _ok(run_align(["process", "still.h5", "--scenario", str(DEFAULT), "--out", "still.aligned.h5", "-q"], tmp_path))
    s = load_scenario(DEFAULT)
    with h5py.File(tmp_path / "still.aligned.h5") as f:
        assert "true_attitude_time_s" not in f.attrs
        for k in ("roll", "pitch", "yaw"):
            assert f.attrs[f"true_{k}_deg"] == pytest.approx(getattr(s.attitude, f"{k}_deg"), rel=1e-14, abs=1e-14)
