"""The fast paths of the engine against their plain definitions, and their invariances.

* structured predict/update (kalman.StructuredKF) = plain ``Φ P Φᵀ + Q`` / Joseph update;
* Φ rows built in bulk = error_model.Discretisation.transition;
* the chunked strapdown = step-by-step strapdown, bit for bit;
* results do not depend on the chunk length, the IMU draw block, the batch size or a run's
  position in the batch (for both engines);
* the numba engine agrees with the numpy engine: the INS truth bit for bit, the filter to
  1e-12 over the first second and, beyond, within the filter's own round-off sensitivity
  (what a one-ulp change of P(0) does on the numpy path — see docs/performance.md).
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

from insalign import alignment, kalman
from insalign.alignment import measurement_matrix, measurement_variances, normalised_error_squared, run_batch
from insalign.error_model import Discretisation
from insalign.imu import ImuSimulator
from insalign.plan import make_plan
from insalign.rotations import C_from_rotvec
from insalign.strapdown import ANCHOR, StrapdownINS

from .conftest import make_scenario

try:
    import numba  # noqa: F401

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - depends on the environment
    HAVE_NUMBA = False

ENGINES = ["numpy"] + (["numba"] if HAVE_NUMBA else [])
FIELDS = ("truth", "error_prior", "error_post", "sigma_prior", "sigma_post", "innovation",
          "innovation_sigma", "nees_prior", "nees_post", "calibration", "P_post_final")


def _same(a, b) -> bool:
    return all((getattr(a, f) is None and getattr(b, f) is None)
               or np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True) for f in FIELDS)


def _rows(res, idx):
    return dataclasses.replace(res, **{f: getattr(res, f)[idx] for f in FIELDS if getattr(res, f) is not None})


@pytest.fixture(params=[False, True], ids=["velocity", "velocity+mag"])
def filter_setup(request):
    mag = {"enabled": request.param, "field_ned_nT": [16000.0, -6500.0, -15000.0]}
    plan = make_plan(make_scenario(magnetometer=mag))
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s)
    meas = kalman.Measurement(measurement_matrix(plan), measurement_variances(plan))
    return plan, disc, meas


def _scaled(A, P):
    """|A| scaled by √(P_ii P_jj), the natural size of a covariance element."""
    d = np.sqrt(np.abs(np.diagonal(P, axis1=-2, axis2=-1)))
    return np.abs(A) / (d[..., :, None] * d[..., None, :])


def test_structured_predict_and_update_equal_the_plain_forms(filter_setup, rng):
    plan, disc, meas = filter_setup
    B = 7
    C = C_from_rotvec(rng.normal(scale=0.5, size=(B, 3)))
    G, GT = disc.new_rows((B,))
    disc.transition_rows(np.ascontiguousarray(C.transpose(1, 2, 0)), G, GT)
    Phi = disc.transition(C)
    assert np.abs(G - Phi[:, :6, :]).max() < 1e-15 and np.array_equal(GT, np.swapaxes(G, 1, 2))
    kf = kalman.StructuredKF(plan.P0, B, plan.qd_sigma ** 2, meas)
    x = rng.standard_normal((B, 12)) * plan.p0_sigma
    P = np.broadcast_to(plan.P0, (B, 12, 12)).copy()
    H, R = measurement_matrix(plan), measurement_variances(plan)
    for _ in range(40):          # along a converging trajectory, each step from the same inputs
        kf.PX[:, :12, :], kf.PX[:, 12, :] = P, x
        x, P = kalman.predict(x, P, Phi, plan.qd_sigma ** 2)
        kf.predict(G, GT)
        assert _scaled(kf.P - P, P).max() < 1e-12          # (an algebra error would be O(1))
        assert np.max(np.abs(kf.x - x) / plan.p0_sigma) < 1e-15
        kf.PX[:, :12, :], kf.PX[:, 12, :] = P, x
        z = rng.standard_normal((B, meas.m)) * np.sqrt(R)
        nu_ref = z - (H @ x[..., None])[..., 0]
        P_prior = P
        x, P, S_ref = kalman.update(x, P, nu_ref, H, R)
        S, nu = kf.update(z)
        assert np.array_equal(kf.P, np.swapaxes(kf.P, 1, 2))            # symmetrised
        assert _scaled(kf.P - P, P_prior).max() < 1e-14                 # rounding of P⁻ − …
        assert np.max(np.abs(kf.x - x) / np.sqrt(np.diagonal(P, axis1=1, axis2=2))) < 1e-9
        assert _scaled(S - S_ref, S_ref).max() < 1e-13
        assert np.max(np.abs(nu - nu_ref) / np.sqrt(np.diagonal(S_ref, axis1=1, axis2=2))) < 1e-9


def test_nees_elimination_equals_solve_and_falls_back_per_run(rng):
    A = rng.standard_normal((6, 12, 12))
    P = A @ np.swapaxes(A, 1, 2) + 1e-3 * np.eye(12)
    e = rng.standard_normal((6, 12))
    ref = np.array([e[b] @ np.linalg.solve(P[b], e[b]) for b in range(6)])
    assert normalised_error_squared(e, P) == pytest.approx(ref, rel=1e-10)
    P[2] = -P[2]                                                   # not positive definite
    got = normalised_error_squared(e, P)
    assert got[2] == pytest.approx(e[2] @ np.linalg.solve(P[2], e[2]), rel=1e-10)
    assert np.array_equal(got[[0, 1, 3, 4, 5]], normalised_error_squared(e[[0, 1, 3, 4, 5]], P[[0, 1, 3, 4, 5]]))


def test_chunked_strapdown_equals_step_by_step_bit_for_bit():
    plan = make_plan(make_scenario())
    B, n = 3, ANCHOR + 37                                            # crosses an anchor
    gens = lambda: [np.random.default_rng(i) for i in range(B)]      # noqa: E731
    bias, drift = np.broadcast_to(plan.accel_bias_body, (B, 3)), np.broadcast_to(plan.gyro_drift_body, (B, 3))
    C0 = C_from_rotvec(np.array([[1e-3, -2e-3, 0.5]] * B)) @ plan.C_body_from_ned.T
    one = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    imu = ImuSimulator(plan, gens(), bias, drift)
    for _ in range(n):
        a, f = imu.increments(4)
        one.step(a.reshape(B, 4, 3), f.reshape(B, 4, 3))
    bulk = StrapdownINS(C0, plan.gravity_ned, plan.earth_rate_ned_rps, plan.step_dt_s)
    inc = ImuSimulator(plan, gens(), bias, drift).increments_soa(n)
    for lo, hi in ((0, 5), (5, 70), (70, n)):                        # uneven chunks
        bulk.advance(inc[0:3, lo:hi], inc[3:6, lo:hi])
    assert np.array_equal(one.q_ned_from_body, bulk.q_ned_from_body)
    assert np.array_equal(one.C_ned_from_body, bulk.C_ned_from_body)
    assert np.array_equal(one.v_ned, bulk.v_ned)


def test_imu_stream_does_not_depend_on_the_draw_block(monkeypatch):
    plan = make_plan(make_scenario(duration_s=6.0, monte_carlo={"runs": 3}, output={"record_every": 7}))
    ref = run_batch(plan, np.arange(3), engine="numpy")
    monkeypatch.setattr(ImuSimulator, "DRAW_BLOCK", 37)
    assert _same(ref, run_batch(plan, np.arange(3), engine="numpy"))


@pytest.mark.parametrize("kind", ["lkf", "ekf"])
def test_numpy_results_do_not_depend_on_the_chunk_length(monkeypatch, kind):
    plan = make_plan(make_scenario(filter={"kind": kind}, duration_s=8.0, monte_carlo={"runs": 3},
                                   output={"record_every": 3}))
    ref = run_batch(plan, np.arange(3), engine="numpy")
    for n in (1, 13):
        monkeypatch.setattr(alignment, "MIN_CHUNK", n)
        monkeypatch.setattr(alignment, "MAX_CHUNK", n)
        assert _same(ref, run_batch(plan, np.arange(3), engine="numpy")), n


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("kind", ["lkf", "ekf"])
def test_numba_results_do_not_depend_on_the_chunk_length_or_lanes(monkeypatch, kind):
    plan = make_plan(make_scenario(filter={"kind": kind}, duration_s=8.0, monte_carlo={"runs": 3},
                                   output={"record_every": 3}))
    ref = run_batch(plan, np.arange(3), engine="numba")
    monkeypatch.setattr(alignment, "NUMBA_CHUNK", 7)
    monkeypatch.setattr(alignment, "NUMBA_LANES", 8)
    assert _same(ref, run_batch(plan, np.arange(3), engine="numba"))


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("variant", ["lkf", "ekf", "lkf+mag+vnoise"])
def test_a_run_is_bit_identical_whatever_its_batch(engine, variant):
    kw = {"filter": {"kind": variant[:3]}}
    if "mag" in variant:
        kw.update(magnetometer={"enabled": True, "field_ned_nT": [16000.0, -6500.0, -15000.0]},
                  ins={"velocity_noise_mps": 1e-4})
    plan = make_plan(make_scenario(duration_s=3.0, monte_carlo={"runs": 70}, output={"record_every": 2}, **kw))
    full = run_batch(plan, np.arange(70), engine=engine)             # two lane blocks, one padded
    for idx in ([66], [65, 66, 67], list(range(60, 70))):
        assert _same(_rows(full, idx), run_batch(plan, np.array(idx), engine=engine)), idx


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("kind", ["lkf", "ekf"])
def test_numba_engine_agrees_with_the_numpy_engine(kind):
    plan = make_plan(make_scenario(filter={"kind": kind}, duration_s=60.0, monte_carlo={"runs": 3, "seed": 5},
                                   output={"record_every": 5}))
    a = run_batch(plan, np.arange(3), engine="numpy")
    b = run_batch(plan, np.arange(3), engine="numba")
    ulp = run_batch(dataclasses.replace(plan, P0=plan.P0 * (1 + 2.0 ** -52)), np.arange(3), engine="numpy")
    if kind == "lkf":                                                 # the INS does not see the filter
        assert np.array_equal(a.truth, b.truth)

    def gap(r, upto=None):
        s = a.sigma_post[:, :upto]
        return {"sigma": (np.abs(r.sigma_post[:, :upto] - s) / s).max(),
                "error": (np.abs(r.error_post[:, :upto] - a.error_post[:, :upto]) / s).max(),
                "truth": (np.abs(r.truth[:, :upto] - a.truth[:, :upto]) / np.abs(a.truth).max(axis=(0, 1))).max(),
                "nees": (np.abs(r.nees_post[:, :upto] - a.nees_post[:, :upto]) / a.nees_post[:, :upto]).max()}

    # The Riccati recursion amplifies any rounding difference (here from the order of the sums):
    # a one-ulp change of P(0) moves the numpy engine's own results by as much. So: 1e-12 where
    # that is attainable (LKF σ and errors over the first second), and everywhere no more than
    # ten times what the one-ulp change does.
    first_second = int(1.0 / plan.step_dt_s) // plan.record_every + 1
    if kind == "lkf":
        g1 = gap(b, first_second)
        assert g1["sigma"] < 1e-12 and g1["error"] < 1e-12 and g1["truth"] == 0.0, g1
    for upto in (first_second, None):
        g_b, g_ulp = gap(b, upto), gap(ulp, upto)
        for name in g_b:
            assert g_b[name] <= 10 * g_ulp[name] + 1e-14, (upto, name, g_b[name], g_ulp[name])


def test_engine_selection(monkeypatch):
    monkeypatch.setenv("INSALIGN_ENGINE", "numpy")
    assert alignment.engine_name() == "numpy"
    monkeypatch.delenv("INSALIGN_ENGINE")
    monkeypatch.setitem(sys.modules, "insalign._numba_kernels", None)   # as if numba were missing
    assert alignment.engine_name() == "numpy"
    with pytest.raises(ImportError):
        alignment.engine_name("numba")
    plan = make_plan(make_scenario(duration_s=1.0, monte_carlo={"runs": 2}))
    r = run_batch(plan, np.arange(2))                                    # falls back to numpy
    assert _same(r, run_batch(plan, np.arange(2), engine="numpy"))
    with pytest.raises(ValueError):
        alignment.engine_name("fortran")
