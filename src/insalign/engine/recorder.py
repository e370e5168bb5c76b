"""The recorder: the loop's raw records → the arrays of :mod:`insalign.core.schema` (bulk numpy).

The loop hands its raw records (:class:`insalign.filter.loop.Records`: ``[P ; xᵀ]`` before and
after the update, ν, diag S, the INS attitude and velocity, the EKF calibration) to
:class:`Recorder`, which reads the batch's :class:`~insalign.engine.setup.BatchSetup` and
reconstructs the truth with the pure functions of :mod:`insalign.engine.truth`:

* ``truth`` — the true error state ``[V_INS, Ψ_k, ∇_b, ε_b]`` (EKF: the bias and drift left
  after the accumulated calibration; V_INS before the reset), with ``filter.second_order``
  also ``c = ½[Ψ_k×]²(−g_NED)``; Ψ_k the exact rotation vector of ``D_t^p``;
* ``error_prior`` / ``error_post`` — estimate minus truth, ``e = x̂ − x`` (EKF after a reset:
  the velocity error ``ΔV̂⁺ − V_INS`` the posterior P describes, and ψ, ∇, ε of the reset INS);
* ``P0`` — each run's P(0): ``filter.p0: triad`` evaluates TRIAD's error map at the run's own
  TRIAD attitude (what a real filter knows), not at the true one;
* ``sigma_*`` ``√diag P``; ``innovation`` / ``innovation_sigma`` ν and ``√diag S``;
* ``nees_*`` — ``eᵀ P⁻¹ e`` with the full P; ``nees_hidden_*`` the same over every state but
  the (directly measured) velocity, with their marginal P;
* recorded mode (``align process``): the estimates ``estimate_*``, ``attitude_*``.
"""

from __future__ import annotations

import numpy as np

from insalign.core.rotations import (
    C_from_quat,
    C_from_rotvec,
    euler_from_C_ned_from_body,
    quat_from_rotvec,
    quat_multiply,
)
from insalign.core.schema import BatchResult
from insalign.core.states import ACCEL_INSTABILITY, PSI, V
from insalign.engine.setup import BatchSetup
from insalign.engine.truth import post_reset_errors, record_sensor_errors, true_state
from insalign.filter import kalman
from insalign.filter.loop import Records

#: The velocity block, measured directly: ``nees_hidden_*`` covers the states after it.
N_MEASURED = V.stop


class Recorder:
    """Turns raw records into the schema arrays of a batch (:class:`insalign.core.schema.BatchResult`).

    Parameters
    ----------
    setup : BatchSetup
        The batch's set-up (read only).
    """

    def __init__(self, setup: BatchSetup):
        p = setup.plan
        self.plan, self.setup = p, setup
        lay = setup.layout
        self.res = BatchResult.allocate(setup.runs, p.kind, p.n_records, setup.aiding.m, lay.n,
                                        mode=setup.mode, truth=setup.has_truth, n_calib=lay.n_calibration)
        self.res.arrays["P0"][...] = setup.P0
        self.ekf = p.kind == "ekf"
        #: whether the truth has Gauss–Markov instability states (the driver then reads their part)
        self.instability = lay.has(ACCEL_INSTABILITY)
        self.estimates = setup.mode == "recorded"

    def initial(self) -> None:
        """Record 0: the initial condition (x̂(0), P(0)) of the set-up's INS at t = 0."""
        s = self.setup
        B, ins, PX0 = s.n_runs, s.ins, s.PX0
        calib0 = np.zeros((B, 1, s.layout.n_calibration))
        varying = s.imu.time_varying_errors and s.has_truth
        sensor = s.imu.current_sensor_errors()[:, None] if varying else None
        instability = s.imu.current_instability()[:, None] if varying and self.instability else None
        q0, v0 = ins.q_ned_from_body[:, None], ins.v_ned[:, None]
        self.write(np.array([0]), Records(PX0[:, None], PX0[:, None], None, None, q0, v0, calib0, calib0, q0),
                   np.array([False]), sensor, instability)

    def write(self, j, raw: Records, reset, sensor=None, instability=None) -> None:
        """Records j (r,) from the raw records (:class:`insalign.filter.loop.Records`, (B, r, …);
        ν and diag S None at record 0); reset (r,); sensor (B, r, 6): the true sensor errors
        ``[ε | ∇]`` at the records when they vary in time (:meth:`ImuSimulator.sensor_errors` of
        the step's last sample), None: the constants; instability (B, r, 6): their Gauss–Markov
        part ``[ε_GM | ∇_GM]`` when the layout has the instability states."""
        s, res, n = self.setup, self.res, self.setup.layout.n
        a = res.arrays
        for tag, PX in (("prior", raw.prior), ("post", raw.post)):
            a[f"sigma_{tag}"][:, j] = kalman.sigmas(PX[..., :n, :])
        if raw.nu is not None:
            a["innovation"][:, j] = raw.nu
            a["innovation_sigma"][:, j] = np.sqrt(raw.S)
        if self.ekf:
            a["calibration"][:, j] = raw.calib_post
        if self.estimates:
            self._estimates(j, raw.prior, raw.post, raw.q, raw.calib)
        if s.has_truth:
            self._errors(j, raw, reset, sensor, instability)

    def _estimates(self, j, prior, post, q, calib) -> None:
        """The estimates themselves (``mode = "recorded"``): x̂ with the sensor states as the total
        estimate, and the attitude estimate exp([ψ̂⁺×]) D_p^b (what the EKF's reset makes) with σ."""
        a, n = self.res.arrays, self.setup.layout.n
        for tag, PX in (("prior", prior), ("post", post)):
            x = PX[..., n, :].copy()
            x[..., list(self.setup.layout.calibration_states)] += calib
            a[f"estimate_{tag}"][:, j] = x
        psi = post[..., n, PSI]
        att, sig = attitude_estimate(q, psi, post[..., PSI, PSI])
        a["attitude_post"][:, j] = att
        a["attitude_sigma_post"][:, j] = sig

    def _errors(self, j, raw: Records, reset, sensor, instability=None) -> None:
        """Estimate minus truth, the truth and the NEES."""
        s, plan, n = self.setup, self.plan, self.setup.layout.n
        prior, post, _, _, q, v, calib, calib_post, q_post = raw                  # Records' fields
        sens = record_sensor_errors(s.sensor, sensor, instability)
        # the plan's true attitude (per record with a motion profile), a moving base's per run and
        # record (with its velocity), or a recording's own
        steps = np.asarray(j) * plan.record_every
        moving = s.imu.true_motion(steps * plan.step_dt_s)
        if moving is not None:
            q_true, v_true = moving
        else:
            q_true, v_true = (plan.true_attitude_q(steps) if s.q_true is None else s.q_true), None
        centre = None
        if s.layout.centre_axes:      # the simulator's sway (a recording brings no centre motion)
            bm = getattr(s.imu, "base_motion", None)
            centre = None if bm is None else bm.centre_states(steps * plan.step_dt_s)
        truth = true_state(s.sensor, sens, v, q, q_true, v_true, calib, gravity_ned=plan.gravity_ned,
                           aiding_states=s.aiding.true_states(), centre=centre)
        e_prior = prior[..., n, :] - truth
        e_post = post[..., n, :] - truth
        if self.ekf and reset.any():
            q_t = q_true if q_true.ndim == 1 else (q_true[reset] if q_true.ndim == 2 else q_true[:, reset])
            e_post[:, reset] = post_reset_errors(s.sensor, sens.at(reset), e_post[:, reset], truth[:, reset], q_t,
                                                 q_post[:, reset], post[:, reset][..., n, PSI], calib_post[:, reset],
                                                 gravity_ned=plan.gravity_ned)
        a = self.res.arrays
        a["truth"][:, j] = truth
        for tag, PX, e in (("prior", prior, e_prior), ("post", post, e_post)):
            P = PX[..., :n, :]
            a[f"error_{tag}"][:, j] = e
            # the velocity is measured directly with a noise-free z and R a regulariser: its σ is
            # pessimistic by construction; the NEES of the other states judges the filter honestly
            a[f"nees_{tag}"][:, j], a[f"nees_hidden_{tag}"][:, j] = kalman.nees(e, P, first=N_MEASURED)

    def finish(self, P_final: np.ndarray) -> BatchResult:
        """The batch's result, with the final posterior P (B, N, N)."""
        self.res.arrays["P_post_final"][...] = P_final
        return self.res


def attitude_estimate(q_ned_from_body: np.ndarray, psi_hat: np.ndarray, P_psi: np.ndarray):
    """Roll, pitch, yaw (..., 3) rad of the INS attitude ``q_ned_from_body`` (..., 4) corrected with
    the estimated misalignment ψ̂ (..., 3) (``D ← exp([ψ̂×]) D``, the EKF's reset), and their σ
    (..., 3) from the misalignment covariance ``P_psi`` (..., 3, 3) through the Euler angles'
    Jacobian in ψ (central differences of 1 µrad; yaw wrapped)."""
    q = quat_multiply(quat_from_rotvec(psi_hat), q_ned_from_body)
    C = C_from_quat(q / np.linalg.norm(q, axis=-1, keepdims=True))
    att = euler_from_C_ned_from_body(C)
    h = 1e-6
    J = np.empty(att.shape + (3,))
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        diff = euler_from_C_ned_from_body(C_from_rotvec(d) @ C) - euler_from_C_ned_from_body(C_from_rotvec(-d) @ C)
        J[..., i] = (diff + np.pi) % (2 * np.pi) - np.pi
    J /= 2 * h
    cov = J @ P_psi @ np.swapaxes(J, -1, -2)
    return att, np.sqrt(np.maximum(np.diagonal(cov, axis1=-2, axis2=-1), 0.0))
