"""The IMU source protocol (:class:`insalign.physics.imu_source.ImuSource`): the simulator and a
recorded log both satisfy it, and each member does what its docstring says (shape, units,
``[gyro | accel]`` order), for both sources."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from insalign.core.seeds import run_streams
from insalign.io.log_source import RecordedImu
from insalign.io.logs import ImuLog, LogTruth
from insalign.physics.imu import ImuSimulator, make_simulator, true_angular_rate_body, true_specific_force_body
from insalign.physics.imu_source import ImuSource
from insalign.scenario.plan import make_plan
from tests.conftest import make_scenario

B = 3
T = 0.01

def _simulator(**imu) -> tuple[ImuSimulator, object]:
    plan = make_plan(make_scenario(imu=imu))
    streams = [run_streams(7, r) for r in range(B)]
    return make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, streams), plan


@pytest.fixture
def constant():
    """Constant drawn biases and drawn scale factors, no bias walk."""
    return _simulator(gyro_drift_sigma_dph=[0.1] * 3, accel_bias_sigma_mg=[0.5] * 3,
                      gyro_scale_factor_sigma_ppm=[300.0] * 3, accel_scale_factor_sigma_ppm=[300.0] * 3)


@pytest.fixture
def walking():
    """A datasheet IMU with bias instability: time-varying sensor errors."""
    imu, plan = _simulator(preset="tactical")
    assert imu.time_varying_errors
    return imu, plan


def _log(n=40, truth=False, history=False, seed=3) -> ImuLog:
    rng = np.random.default_rng(seed)
    dth = rng.normal(0.0, 1e-6, (n, 3)) + np.array([1e-7, 2e-7, -3e-7])
    dv = rng.normal(0.0, 1e-4, (n, 3)) + np.array([0.0, 0.0, -9.8 * T])
    t = None
    if truth:
        t = LogTruth(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.array([1e-6, 2e-6, 3e-6]),
                     np.array([1e-3, -2e-3, 3e-3]), rng.normal(size=(n, 6)) if history else None)
    return ImuLog(Path("log.csv"), "csv", np.arange(1, n + 1) * T, dth, dv, "test", truth=t)


def _protocol_members() -> set:
    names = set(ImuSource.__annotations__)
    names |= {k for k, v in vars(ImuSource).items()
              if not k.startswith("_") and (callable(v) or isinstance(v, property))}
    return names


class _Spy:
    """An IMU source that forwards to another and notes every attribute the engine reads."""

    def __init__(self, inner):
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "seen", set())

    def __getattr__(self, name):
        self.seen.add(name)
        return getattr(self._inner, name)


@pytest.mark.parametrize("preset", [None, "tactical"])
def test_the_engine_reads_only_what_the_protocol_declares(preset):
    """Run a batch through both engines with a spying source: every member read is declared."""
    from insalign.engine.batch import run_batch
    plan = make_plan(make_scenario(duration_s=2.0, imu={"preset": preset} if preset else {}))
    for engine in ("compiled", "reference"):
        imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, [run_streams(7, r) for r in range(2)])
        spy = _Spy(imu)
        run_batch(plan, [0, 1], engine=engine, imu=spy)
        assert spy.seen, "the spy saw nothing"
        assert spy.seen <= _protocol_members(), spy.seen - _protocol_members()
    for name in _protocol_members():                         # and every declared member is documented
        member = getattr(ImuSource, name, None)
        if callable(member) or isinstance(member, property):
            assert (member.__doc__ or "").strip(), name


def test_both_sources_satisfy_the_protocol(constant, walking):
    for src in (constant[0], walking[0], RecordedImu(_log(), T), RecordedImu(_log(truth=True, history=True), T)):
        assert isinstance(src, ImuSource)
        for name in _protocol_members():
            assert hasattr(src, name), (type(src).__name__, name)


def test_a_class_missing_a_member_does_not_satisfy_it():
    class Half:
        T, sigma, n_runs = T, np.zeros(6), 1

    assert not isinstance(Half(), ImuSource)


# --------------------------------------------------------------------------------------------- simulator

def test_simulator_sizes_period_and_noise(constant):
    imu, plan = constant
    assert imu.T == plan.imu_dt_s
    assert imu.n_runs == B
    np.testing.assert_array_equal(imu.sigma, np.concatenate([plan.gyro_noise_rps, plan.accel_noise_mps2]))
    assert imu.sigma.shape == (6,) and np.all(imu.sigma > 0)


def test_simulator_mean_rate_is_gyro_then_accel_with_the_effective_constants(constant):
    imu, plan = constant
    m = imu.mean_rate
    assert m.shape == (B, 6)
    np.testing.assert_allclose(m[:, 0:3], true_angular_rate_body(plan.imu_site) + imu.drift, rtol=0, atol=1e-18)
    np.testing.assert_allclose(m[:, 3:6], true_specific_force_body(plan.imu_site) + imu.bias, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(m[:, 3:6], axis=1), plan.gravity_mps2, rtol=5e-3)


def test_simulator_effective_constants_are_turn_on_plus_scale_factor_times_truth(constant):
    imu, plan = constant
    sf = imu.scale_factor
    assert sf.shape == (B, 6) and np.all(sf != 0)
    for a in (imu.bias, imu.drift, imu.bias_turn_on, imu.drift_turn_on):
        assert a.shape == (B, 3)
    site = plan.imu_site
    np.testing.assert_allclose(imu.drift - imu.drift_turn_on, sf[:, 0:3] * true_angular_rate_body(site), atol=1e-20)
    np.testing.assert_allclose(imu.bias - imu.bias_turn_on, sf[:, 3:6] * true_specific_force_body(site), atol=1e-15)


def test_simulator_draw_is_standard_normal_per_run(constant):
    imu, _ = constant
    z = imu.draw(20000)
    assert z.shape == (B, 20000, 6)
    # mean 0 ± 5/√n, σ 1 ± 5/√(2n)
    assert np.abs(z.mean(axis=1)).max() < 5 / np.sqrt(20000)
    assert np.abs(z.std(axis=1) - 1).max() < 5 / np.sqrt(2 * 20000)
    assert not np.allclose(z[0], z[1])                       # each run its own stream


def test_simulator_increments_average_to_the_mean_rate_within_the_noise(constant):
    imu, _ = constant
    n = 20000
    dth, dv = imu.increments(n)
    assert dth.shape == dv.shape == (B, n, 3)
    mean = np.concatenate([dth, dv], axis=2).mean(axis=1) / imu.T       # (B, 6) [gyro | accel]
    band = 5 * imu.sigma / np.sqrt(n)                                   # white noise of σ per sample
    assert np.all(np.abs(mean - imu.mean_rate) < band)
    # and the band is tight enough to tell gyro from accel and one run from another
    assert np.all(np.abs(imu.mean_rate[1:] - imu.mean_rate[:1])[:, 3:] > band[3:])


def test_constant_simulator_has_no_time_varying_part(constant):
    imu, _ = constant
    assert imu.time_varying_errors is False
    assert imu.variation(4) is None and imu.motion_delta(4) is None
    imu.increments(4)
    assert imu.last_variation is None
    assert imu.step_sensor_errors(imu.last_variation, [-1]) is None
    np.testing.assert_array_equal(imu.current_sensor_errors(), np.concatenate([imu.drift, imu.bias], axis=1))
    assert imu.has_truth is True and imu.q_true_ned_from_body is None


def test_walking_simulator_records_its_errors_per_step(walking):
    imu, _ = walking
    assert imu.time_varying_errors is True
    v = imu.variation(8)
    assert v.shape == (B, 8, 6) and np.any(v != 0)
    imu.increments(8)
    lv = imu.last_variation
    assert lv.shape == (B, 8, 6)
    const = np.concatenate([imu.drift, imu.bias], axis=1)
    np.testing.assert_allclose(imu.step_sensor_errors(lv, [2, -1]), const[:, None] + lv[:, [2, -1]])
    np.testing.assert_allclose(imu.current_sensor_errors(), const + lv[:, -1], rtol=1e-12, atol=1e-18)


# --------------------------------------------------------------------------------------------- recording

def test_recording_is_one_run_without_simulated_noise_or_mean():
    imu = RecordedImu(_log(), T)
    assert imu.T == T and imu.n_runs == 1
    np.testing.assert_array_equal(imu.sigma, np.zeros(6))
    np.testing.assert_array_equal(imu.mean_rate, np.zeros((1, 6)))
    np.testing.assert_array_equal(imu.draw(5), np.zeros((1, 5, 6)))
    assert imu.motion_delta(5) is None


def test_recording_increments_are_the_logs_next_samples_in_order():
    log = _log()
    imu = RecordedImu(log, T)
    a, f = imu.increments(5)
    assert a.shape == f.shape == (1, 5, 3)
    np.testing.assert_array_equal(a[0], log.dtheta_rad[:5])
    np.testing.assert_array_equal(f[0], log.dv_mps[:5])
    a, f = imu.increments(3)
    np.testing.assert_array_equal(a[0], log.dtheta_rad[5:8])
    np.testing.assert_array_equal(f[0], log.dv_mps[5:8])
    np.testing.assert_allclose(imu.last_variation[0] * T, np.concatenate([a[0], f[0]], axis=1), rtol=1e-15, atol=0)
    with pytest.raises(IndexError, match="the log has 40 samples; asked for 41"):
        imu.increments(33)


def test_recording_variation_is_the_recorded_rate_the_kernel_turns_back_into_increments():
    log = _log()
    imu = RecordedImu(log, T)
    imu.increments(4)                                            # the TRIAD window
    raw, var = imu.draw(8), imu.variation(8)
    assert var.shape == (1, 8, 6)
    kernel = (raw * imu.sigma + imu.mean_rate[:, None] + var) * imu.T     # the compiled kernel's sum
    np.testing.assert_allclose(kernel[0], np.concatenate([log.dtheta_rad, log.dv_mps], axis=1)[4:12],
                               rtol=1e-15, atol=0)


def test_recording_without_truth_knows_no_errors():
    imu = RecordedImu(_log(), T)
    assert imu.has_truth is False and imu.time_varying_errors is False
    for a in (imu.q_true_ned_from_body, imu.bias, imu.drift, imu.bias_turn_on, imu.drift_turn_on, imu.scale_factor):
        assert a is None
    assert imu.step_sensor_errors(imu.variation(4), [-1]) is None


def test_recording_with_constant_truth():
    log = _log(truth=True)
    imu = RecordedImu(log, T)
    assert imu.has_truth is True and imu.time_varying_errors is False
    np.testing.assert_array_equal(imu.q_true_ned_from_body, log.truth.q_ned_from_body)
    np.testing.assert_array_equal(imu.bias, log.truth.accel_bias_mps2[None])
    np.testing.assert_array_equal(imu.drift, log.truth.gyro_bias_rps[None])
    # turn-on and scale factor are not known apart: the effective constants, no scale factor
    np.testing.assert_array_equal(imu.bias_turn_on, imu.bias)
    np.testing.assert_array_equal(imu.drift_turn_on, imu.drift)
    assert imu.scale_factor is None
    np.testing.assert_array_equal(imu.current_sensor_errors(), np.concatenate([imu.drift, imu.bias], axis=1))


def test_recording_with_an_error_history_gives_it_per_step():
    log = _log(truth=True, history=True)
    imu = RecordedImu(log, T)
    assert imu.time_varying_errors is True
    imu.increments(4)
    var = imu.variation(8)                                       # samples 4 … 11
    np.testing.assert_array_equal(imu.step_sensor_errors(var, [0, 3, 7]), log.truth.history[None, [4, 7, 11]])
    np.testing.assert_array_equal(imu.current_sensor_errors(), log.truth.history[None, 11])
