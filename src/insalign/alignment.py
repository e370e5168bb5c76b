"""The alignment loop: IMU → TRIAD → strapdown INS → Kalman filter, for a batch of runs.

All runs of a batch advance in lock-step as arrays with a leading run axis B. Randomness per
run r comes only from ``SeedSequence(seed).spawn(runs)[r]``, itself split into independent
child streams (IMU noise, magnetometer noise, truth draws), so switching the magnetometer on
does not change the IMU noise of a run.

Recorded per run and record (state order of :data:`insalign.STATE_NAMES`, SI):

* ``truth`` — the true error state ``[V_INS, Ψ_k, ∇_b, ε_b]`` (for the EKF, the residual
  bias and drift left after the accumulated calibration);
* ``error_prior`` / ``error_post`` — estimate minus truth, ``e = x̂ − x``, before and after the
  measurement update (assignment: ``e_ΔV = ΔV̂ − V_INS``, ``e_ψ = ψ̂ − Ψ_k`` …);
* ``sigma_prior`` / ``sigma_post`` — ``√diag P`` before and after the update;
* ``innovation`` / ``innovation_sigma`` — ν and ``√diag S`` of the update;
* ``nees_prior`` / ``nees_post`` — normalised estimation error squared ``eᵀ P⁻¹ e`` (full P).

Ψ_k is the exact rotation vector of ``D_t^p``: ``D_p,INS,k^b D_b^t = exp(−[Ψ_k×]) ≈ I − [Ψ_k×]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kalman
from .error_model import Discretisation
from .imu import ImuSimulator
from .plan import Plan
from .rotations import C_from_rotvec, quat_conjugate, quat_multiply, rotvec_from_quat, skew
from .strapdown import StrapdownINS
from .triad import triad_from_increments

#: Navigation steps whose noise is drawn in one call per run (fixed: the draw layout of a run
#: must not depend on the batch).
CHUNK_STEPS = 64

RECORDED = ("truth", "error_prior", "error_post", "sigma_prior", "sigma_post")


def run_seed_sequence(seed: int, run: int) -> np.random.SeedSequence:
    """``SeedSequence(seed).spawn(runs)[run]``, built directly (identical object state)."""
    return np.random.SeedSequence(seed, spawn_key=(run,))


STREAMS = ("imu", "mag", "truth", "velocity")


def run_streams(seed: int, run: int) -> dict[str, np.random.Generator]:
    """Independent generators of one run: IMU noise, magnetometer noise, truth draws and the
    velocity-measurement noise (child i of the run's SeedSequence, in the order of STREAMS)."""
    children = run_seed_sequence(seed, run).spawn(len(STREAMS))
    return {name: np.random.Generator(np.random.PCG64(c)) for name, c in zip(STREAMS, children, strict=True)}


@dataclass
class BatchResult:
    """Histories of a batch of runs, arrays shaped (B, K, ·)."""

    runs: np.ndarray
    truth: np.ndarray
    error_prior: np.ndarray
    error_post: np.ndarray
    sigma_prior: np.ndarray
    sigma_post: np.ndarray
    innovation: np.ndarray
    innovation_sigma: np.ndarray
    nees_prior: np.ndarray | None = None
    nees_post: np.ndarray | None = None
    calibration: np.ndarray | None = None


def draw_truth(plan: Plan, generators) -> tuple[np.ndarray, np.ndarray]:
    """True ∇_b and ε_b of each run (B, 3): the scenario's fixed values, plus a Gaussian draw
    from the run's own truth stream in drawn-truth mode (``imu.*_sigma_*``)."""
    B = len(generators)
    bias = np.broadcast_to(plan.accel_bias_body, (B, 3)).copy()
    drift = np.broadcast_to(plan.gyro_drift_body, (B, 3)).copy()
    if plan.truth_mode == "drawn":
        z = np.stack([g.standard_normal(6) for g in generators])   # same 6 draws per run always
        if plan.accel_bias_sigma is not None:
            bias += plan.accel_bias_sigma * z[:, 0:3]
        if plan.gyro_drift_sigma is not None:
            drift += plan.gyro_drift_sigma * z[:, 3:6]
    return bias, drift


def misalignment(C_ned_from_body_ins: np.ndarray, q_ned_from_body_true: np.ndarray,
                 q_ned_from_body_ins: np.ndarray | None = None) -> np.ndarray:
    """Ψ (rad, NED) of the computed frame: ``D_p^b D_b^t = exp(−[Ψ×])``; shape (B, 3)."""
    from .rotations import quat_from_C

    q_ins = quat_from_C(C_ned_from_body_ins) if q_ned_from_body_ins is None else q_ned_from_body_ins
    # D_p^t = D_p^b D_b^t  ↔  q_ins ⊗ q_true*
    return -rotvec_from_quat(quat_multiply(q_ins, quat_conjugate(q_ned_from_body_true)))


def measurement_matrix(plan: Plan) -> np.ndarray:
    """H: velocity ``[I 0]`` and, with the magnetometer, ``[0 [m_NED×] 0 0]`` (NED residual)."""
    H = np.zeros((plan.n_meas, 12))
    H[0:3, 0:3] = np.eye(3)
    if plan.magnetometer:
        H[3:6, 3:6] = skew(plan.mag_field_ned_nT)
    return H


def measurement_variances(plan: Plan) -> np.ndarray:
    R = np.full(plan.n_meas, plan.velocity_sigma_mps ** 2)
    if plan.magnetometer:
        R[3:6] = plan.mag_sigma_nT ** 2
    return R


def initial_attitude(plan: Plan, imu: ImuSimulator) -> np.ndarray:
    """Initial INS attitude ``C_ned_from_body`` (B, 3, 3): TRIAD over the window, or given ψ0."""
    B = len(imu.generators)
    C_true = plan.C_body_from_ned.T
    if plan.scenario.ins.alignment == "given":
        # D_p^b = D_p^t D_t^b with D_p^t = exp(−[ψ0×])
        C0 = C_from_rotvec(-plan.initial_misalignment_rad) @ C_true
        return np.broadcast_to(C0, (B, 3, 3)).copy()
    dtheta, dv = imu.increments(plan.n_triad)
    return triad_from_increments(dtheta, dv, plan.imu_dt_s, plan.gravity_ned, plan.earth_rate_ned_rps)


def run_batch(plan: Plan, runs: np.ndarray) -> BatchResult:
    """Simulate and filter the runs ``runs`` (global indices) in lock-step."""
    runs = np.asarray(runs, dtype=np.int64)
    B, K, m = len(runs), plan.n_records, plan.n_meas
    seed = plan.scenario.monte_carlo.seed
    streams = [run_streams(seed, int(r)) for r in runs]

    bias, drift = draw_truth(plan, [s["truth"] for s in streams])
    imu = ImuSimulator(plan, [s["imu"] for s in streams], bias, drift)
    ins = StrapdownINS(initial_attitude(plan, imu), plan.gravity_ned, plan.earth_rate_ned_rps,
                       plan.step_dt_s)
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s)
    H = measurement_matrix(plan)
    R = measurement_variances(plan)
    Qd = plan.qd_sigma ** 2
    ekf = plan.kind == "ekf"
    q_true = plan.q_ned_from_body

    x = np.zeros((B, 12))
    P = np.broadcast_to(plan.P0, (B, 12, 12)).copy()
    calib = np.zeros((B, 6))          # accumulated [Σ∇̂, Σε̂] (EKF)
    Phi = np.zeros((B, 12, 12))
    Phi[:, 6:, 6:] = np.eye(6)

    out = {name: np.empty((B, K, 12)) for name in RECORDED}
    nees = {"prior": np.empty((B, K)), "post": np.empty((B, K))}
    innov = np.full((B, K, m), np.nan)
    innov_sig = np.full((B, K, m), np.nan)
    calib_hist = np.zeros((B, K, 6)) if ekf else None

    def truth_now() -> np.ndarray:
        t = np.empty((B, 12))
        t[:, 0:3] = ins.v_ned
        t[:, 3:6] = misalignment(ins.C_ned_from_body, q_true, ins.q_ned_from_body)
        t[:, 6:9] = bias - calib[:, 0:3]
        t[:, 9:12] = drift - calib[:, 3:6]
        return t

    t0 = truth_now()
    s0 = kalman.sigmas(P)
    for name, val in (("truth", t0), ("error_prior", x - t0), ("error_post", x - t0),
                      ("sigma_prior", s0), ("sigma_post", s0)):
        out[name][:, 0] = val
    nees["prior"][:, 0] = nees["post"][:, 0] = normalised_error_squared(x - t0, P)
    mag_field = plan.mag_field_ned_nT
    mag_true_body = None if mag_field is None else plan.C_body_from_ned @ mag_field

    T = plan.imu_dt_s
    k = 0
    while k < plan.n_steps:
        n = min(CHUNK_STEPS, plan.n_steps - k)
        dtheta, dv = imu.increments(4 * n)
        dtheta = dtheta.reshape(B, n, 4, 3)
        dv = dv.reshape(B, n, 4, 3)
        if plan.magnetometer:
            mag_noise = np.empty((B, n, 3))
            for b, s in enumerate(streams):
                s["mag"].standard_normal((n, 3), out=mag_noise[b])
            mag_meas = mag_true_body + plan.mag_sigma_nT * mag_noise
        if plan.velocity_noise_mps > 0:
            vel_noise = np.empty((B, n, 3))
            for b, s in enumerate(streams):
                s["velocity"].standard_normal((n, 3), out=vel_noise[b])
            vel_noise *= plan.velocity_noise_mps
        for i in range(n):
            k += 1
            disc.transition(ins.C_ned_from_body, out=Phi)        # linearised at D_p,INS,k−1^b
            a, f = dtheta[:, i], dv[:, i]
            if ekf:                                              # calibrated increments
                f = f - calib[:, None, 0:3] * T
                a = a - calib[:, None, 3:6] * T
            ins.step(a, f)
            x, P = kalman.predict(x, P, Phi, Qd)
            truth = truth_now()
            z = np.empty((B, m))
            z[:, 0:3] = ins.v_ned
            if plan.velocity_noise_mps > 0:
                z[:, 0:3] += vel_noise[:, i]
            if plan.magnetometer:
                # NED residual D_p^b m̃_b − m_NED = [m_NED×] ψ + noise
                z[:, 3:6] = np.matmul(ins.C_ned_from_body, mag_meas[:, i, :, None])[..., 0] - mag_field
            nu = z - np.matmul(H, x[..., None])[..., 0]
            rec = k % plan.record_every == 0
            if rec:
                j = k // plan.record_every
                out["truth"][:, j] = truth
                out["error_prior"][:, j] = x - truth
                out["sigma_prior"][:, j] = kalman.sigmas(P)
                nees["prior"][:, j] = normalised_error_squared(out["error_prior"][:, j], P)
            x, P, S = kalman.update(x, P, nu, H, R)
            if rec:
                out["error_post"][:, j] = x - truth
                out["sigma_post"][:, j] = kalman.sigmas(P)
                innov[:, j] = nu
                innov_sig[:, j] = np.sqrt(np.diagonal(S, axis1=-2, axis2=-1))
            if ekf and k % plan.reset_every == 0:
                _reset(ins, x, calib, plan.zupt)
                if rec:
                    out["error_post"][:, j] = _ekf_post_error(ins, q_true, truth, bias, drift, calib)
            if rec:
                nees["post"][:, j] = normalised_error_squared(out["error_post"][:, j], P)
            if ekf and rec:
                calib_hist[:, j] = calib
    return BatchResult(runs=runs, innovation=innov, innovation_sigma=innov_sig, calibration=calib_hist,
                       nees_prior=nees["prior"], nees_post=nees["post"], **out)


def normalised_error_squared(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """NEES ``eᵀ P⁻¹ e`` per run, (B,), with the full covariance (Bar-Shalom et al. §5.4)."""
    return np.einsum("bi,bi->b", e, np.linalg.solve(P, e[..., None])[..., 0])


def _reset(ins: StrapdownINS, x: np.ndarray, calib: np.ndarray, zupt: bool = True) -> None:
    """EKF reset (assignment Part 2): velocity, attitude correction, accumulated calibration.

    ``zupt`` zeroes the INS velocity as the assignment prescribes; otherwise the estimated
    velocity error is subtracted (the usual error-state reset). P is left unchanged (the reset
    only moves the mean of the error to the origin).
    """
    if not zupt:
        ins.v_ned -= x[:, 0:3]
    ins.reset(misalignment_ned=x[:, 3:6], zero_velocity=zupt)
    calib += x[:, 6:12]
    x[...] = 0.0


def _ekf_post_error(ins, q_true, truth, bias, drift, calib) -> np.ndarray:
    """Errors after reset (assignment Part 2): ``e_ΔV = −V_INS,k``, ``e_ψ`` of the corrected
    attitude, ``e_∇ = Σ∇̂ − ∇_b``, ``e_ε = Σε̂ − ε_b`` — all as estimate (0) minus truth."""
    e = np.empty_like(truth)
    e[:, 0:3] = -truth[:, 0:3]
    e[:, 3:6] = -misalignment(ins.C_ned_from_body, q_true, ins.q_ned_from_body)
    e[:, 6:9] = calib[:, 0:3] - bias
    e[:, 9:12] = calib[:, 3:6] - drift
    return e
