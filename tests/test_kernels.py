"""Each compiled per-lane form equals the plain numpy form it implements (its test oracle).

Tolerances are rounding: the two forms do the same algebra, the kernels with their own
summation order (and numba's libm for sin/cos), so elementwise results agree to a few ulp
(relative 1e-15 … 1e-14 of the quantity's natural size); an algebra error would be O(1).
"""

from __future__ import annotations

import numpy as np
import pytest

from insalign.core.rotations import (
    C_from_quat,
    C_from_quat_lanes,
    C_from_rotvec,
    quat_from_rotvec,
    quat_from_rotvec_lanes,
    quat_multiply,
    quat_multiply_lanes,
)
from insalign.core.states import N_NAV, N_STATES
from insalign.filter import kalman
from insalign.filter.loop import from_lanes, to_lanes
from insalign.physics.error_model import (
    Discretisation,
    scale_states_lanes,
    transition_rows_gm_lanes,
    transition_rows_lanes,
)
from insalign.physics.imu import ImuSimulator, increments_lanes, make_simulator
from insalign.physics.measurements import (
    Aiding,
    aiding_z_lanes,
    aiding_z_lanes_numpy,
    magnetometer_z_lanes,
    velocity_z_lanes,
)
from insalign.physics.strapdown import StrapdownINS, reset_lanes, step_lanes
from insalign.scenario.plan import make_plan

from .conftest import make_scenario

W = 8          # one lane block; B = 6 runs leaves two padding lanes
B = 6
FIELD = [16000.0, -6500.0, -15000.0]


def lanes(a):
    """(B, …) → (…, W) for one block."""
    return to_lanes(np.asarray(a, float), W)[0]


def unlanes(a):
    return from_lanes(a[None], B)


def test_lane_layout_round_trips_and_pads_with_the_last_run(rng):
    a = rng.standard_normal((B, 3, 2))
    L = to_lanes(a, 4)
    assert L.shape == (2, 3, 2, 4)
    assert np.array_equal(from_lanes(L, B), a)
    assert np.array_equal(L[1, ..., 2], a[-1]) and np.array_equal(L[1, ..., 3], a[-1])


def test_rotation_kernels_equal_the_numpy_forms(rng):
    # small and large rotation vectors: the series branch and the sin/cos branch in one block
    phi = rng.standard_normal((B, 3)) * np.array([1e-6, 1e-4, 1e-2, 0.3, 1.0, 2.5])[:, None]
    out = np.empty((4, W))
    quat_from_rotvec_lanes(lanes(phi), out, W)
    np.testing.assert_allclose(unlanes(out), quat_from_rotvec(phi), rtol=0, atol=4e-16)
    p, q = quat_from_rotvec(rng.standard_normal((B, 3))), quat_from_rotvec(rng.standard_normal((B, 3)))
    pq = np.empty((4, W))
    quat_multiply_lanes(lanes(p), lanes(q), pq, W)
    np.testing.assert_allclose(unlanes(pq), quat_multiply(p, q), rtol=0, atol=4e-16)
    C = np.empty((3, 3, W))
    C_from_quat_lanes(lanes(p), C, W)
    np.testing.assert_allclose(unlanes(C), C_from_quat(p), rtol=0, atol=1e-15)


def _plan(**kw):
    return make_plan(make_scenario(**kw))


def test_imu_increment_kernel_equals_the_simulator(rng):
    plan = _plan()
    gens = lambda: [np.random.default_rng(i) for i in range(B)]      # noqa: E731
    bias = rng.standard_normal((B, 3)) * 1e-2
    drift = rng.standard_normal((B, 3)) * 1e-7
    ref_a, ref_f = ImuSimulator(plan.imu_site, gens(), bias, drift).increments(8)
    imu = ImuSimulator(plan.imu_site, gens(), bias, drift)
    raw = np.ascontiguousarray(imu.draw(8))
    a, f = np.empty((4, 3, W)), np.empty((4, 3, W))
    for step in range(2):
        increments_lanes(raw, 4 * step, 0, B, imu.sigma, lanes(imu.mean_rate), np.empty((B, 0, 6)), imu.T, a, f, W)
        np.testing.assert_allclose(unlanes(a), ref_a[:, 4 * step:4 * step + 4], rtol=4e-16)
        np.testing.assert_allclose(unlanes(f), ref_f[:, 4 * step:4 * step + 4], rtol=4e-16)


def test_imu_increment_kernel_with_time_varying_biases_and_scale_factors_equals_the_simulator():
    """Gauss–Markov + random-walk biases and drawn scale factors (the IMU spec's terms)."""
    from insalign.core.seeds import run_streams

    plan = _plan(imu={"preset": "industrial-mems"}, monte_carlo={"runs": B, "seed": 3})
    streams = lambda: [run_streams(3, r) for r in range(B)]             # noqa: E731
    ref = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, streams())
    ref_a, ref_f = ref.increments(8)
    imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, streams())
    assert imu.walk is not None and imu.scale_factor is not None
    raw = np.ascontiguousarray(imu.draw(8))
    var = np.ascontiguousarray(imu.variation(8))
    np.testing.assert_array_equal(var, ref.last_variation)            # same streams, same walk
    a, f = np.empty((4, 3, W)), np.empty((4, 3, W))
    for step in range(2):
        increments_lanes(raw, 4 * step, 0, B, imu.sigma, lanes(imu.mean_rate), var, imu.T, a, f, W)
        np.testing.assert_allclose(unlanes(a), ref_a[:, 4 * step:4 * step + 4], rtol=4e-16)
        np.testing.assert_allclose(unlanes(f), ref_f[:, 4 * step:4 * step + 4], rtol=4e-16)


@pytest.mark.parametrize("coning", [True, False])
def test_strapdown_kernel_follows_the_plain_mechanisation(rng, coning):
    """200 steps of a tumbling IMU (rates up to ~1 rad/s: both rotation-vector branches)."""
    plan = _plan()
    C0 = C_from_rotvec(rng.standard_normal((B, 3)))
    ref = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s, coning=coning)
    q, C, v = lanes(ref.q_ned_from_body), lanes(ref.C_ned_from_body), lanes(ref.v_ned)
    work = np.empty((3, W)), np.empty((3, W)), np.empty((4, W))
    scale = np.array([1e-7, 1e-5, 1e-3, 3e-3, 1e-2, 2e-2])[:, None, None]
    for _ in range(200):
        da = rng.standard_normal((B, 4, 3)) * scale
        dv = rng.standard_normal((B, 4, 3)) * 0.1 + np.array([0, 0, -0.098])
        a_l = np.ascontiguousarray(to_lanes(da, W)[0])            # (4, 3, W)
        f_l = np.ascontiguousarray(to_lanes(dv, W)[0])
        step_lanes(ref.mech, a_l, f_l, q, C, v, *work, W)
        ref.step(da, dv)
    np.testing.assert_allclose(unlanes(q), ref.q_ned_from_body, rtol=0, atol=1e-13)
    np.testing.assert_allclose(unlanes(C), ref.C_ned_from_body, rtol=0, atol=1e-13)
    np.testing.assert_allclose(unlanes(v), ref.v_ned, rtol=0, atol=1e-12 * np.abs(ref.v_ned).max())


def test_reset_kernel_equals_the_plain_reset(rng):
    plan = _plan()
    ref = StrapdownINS(C_from_rotvec(rng.standard_normal((B, 3))), plan.gravity_ned, plan.earth_rate_ned_rps,
                       plan.step_dt_s)
    psi = rng.standard_normal((B, 3)) * np.array([1e-6, 1e-4, 1e-3, 1e-2, 0.1, 0.5])[:, None]
    q, C = lanes(ref.q_ned_from_body), lanes(ref.C_ned_from_body)
    reset_lanes(lanes(psi), q, C, np.empty((4, W)), W)
    ref.reset(misalignment_ned=psi)
    np.testing.assert_allclose(unlanes(q), ref.q_ned_from_body, rtol=0, atol=1e-15)
    np.testing.assert_allclose(unlanes(C), ref.C_ned_from_body, rtol=0, atol=1e-15)


def test_transition_rows_kernel_equals_the_transition_matrix(rng):
    plan = _plan()
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s)
    C = C_from_rotvec(rng.standard_normal((B, 3)))
    M = np.zeros((N_NAV, N_STATES - N_NAV, W))
    transition_rows_lanes(lanes(C), disc.Gamma, M, W)
    Phi = disc.transition(C)
    np.testing.assert_allclose(unlanes(M), Phi[:, :N_NAV, N_NAV:], rtol=0, atol=1e-16 * np.abs(Phi).max())
    assert np.array_equal(Phi[:, :N_NAV, :N_NAV], np.broadcast_to(disc.Phi_A, (B, N_NAV, N_NAV)))
    assert np.array_equal(Phi[:, N_NAV:, :N_NAV], np.zeros((B, N_STATES - N_NAV, N_NAV)))


def test_gauss_markov_transition_rows_kernel_equals_the_transition_matrix(rng):
    plan = _plan(imu={"preset": "tactical"}, filter={"bias_model": "gauss_markov"})
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s,
                                bias_rate_rps=plan.bias_rate_rps)
    scale, Gammas = disc.predict_factors()
    C = C_from_rotvec(rng.standard_normal((B, 3)))
    M = np.zeros((N_NAV, N_STATES - N_NAV, W))
    transition_rows_gm_lanes(lanes(C), disc.Gamma, Gammas, M, 0, W)
    Phi = disc.transition(C)
    # M is Φ's top-right block with column j divided by φ_j
    np.testing.assert_allclose(unlanes(M) * scale[N_NAV:], Phi[:, :N_NAV, N_NAV:], rtol=0,
                               atol=1e-16 * np.abs(Phi).max())


def test_general_predict_kernels_equal_the_plain_predict_with_full_phi_and_qd(rng):
    """Gauss–Markov decay (scale), the random-constant predict with Φ' and the off-diagonal of a
    Van Loan Q_d = kalman.predict with the full Φ and Q_d."""
    plan = _plan(imu={"preset": "tactical"}, filter={"bias_model": "gauss_markov", "qd": "from_imu"})
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s,
                                bias_rate_rps=plan.bias_rate_rps)
    scale, Gammas = disc.predict_factors()
    Qd = plan.process_noise
    qd = np.diag(Qd).copy()
    C = C_from_rotvec(rng.normal(scale=0.5, size=(B, 3)))
    Phi = disc.transition(C)
    M = np.zeros((N_NAV, N_STATES - N_NAV, W))
    transition_rows_gm_lanes(lanes(C), disc.Gamma, Gammas, M, 0, W)
    A = rng.standard_normal((B, N_STATES, N_STATES)) * plan.p0_sigma
    P = A @ np.swapaxes(A, 1, 2) / N_STATES                           # a full, positive-definite P
    x = rng.standard_normal((B, N_STATES)) * plan.p0_sigma
    Y = np.empty((N_STATES + 1, N_NAV, W))
    for _ in range(20):
        PX = lanes(np.concatenate([P, x[:, None]], axis=1))
        x, P = kalman.predict(x, P, Phi, Qd)
        scale_states_lanes(PX, scale, W)
        kalman.predict_lanes(PX, disc.Phi_A, M, np.repeat(qd[:, None], W, 1), Y, W, PX.shape[1])
        kalman.add_off_diagonal_lanes(PX, np.repeat((Qd - np.diag(qd))[..., None], W, 2), W)
        PXb = unlanes(PX)
        assert _scaled(PXb[:, :N_STATES] - P, P).max() < 1e-12
        assert np.max(np.abs(PXb[:, N_STATES] - x) / np.sqrt(np.diagonal(P, axis1=1, axis2=2))) < 1e-12


def test_turn_on_plus_instability_predict_kernels_equal_the_plain_predict(rng):
    """The turn-on bias (random constants, Γ B(D)) and the instability beside it (Γ_j B(D), decay φ_j,
    its own columns at gm0) through the compiled general predict = kalman.predict with the full Φ
    of :meth:`Discretisation.transition` and the layout's Van Loan Q_d."""
    plan = _plan(imu={"preset": "tactical"}, filter={"bias_model": "turn_on_plus_instability", "qd": "from_imu"})
    lay = plan.layout
    n = lay.n
    assert n == 18 and lay.has("gyro_instability")
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, lay,
                                bias_rate_rps=plan.bias_rate_rps)
    scale, Gammas = disc.predict_factors()
    gm0 = lay.slice("accel_instability").start
    assert np.all(scale[gm0:gm0 + 6] < 1) and np.all(scale[:gm0] == 1)
    Qd = plan.process_noise
    assert Qd.shape == (n, n) and np.all(np.diag(Qd)[gm0:] > 0)
    qd = np.diag(Qd).copy()
    C = C_from_rotvec(rng.normal(scale=0.5, size=(B, 3)))
    Phi = disc.transition(C)
    # the instability enters ΔV, ψ as the turn-on bias does: the same columns but for the decay
    np.testing.assert_allclose(Phi[:, :N_NAV, gm0:gm0 + 6], Phi[:, :N_NAV, N_NAV:12], rtol=1e-3, atol=1e-20)
    M = np.zeros((N_NAV, n - N_NAV, W))
    transition_rows_gm_lanes(lanes(C), disc.Gamma, Gammas, M, gm0 - N_NAV, W)
    sig = np.sqrt(np.diag(plan.P0))
    A = rng.standard_normal((B, n, n)) * sig
    P = A @ np.swapaxes(A, 1, 2) / n
    x = rng.standard_normal((B, n)) * sig
    Y = np.empty((n + 1, N_NAV, W))
    for _ in range(20):
        PX = lanes(np.concatenate([P, x[:, None]], axis=1))
        x, P = kalman.predict(x, P, Phi, Qd)
        scale_states_lanes(PX, scale, W)
        kalman.predict_lanes(PX, disc.Phi_A, M, np.repeat(qd[:, None], W, 1), Y, W, n)
        kalman.add_off_diagonal_lanes(PX, np.repeat((Qd - np.diag(qd))[..., None], W, 2), W)
        PXb = unlanes(PX)
        assert _scaled(PXb[:, :n] - P, P).max() < 1e-12
        assert np.max(np.abs(PXb[:, n] - x) / np.sqrt(np.diagonal(P, axis1=1, axis2=2))) < 1e-12


def _scaled(A, P):
    """|A| scaled by √(P_ii P_jj), the natural size of a covariance element."""
    d = np.sqrt(np.abs(np.diagonal(P, axis1=-2, axis2=-1)))
    return np.abs(A) / (d[..., :, None] * d[..., None, :])


@pytest.mark.parametrize("mag", [False, True], ids=["velocity", "velocity+mag"])
def test_filter_kernels_equal_the_plain_predict_and_joseph_update(rng, mag):
    plan = _plan(magnetometer={"enabled": mag, "field_ned_nT": FIELD})
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s)
    aid = Aiding.of(plan.aiding_spec)
    H, R = aid.H, aid.R
    m = aid.m
    c = int(np.flatnonzero(np.any(H != 0, axis=0)).max()) + 1
    C = C_from_rotvec(rng.normal(scale=0.5, size=(B, 3)))
    Phi = disc.transition(C)
    M = np.zeros((N_NAV, N_STATES - N_NAV, W))
    transition_rows_lanes(lanes(C), disc.Gamma, M, W)
    x = rng.standard_normal((B, N_STATES)) * plan.p0_sigma
    P = np.broadcast_to(plan.P0, (B, N_STATES, N_STATES)).copy()
    qd = plan.qd_sigma ** 2
    work = {k: np.empty(s) for k, s in {"Y": (N_STATES + 1, N_NAV, W), "S": (m, m, W), "Sinv": (m, m, W),
                                       "PHT": (N_STATES + 1, m, W), "K": (N_STATES, m, W),
                                       "WT": (m, N_STATES, W), "T": (N_STATES, N_STATES, W),
                                       "work": (m, 2 * m, W), "nu": (m, W)}.items()}
    for _ in range(40):          # along a converging trajectory, each step from the same inputs
        PX = lanes(np.concatenate([P, x[:, None]], axis=1))
        x, P = kalman.predict(x, P, Phi, qd)
        kalman.predict_lanes(PX, disc.Phi_A, M, np.repeat(qd[:, None], W, 1), work["Y"], W, PX.shape[1])
        PXb = unlanes(PX)
        assert _scaled(PXb[:, :N_STATES] - P, P).max() < 1e-12
        assert np.max(np.abs(PXb[:, N_STATES] - x) / plan.p0_sigma) < 1e-15
        PX = lanes(np.concatenate([P, x[:, None]], axis=1))
        z = rng.standard_normal((B, m)) * np.sqrt(R)
        nu_ref = z - (H @ x[..., None])[..., 0]
        P_prior = P
        x, P, S_ref = kalman.update(x, P, nu_ref, H, R)
        zl = lanes(z)
        if mag:
            kalman.update_joseph_lanes(PX, zl, np.ascontiguousarray(H[:, :c]), R, work["S"], work["Sinv"],
                                       work["PHT"], work["K"], work["WT"], work["T"], work["work"],
                                       work["nu"], W, PX.shape[1], H.shape[0])
        else:
            kalman.update_direct_lanes(PX, zl, R, work["S"], work["Sinv"], work["K"], work["WT"], work["T"],
                                       work["nu"], W, PX.shape[1])
        PXb = unlanes(PX)
        Pk = PXb[:, :N_STATES]
        assert np.array_equal(Pk, np.swapaxes(Pk, 1, 2))                 # symmetrised
        assert _scaled(Pk - P, P_prior).max() < 1e-14
        assert np.max(np.abs(PXb[:, N_STATES] - x) / np.sqrt(np.diagonal(P, axis1=1, axis2=2))) < 1e-9
        S = unlanes(work["S"])
        assert _scaled(S - S_ref, S_ref).max() < 1e-13
        nu = unlanes(work["nu"])
        assert np.max(np.abs(nu - nu_ref) / np.sqrt(np.diagonal(S_ref, axis1=1, axis2=2))) < 1e-9


def test_measurement_kernels_equal_the_measurement_objects(rng):
    plan = _plan(magnetometer={"enabled": True, "field_ned_nT": FIELD}, ins={"velocity_noise_mps": 1e-3})
    aid = Aiding.of(plan.aiding_spec)
    gens = [{"velocity": np.random.default_rng(i), "mag": np.random.default_rng(100 + i)} for i in range(B)]
    vel, mag = aid.simulate(gens, 5)
    v = rng.standard_normal((B, 3)) * 1e-3
    C = C_from_rotvec(rng.standard_normal((B, 3)) * 1e-3) @ plan.C_body_from_ned.T
    i = 3
    ref = aid.z(v, C, [vel[:, i], mag[:, i]])
    samples = np.concatenate([vel, mag], axis=-1)                          # Aiding.samples' layout
    z = np.empty((aid.m, W))
    velocity_z_lanes(lanes(v), samples, 0, i, 0, B, z, 0, W)
    magnetometer_z_lanes(lanes(C), samples, 3, i, 0, B, aid.constants, z, 3, W)
    np.testing.assert_allclose(unlanes(z), ref, rtol=0, atol=1e-11)   # nT residuals of ~1e4 nT fields
    # the measure phase runs each part on its rows: the same z, compiled and plain
    z2, z3 = np.empty((aid.m, W)), np.empty((aid.m, W))
    aiding_z_lanes(aid.part_rows, lanes(v), lanes(C), samples, aid.constants, i, 0, B, z2, W)
    aiding_z_lanes_numpy(aid.part_rows, lanes(v), lanes(C), samples, aid.constants, i, 0, B, z3, W)
    np.testing.assert_array_equal(z2, z)
    np.testing.assert_allclose(unlanes(z3), ref, rtol=0, atol=1e-11)
    # Aiding.samples lays the parts side by side from their own streams (zeros where none is drawn)
    fresh = [{"velocity": np.random.default_rng(i), "mag": np.random.default_rng(100 + i)} for i in range(B)]
    np.testing.assert_array_equal(aid.samples(fresh, 5), samples)
    quiet = Aiding.of(_plan(magnetometer={"enabled": True, "field_ned_nT": FIELD}).aiding_spec)
    assert not quiet.samples(fresh, 5)[..., :3].any()
    # at the true attitude and without noise the magnetometer residual vanishes
    assert np.allclose(aid.part("magnetometer").z(v, np.broadcast_to(plan.C_body_from_ned.T, (B, 3, 3)),
                                                  np.broadcast_to(aid.part("magnetometer").field_body_nT, (B, 3))),
                       0.0, atol=1e-10)
