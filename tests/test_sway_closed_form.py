"""The moving-base increments against an independent closed form of the sway's kinematics (issue 34).

Written here from first principles, not from physics/base_motion.py: the attitude as the product of
three elementary rotations of the 3-2-1 angles ``e(t) = e0 + a sin(ω t + φ)``; its first and second
time derivatives by the product rule (``R_k'(α) = R_k(α) [u_k×]``); the IMU at
``p(t) = C_yaw d(t) + C(t) r`` in NED with the centre's ``d`` along the level axes; velocity and
acceleration by analytic derivatives; ``ω_nb^b`` from ``Cᵀ Ċ = [ω×]``; and what the IMU senses in
the site's NED frame, the project's model (docs/base-motion.md §1, physics-notes: the NED frame
turns with the Earth; transport rate and the gravity gradient over metres are left out of both)::

    ω_ib^b = ω_nb^b + Cᵀ Ω_NED,     f^b = Cᵀ (p̈ + 2 Ω_NED × ṗ − g_NED)

integrated over each sample by 16-node Gauss–Legendre. The simulator (``ImuSimulator`` with noise
and biases off) must agree to the simulator's 4-node quadrature bound plus rounding; and a factor
2 → 1 in its Coriolis term, or the lever-arm velocity's sign flipped, must fail the comparison.
"""

from __future__ import annotations

import inspect
import math
import textwrap

import numpy as np
import pytest

from insalign.core.seeds import run_streams
from insalign.physics import base_motion
from insalign.physics.base_motion import GAUSS_NODES, quadrature_error_bound
from insalign.physics.imu import make_simulator
from insalign.scenario.plan import make_plan

from .conftest import PERFECT_IMU, make_scenario

SAMPLES = 400                      #: 4 s of the coarse window at 100 Hz (the sway's phases vary over it)
#: The coarse window the samples are the start of: short, so that the simulator's times τ = t + window
#: carry little rounding (ulp(8 s) = 2e-15 s)
WINDOW_S = 8.0
RUNS = 2
NODES = 16                         #: the closed form's quadrature: its own error is below 1e-40

SINGLE = {"roll_amplitude_deg": 8.0, "roll_period_s": 6.0, "phase": "random"}
THREE = {"roll_amplitude_deg": 5.0, "roll_period_s": 15.0, "pitch_amplitude_deg": 3.0, "pitch_period_s": 12.0,
         "yaw_amplitude_deg": 2.0, "yaw_period_s": 30.0, "linear_amplitude_m": [1.0, 1.0, 0.5],
         "linear_period_s": [8.0, 9.0, 10.0], "phase": "random",
         "linear_damping_ratio": 0.0}       # the centre as exact sinusoids: the closed form's (a random
#                                             centre is its own Markov chain: tests/test_centre_motion.py)
CASES = {"single-axis": (SINGLE, [0.0, 0.0, -12.0], 34.0), "three-axis": (THREE, [1.0, 0.5, -2.0], -23.2)}


def _elementary(axis: int, angle: np.ndarray) -> np.ndarray:
    """R_axis(α) (..., 3, 3): the rotation by α about body axis ``axis`` (frame to the rotated frame's
    coordinates turned back: v_outer = R v_inner)."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(np.shape(angle) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., j, j] = c, c
    R[..., i, j], R[..., j, i] = -s, s
    return R


def _generator(axis: int) -> np.ndarray:
    """[u×] of the unit vector along ``axis``: R_axis(α) = exp(α [u×])."""
    u = np.eye(3)[axis]
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


class ClosedForm:
    """The sway of one run (amplitudes, rates, phases of the three angles and of the centre)."""

    def __init__(self, euler0, amp, rate, phase, lin_amp, lin_rate, lin_phase, lever, W, g):
        self.e0, self.amp, self.rate, self.phase = map(np.asarray, (euler0, amp, rate, phase))
        self.lin_amp, self.lin_rate, self.lin_phase = map(np.asarray, (lin_amp, lin_rate, lin_phase))
        self.r, self.W, self.g = np.asarray(lever), np.asarray(W), np.asarray(g)

    def sensed(self, tau: np.ndarray):
        """ω_ib^b, f^b (len(tau), 3) at window times τ, s."""
        arg = self.rate * tau[:, None] + self.phase                 # (m, 3) roll, pitch, yaw
        e = self.e0 + self.amp * np.sin(arg)
        de = self.amp * self.rate * np.cos(arg)
        dde = -self.amp * self.rate ** 2 * np.sin(arg)
        # C = Rz(ψ) Ry(θ) Rx(φ); each factor's derivative R K α̇, second R (K² α̇² + K α̈)
        order = [2, 1, 0]
        R = [_elementary(ax, e[:, ax]) for ax in order]
        K = [_generator(ax) for ax in order]
        d1 = [R[k] @ K[k] * de[:, order[k], None, None] for k in range(3)]
        d2 = [R[k] @ (K[k] @ K[k] * de[:, order[k], None, None] ** 2 + K[k] * dde[:, order[k], None, None])
              for k in range(3)]
        C = R[0] @ R[1] @ R[2]
        dC = d1[0] @ R[1] @ R[2] + R[0] @ d1[1] @ R[2] + R[0] @ R[1] @ d1[2]
        ddC = (d2[0] @ R[1] @ R[2] + R[0] @ d2[1] @ R[2] + R[0] @ R[1] @ d2[2]
               + 2 * (d1[0] @ d1[1] @ R[2] + d1[0] @ R[1] @ d1[2] + R[0] @ d1[1] @ d1[2]))
        Om = np.swapaxes(C, -1, -2) @ dC                            # [ω_nb^b ×]
        w_nb = np.stack([Om[:, 2, 1], Om[:, 0, 2], Om[:, 1, 0]], axis=-1)
        # centre along the level axes at the mean heading (surge forward, sway right, heave down)
        Cyaw = _elementary(2, np.asarray(self.e0[2]))
        larg = self.lin_rate * tau[:, None] + self.lin_phase
        d_dot = self.lin_amp * self.lin_rate * np.cos(larg)
        d_ddot = -self.lin_amp * self.lin_rate ** 2 * np.sin(larg)
        p_dot = d_dot @ Cyaw.T + dC @ self.r
        p_ddot = d_ddot @ Cyaw.T + ddC @ self.r
        f_ned = p_ddot + 2.0 * np.cross(self.W, p_dot) - self.g
        Cbn = np.swapaxes(C, -1, -2)
        return w_nb + Cbn @ self.W, (Cbn @ f_ned[..., None])[..., 0]

    def increments(self, n: int, T: float):
        """∫ over each sample j ∈ [jT, (j+1)T] of ω_ib^b and f^b (n, 3) each, NODES-node Gauss–Legendre."""
        x, wq = np.polynomial.legendre.leggauss(NODES)
        tau = ((np.arange(n)[:, None] + 0.5 * (1 + x[None])) * T).ravel()
        w, f = self.sensed(tau)
        w, f = w.reshape(n, NODES, 3), f.reshape(n, NODES, 3)
        return 0.5 * T * np.einsum("nqc,q->nc", w, wq), 0.5 * T * np.einsum("nqc,q->nc", f, wq)


def _simulated(case: str):
    sway, lever, lat = CASES[case]
    s = make_scenario(imu=PERFECT_IMU, site={"latitude_deg": lat, "longitude_deg": 0.0, "height_m": 0.0},
                      attitude={"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0},
                      ins={"alignment": "inertial_frame", "coarse_window_s": WINDOW_S},
                      filter={"p0": {"from": "diagonal"}}, monte_carlo={"runs": RUNS, "n_jobs": 1},
                      motion={"sway": sway, "lever_arm_m": lever})
    plan = make_plan(s, check_window=False)          # the window's length is irrelevant to the increments
    streams = [run_streams(s.monte_carlo.seed, r) for r in range(RUNS)]
    imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, streams)
    a, f = imu.increments(SAMPLES)                   # the window's first samples: τ = 0 at its start
    m = imu.base_motion
    forms = []
    for b in range(RUNS):
        amp, rate, ph = m.amp[b, :, 0], m.rate[b, :, 0], m.phase[b, :, 0]
        forms.append(ClosedForm(plan.imu_site.euler_mean_rad, amp, rate, ph, m.lin_amp[b], m.lin_rate[b],
                                m.lin_phase[b], lever, plan.earth_rate_ned_rps, plan.gravity_ned))
    return plan, a, f, forms, max(float(np.max(m.rate)), float(np.max(m.lin_rate)))


def _worst(case: str) -> float:
    """max over runs, samples, axes of |simulated − closed form| / tolerance (≤ 1: agree)."""
    plan, a, f, forms, w_max = _simulated(case)
    T = plan.imu_dt_s
    # the simulator's 4-node error per sample, relative to the integrand's scale, at a frequency of
    # 4 ω_max (the Euler composition multiplies sinusoids: products of up to four factors); and
    # rounding: the phases ω τ + φ are known to eps |ω τ + φ| (τ ≤ window), which moves the
    # integrand by that relative to its scale (×4 for the products), plus 16 ulps of the sums
    bound = quadrature_error_bound(4.0 * w_max, T, GAUSS_NODES)
    rounding = np.finfo(float).eps * (16.0 + 4.0 * (w_max * WINDOW_S + 2 * math.pi))
    worst = 0.0
    for b, form in enumerate(forms):
        da, dv = form.increments(SAMPLES, T)
        tol_a = (bound + rounding) * np.max(np.abs(da))
        tol_v = (bound + rounding) * np.max(np.abs(dv))
        worst = max(worst, np.max(np.abs(a[b] - da)) / tol_a, np.max(np.abs(f[b] - dv)) / tol_v)
    return worst


@pytest.mark.parametrize("case", list(CASES))
def test_increments_match_the_closed_form(case):
    assert _worst(case) <= 1.0


def _mutate(monkeypatch, method: str, old: str, new: str) -> None:
    """Replace ``old`` (it must occur once) by ``new`` in ``BaseMotion.<method>``'s source."""
    src = textwrap.dedent(inspect.getsource(getattr(base_motion.BaseMotion, method)))
    assert src.count(old) == 1, f"{old!r} not found once in BaseMotion.{method}"
    namespace: dict = {}
    exec(compile(src.replace(old, new), base_motion.__file__, "exec"), vars(base_motion), namespace)
    monkeypatch.setattr(base_motion.BaseMotion, method, namespace[method])


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("mutation", [
    ("sensed", "2.0 * np.cross(self.W, vel)", "1.0 * np.cross(self.W, vel)"),       # Coriolis 2Ω×v → Ω×v
    ("kinematics", "vel = vc + (C @ wr", "vel = vc - (C @ wr"),                       # lever-arm velocity sign
], ids=["coriolis-factor-1", "lever-arm-velocity-sign"])
def test_the_comparison_is_sharp(monkeypatch, case, mutation):
    """The comparison fails — by far — on each mutant of the simulator's kinematics (the Coriolis term
    changes Δv by Ω|ṗ|T ≈ 1e-7 … 1e-6 m/s per sample here: 1e8 tolerances measured)."""
    _mutate(monkeypatch, *mutation)
    assert _worst(case) > 1e3
