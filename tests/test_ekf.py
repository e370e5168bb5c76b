"""EKF with reset (assignment Part 2): reset algebra, calibration, comparison with the LKF."""

import numpy as np
import pytest

from insalign.core import units
from insalign.core.rotations import C_from_rotvec, quat_from_rotvec, quat_multiply
from insalign.engine.batch import run_batch
from insalign.physics.error_model import misalignment
from insalign.physics.strapdown import StrapdownINS
from insalign.scenario.plan import make_plan

from .conftest import make_scenario

QUIET_IMU = {"gyro_noise_dph": 0.0, "accel_noise_mg": 0.0}


def _ins_with_misalignment(psi):
    plan = make_plan(make_scenario())
    C_true = plan.C_body_from_ned.T
    C_ins = C_from_rotvec(-psi) @ C_true              # D_p^b with D_p^t = exp(−[ψ×])
    ins = StrapdownINS(C_ins[None], plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    assert misalignment(ins.C_ned_from_body, plan.q_ned_from_body)[0] == pytest.approx(psi, rel=1e-9)
    return plan, ins


@pytest.mark.parametrize("psi", [np.array([1e-3, 0, 0]), np.array([0, 0, 1e-3]),
                                 np.array([4e-4, -6e-4, 7e-4])])
def test_reset_with_true_misalignment_leaves_second_order(psi):
    psi = psi / np.linalg.norm(psi) * 1e-3
    plan, ins = _ins_with_misalignment(psi)
    ins.reset(misalignment_ned=psi[None])
    left = misalignment(ins.C_ned_from_body, plan.q_ned_from_body)[0]
    assert np.linalg.norm(left) <= 1e-3 * np.linalg.norm(psi)
    C = ins.C_ned_from_body[0]
    assert C @ C.T == pytest.approx(np.eye(3), abs=1e-15)       # stays orthonormal


def test_wrong_side_or_sign_reset_fails_the_same_test():
    psi = np.array([4e-4, -6e-4, 7e-4])
    # wrong sign on the navigation side: the error doubles
    plan, ins = _ins_with_misalignment(psi)
    ins.reset(misalignment_ned=-psi[None])
    left = misalignment(ins.C_ned_from_body, plan.q_ned_from_body)[0]
    assert left == pytest.approx(2 * psi, rel=1e-3)
    # NED correction applied on the body side (q ⊗ q(ψ̂)): not removed
    plan, ins = _ins_with_misalignment(psi)
    q = quat_multiply(ins.q_ned_from_body, quat_from_rotvec(psi[None]))
    left = misalignment(q, plan.q_ned_from_body)[0]
    assert np.linalg.norm(left) > 0.1 * np.linalg.norm(psi)


def _run(kind, runs=1, duration=600.0, **sections):
    f = {"kind": kind, **sections.pop("filter", {})}
    s = make_scenario(filter=f, duration_s=duration, monte_carlo={"runs": runs, "n_jobs": 1},
                      output={"record_every": 250}, **sections)
    plan = make_plan(s)
    return plan, run_batch(plan, np.arange(runs))


@pytest.mark.parametrize("velocity_reset", ["zupt", "estimate"])
def test_ekf_without_noise_holds_velocity_and_calibrates_the_observable_part(velocity_reset):
    plan, r = _run("ekf", imu=QUIET_IMU, filter={"velocity_reset": velocity_reset})
    _, lkf = _run("lkf", imu=QUIET_IMU)
    # closed loop: the INS velocity stays tiny; open loop it grows with the vertical bias
    assert np.abs(r.truth[0, :, 0:3]).max() < 1e-3
    assert np.abs(lkf.truth[0, -1, 2]) > 1.0
    C = plan.C_body_from_ned.T
    axis = plan.earth_rate_ned_rps / np.linalg.norm(plan.earth_rate_ned_rps)
    bias_D = (C @ r.calibration[0, -1, 0:3])[2]
    drift_axis = (C @ r.calibration[0, -1, 3:6]) @ axis
    true_bias_D = (C @ plan.accel_bias_body)[2]
    true_drift_axis = (C @ plan.gyro_drift_body) @ axis
    # the vertical bias is observable: calibrated to 1 % (it is 0.83 mg)
    assert bias_D == pytest.approx(true_bias_D, rel=0.01)
    # the drift along the Earth axis is observable, slowly: within 10 % after 10 min
    assert drift_axis == pytest.approx(true_drift_axis, rel=0.10)
    # calibration is the accumulated sum of the updates: it must have moved from zero
    assert np.abs(r.calibration[0, 1, 0:3]).max() > 0


def test_lkf_and_ekf_agree_in_the_small_error_regime():
    """Same seeds: the observable states' σ agree closely and both filters' errors sit in ±3σ."""
    _, lkf = _run("lkf", runs=12, duration=300.0)
    _, ekf = _run("ekf", runs=12, duration=300.0, filter={"velocity_reset": "estimate"})
    for r in (lkf, ekf):
        z = np.abs(r.error_post[:, 1:] / r.sigma_post[:, 1:])
        assert np.mean(z < 3) > 0.98
    s_l, s_e = lkf.sigma_post[:, -1].mean(0), ekf.sigma_post[:, -1].mean(0)
    print("σ EKF/LKF − 1 per state:", np.round(s_e / s_l - 1, 3))
    # velocity and the directly observed drift agree; the states tied to unobservable directions
    # differ by up to ~25 % because the EKF's relinearisation rotates the unobservable subspace
    assert s_e[[0, 1, 2, 9, 11]] == pytest.approx(s_l[[0, 1, 2, 9, 11]], rel=0.05)


def test_large_heading_error_degrades_the_lkf_not_the_ekf():
    common = {"ins": {"alignment": "given", "initial_misalignment_deg": [0.0, 0.0, 10.0]}}
    f = {"p0": {"misalignment_deg": [0.1, 0.1, 10.0]}}
    _, lkf = _run("lkf", runs=6, filter=f, **common)
    _, ekf = _run("ekf", runs=6, filter=f, **common)
    rms = {n: np.sqrt(np.mean(r.error_post[:, -1, 5] ** 2)) for n, r in (("lkf", lkf), ("ekf", ekf))}
    sig = {n: r.sigma_post[:, -1, 5].mean() for n, r in (("lkf", lkf), ("ekf", ekf))}
    assert rms["ekf"] < 1.0 * sig["ekf"]              # EKF: consistent heading after 10 min
    assert rms["lkf"] > 1.5 * sig["lkf"]              # LKF: linearisation error shows
    assert rms["lkf"] > 2 * rms["ekf"]
    assert rms["ekf"] < 3 * units.ARCMIN
