"""The one time loop: one code object, two backends, and every phase kernel equal to its plain twin.

Tolerances are rounding (the same algebra in another summation order: a few ulp of the quantity's
natural size); an algebra error would be O(1). The phases that :mod:`tests.test_kernels` does not
already compare are compared here.
"""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from insalign.core.schema import N_CALIB
from insalign.core.states import N_NAV
from insalign.filter import kernels, plain
from insalign.filter.loop import Feedback, Records, Variant, advance

W = 8
N = 18          # second-order states included: the columns past the drift are exercised


def test_both_backends_name_the_same_phases_with_the_same_signatures():
    assert kernels.__all__ == plain.__all__
    for name in kernels.__all__:
        k, p = getattr(kernels, name), getattr(plain, name)
        py = getattr(k, "py_func", k)
        assert list(inspect.signature(py).parameters) == list(inspect.signature(p).parameters), name
        assert p.__name__.endswith("_numpy") and not hasattr(p, "py_func"), name


def test_the_reference_loop_is_the_compiled_loops_own_code():
    v = Variant(direct=True, ekf=True, first_estimate=False, general=False, scale_factors=False, midpoint=False,
                n_states=12, n_meas=3)
    comp, ref = advance(v, "compiled"), advance(v, "reference")
    assert ref.__code__ is comp.py_func.__code__
    assert ref.__globals__["ph"] is plain and comp.py_func.__globals__["ph"] is kernels
    assert advance(v, "compiled") is comp                   # built once per variant
    with pytest.raises(ValueError, match="backend"):
        advance(v, "gpu")


def _both(name, *args):
    """Run phase ``name`` on copies of args in each backend; return both argument lists."""
    a1 = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
    a2 = [x.copy() if isinstance(x, np.ndarray) else x for x in args]
    getattr(kernels, name)(*a1)
    getattr(plain, name)(*a2)
    return a1, a2


def _close(x, y, tol=1e-14):
    scale = max(np.abs(y).max(), 1e-300)
    assert np.abs(x - y).max() <= tol * scale


def test_compensation_and_mean_sensed_kernels_equal_their_twins(rng):
    a, f = rng.standard_normal((4, 3, W)) * 1e-4, rng.standard_normal((4, 3, W)) * 0.1
    calib = rng.standard_normal((N_CALIB, W)) * 1e-3
    k, p = _both("compensate", a, f, calib, np.full(3, -1), 0.01, W)
    _close(k[0], p[0]), _close(k[1], p[1])
    assert np.abs(k[0] - a).max() > 0 and np.abs(k[1] - f).max() > 0       # it did compensate
    fb, wb = np.empty((3, W)), np.empty((3, W))
    k, p = _both("mean_sensed", a, f, 0.01, fb, wb, W)
    _close(k[3], p[3]), _close(k[4], p[4])
    _close(k[3], f.sum(axis=0) / 0.04)


def test_scale_factor_rows_kernel_equals_the_transition_matrix_columns(rng):
    M = rng.standard_normal((N_NAV, 18 + 6 - N_NAV, W))
    fb, wb = rng.standard_normal((3, W)) * 9.8, rng.standard_normal((3, W)) * 1e-3
    sa, sg = 18, 21
    k, p = _both("scale_factor_rows", M, fb, wb, sa, sg, W)
    _close(k[0], p[0])
    # F_V,s_a = D diag(f_b): the s_a columns are the bias columns times f_b, column by column
    np.testing.assert_array_equal(k[0][:, sa - N_NAV:sa - N_NAV + 3], M[:, 0:3] * fb[None])
    np.testing.assert_array_equal(k[0][:, :sa - N_NAV], M[:, :sa - N_NAV])          # others untouched


def test_mid_attitude_and_hold_kernels_equal_their_twins(rng):
    C0, C1 = rng.standard_normal((3, 3, W)), rng.standard_normal((3, 3, W))
    Cm = np.empty((3, 3, W))
    k, p = _both("hold_attitude", C0, Cm, W)
    np.testing.assert_array_equal(k[1], C0), np.testing.assert_array_equal(p[1], C0)
    k, p = _both("mid_attitude", C0, C1, W)
    np.testing.assert_array_equal(k[0], p[0])
    np.testing.assert_array_equal(k[0], 0.5 * (C0 + C1))


@pytest.mark.parametrize("zupt", [False, True])
def test_ekf_reset_kernel_equals_its_twin_and_empties_the_state(rng, zupt):
    from insalign.core.rotations import C_from_quat, quat_from_rotvec
    PX = rng.standard_normal((N + 1, N, W)) * 1e-3
    v = rng.standard_normal((3, W))
    q = quat_from_rotvec(rng.standard_normal((W, 3))).T.copy()
    C = np.moveaxis(C_from_quat(q.T), 0, -1).copy()
    calib = rng.standard_normal((N_CALIB, W))
    fb = Feedback(cal=np.arange(N_NAV, N_NAV + N_CALIB), c0=-1, f_ned=np.array([0.0, 0.0, -9.8]), jacobian=False)
    k, p = _both("ekf_reset", PX, v, q, C, calib, np.empty((3, W)), np.empty((4, W)), zupt, fb,
                 np.empty((6, 3, W)), np.empty((6, N, W)), W, N)
    for i in (0, 1, 2, 3, 4):                                          # not the work arrays
        _close(k[i], p[i])
    assert not k[0][N, :12].any()                                      # x̂ ← 0, P untouched
    np.testing.assert_array_equal(k[0][N, 12:], PX[N, 12:])            # states not fed back keep x̂
    np.testing.assert_array_equal(k[0][:N], PX[:N])
    _close(k[4], calib + PX[N, N_NAV:N_NAV + N_CALIB])                  # calibration accumulates
    _close(k[1], np.zeros_like(v) if zupt else v - PX[N, 0:3])


@pytest.mark.parametrize("jacobian, zupt", [(False, False), (True, False), (True, True)])
def test_ekf_reset_moves_the_second_order_states_to_the_new_attitude(rng, jacobian, zupt):
    """With c states (at 12) the reset maps P through G (kernel = twin = reset_jacobian), moves ĉ by
    −c(ψ̂) and, with scale-factor calibration (12 components), feeds those states back too."""
    from insalign.core.rotations import C_from_quat, quat_from_rotvec
    from insalign.physics.error_model import reset_jacobian
    from insalign.physics.second_order import second_order_term
    n = 21
    A = rng.standard_normal((W, n, n)) * 1e-3
    P = A @ np.swapaxes(A, 1, 2)
    PX = np.empty((n + 1, n, W))
    PX[:n] = np.moveaxis(P, 0, -1)
    PX[n] = rng.standard_normal((n, W)) * 1e-2
    q = quat_from_rotvec(rng.standard_normal((W, 3))).T.copy()
    C = np.moveaxis(C_from_quat(q.T), 0, -1).copy()
    calib = rng.standard_normal((12, W)) * 1e-3
    f = np.array([0.0, 0.0, -9.8])
    cal = np.r_[6:12, 15:21]
    fb = Feedback(cal=cal, c0=12, f_ned=f, jacobian=jacobian)
    k, p = _both("ekf_reset", PX, rng.standard_normal((3, W)), q, C, calib, np.empty((3, W)), np.empty((4, W)),
                 zupt, fb, np.empty((6, 3, W)), np.empty((6, n, W)), W, n)
    for i in (0, 2, 3, 4):
        _close(k[i], p[i], 1e-13)
    psi = PX[n, 3:6].T
    G = reset_jacobian(psi, f, n, 12, jacobian, zupt)
    if zupt:                                         # the zeroed velocity's error is exactly 0
        assert not G[:, 0:3].any() and not k[0][0:3, :n].any()
    want = np.moveaxis(G @ P @ np.swapaxes(G, -1, -2), 0, -1)
    _close(k[0][:n], want, 1e-13)
    np.testing.assert_array_equal(k[0][:n], np.swapaxes(k[0][:n], 0, 1))    # P stays exactly symmetric
    _close(k[0][n, 12:15], PX[n, 12:15] - second_order_term(psi, f).T, 1e-13)
    assert not k[0][n, cal].any() and not k[0][n, :6].any()
    _close(k[4], calib + PX[n, cal])


def test_the_reset_jacobian_maps_the_error_through_the_reset(rng):
    """G of :func:`reset_jacobian` against the exact reset of random misalignments Ψ = ψ̂ + δψ: the
    new Ψ' (D ← exp([ψ̂×]) D) and c' = c(Ψ') are G times the old error (ψ̂ removed) to second order."""
    from insalign.core.rotations import C_from_rotvec, quat_from_C
    from insalign.physics.error_model import misalignment, reset_jacobian
    from insalign.physics.second_order import second_order_term
    f = np.array([0.0, 0.0, -9.8])
    psi_hat = np.array([2e-3, -1e-3, 5e-3])
    Ct = np.eye(3)
    G = reset_jacobian(psi_hat, f, 15, 12, attitude=True)
    worst = 0.0
    for _ in range(50):
        dpsi = rng.standard_normal(3) * 1e-4
        Psi = psi_hat + dpsi
        D = C_from_rotvec(-Psi) @ Ct                                   # D_p = exp(−[Ψ×]) D_t
        D_new = C_from_rotvec(psi_hat) @ D
        Psi_new = misalignment(quat_from_C(D_new), quat_from_C(Ct))
        c_old = second_order_term(Psi, f)
        x = np.zeros(15)
        x[3:6] = dpsi
        x[12:15] = c_old - second_order_term(psi_hat, f)                 # the error after the mean shift
        y = G @ x
        worst = max(worst, np.abs(y[3:6] - Psi_new).max() / 1e-4, np.abs(y[12:15] - second_order_term(Psi_new, f)).max()
                    / (9.8 * 1e-4 * 5e-3))
    # the residuals are third order: |ψ̂|² |δψ| against first-order terms |δψ| (ψ) and g |ψ̂| |δψ| (c)
    assert worst < 1e-3
    G0 = reset_jacobian(psi_hat, f, 15, 12, attitude=False)
    assert np.array_equal(G0[3:6, 3:6], np.eye(3))                    # reset_covariance: none keeps ψ's rows


def test_record_kernels_store_exactly_the_lanes_of_real_runs(rng):
    B, m, r = 5, 6, 3
    PX, q, v = rng.standard_normal((N + 1, N, W)), rng.standard_normal((4, W)), rng.standard_normal((3, W))
    calib, nu, S = rng.standard_normal((N_CALIB, W)), rng.standard_normal((m, W)), rng.standard_normal((m, m, W))
    recs = []
    for ns in (kernels, plain):
        rec = Records.allocate(B, r, N, m, N_CALIB)
        for a in rec:
            a.fill(np.nan)
        ns.record_prior(rec, 1, 0, B, PX, q, v, calib, N)
        ns.record_post(rec, 1, 0, B, PX, nu, S, N)
        ns.record_reset(rec, 1, 0, B, q, calib)
        recs.append(rec)
    for a, b in zip(*recs, strict=True):
        np.testing.assert_array_equal(a, b)                            # copies: bit for bit
        assert np.isnan(a[:, 0]).all() and np.isnan(a[:, 2]).all()     # only record 1 written
    k = recs[0]
    np.testing.assert_array_equal(k.prior[:, 1], np.moveaxis(PX[..., :B], -1, 0))
    np.testing.assert_array_equal(k.S[:, 1], np.diagonal(S, axis1=0, axis2=1)[:B])


def test_loop_records_named_fields_in_order():
    # the recorder reads Records by name; the kernel's record phases fill the same names
    fields = Records._fields
    assert fields == ("prior", "post", "nu", "S", "q", "v", "calib", "calib_post", "q_post")
    rec = Records.allocate(2, 4, 12, 3, N_CALIB)
    assert rec.prior.shape == (2, 4, 13, 12) and rec.nu.shape == (2, 4, 3) and rec.q_post.shape == (2, 4, 4)
    assert all(a.shape[:2] == (2, 1) for a in rec.head(1))


def test_decay_calibration_kernel_equals_its_twin_and_leaves_constants_bit_for_bit(rng):
    calib = rng.standard_normal((6, W))
    scale = np.ones(N)
    scale[6:9] = 0.99                                            # Gauss–Markov accelerometer biases
    k, p = _both("decay_calibration", calib, np.arange(6, 12), scale, W)
    _close(k[0], p[0])
    np.testing.assert_array_equal(k[0][3:], calib[3:])          # φ = 1: untouched
    np.testing.assert_array_equal(k[0][:3], calib[:3] * 0.99)
