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

import importlib
import importlib.util
import os
import sys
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
    P_post_final: np.ndarray | None = None      #: (B, 12, 12) posterior covariance after the last step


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

    q_ins = quat_from_C(C_ned_from_body_ins) if q_ned_from_body_ins is None else np.asarray(q_ned_from_body_ins)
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


#: Realisation-steps per chunk (B × n): the chunk length n = clip(CHUNK_RUN_STEPS // B, …) keeps
#: the chunk's bulk arrays (≈ 2 KB per realisation-step) inside the last-level cache.
CHUNK_RUN_STEPS = 8192
MIN_CHUNK, MAX_CHUNK = 8, CHUNK_STEPS


def chunk_steps(B: int) -> int:
    """Steps advanced per chunk for a batch of B runs (no effect on the numbers)."""
    return int(min(MAX_CHUNK, max(MIN_CHUNK, CHUNK_RUN_STEPS // max(B, 1))))


class _History:
    """The recorded arrays of a batch and the bulk computation of the per-record quantities."""

    def __init__(self, plan: Plan, B: int):
        K, m = plan.n_records, plan.n_meas
        self.out = {name: np.empty((B, K, 12)) for name in RECORDED}
        self.nees = {"prior": np.empty((B, K)), "post": np.empty((B, K))}
        self.innov = np.full((B, K, m), np.nan)
        self.innov_sig = np.full((B, K, m), np.nan)
        self.calib = np.zeros((B, K, 6)) if plan.kind == "ekf" else None

    def write(self, j, truth, PX_prior, PX_post, nu=None, S_diag=None, e_post=None):
        """Records j (index array or int) from truth (B, r, 12), snapshots ``[P ; xᵀ]`` (B, r, 13, 12)."""
        o = self.out
        o["truth"][:, j] = truth
        for tag, PX in (("prior", PX_prior), ("post", PX_post)):
            P, x = PX[..., :12, :], PX[..., 12, :]
            e = x - truth if (tag == "prior" or e_post is None) else e_post
            o[f"error_{tag}"][:, j] = e
            o[f"sigma_{tag}"][:, j] = kalman.sigmas(P)
            shp = e.shape[:-1]
            self.nees[tag][:, j] = normalised_error_squared(e.reshape(-1, 12), P.reshape(-1, 12, 12)).reshape(shp)
        if nu is not None:
            self.innov[:, j] = nu
            self.innov_sig[:, j] = np.sqrt(S_diag)

    def result(self, runs, P_final=None) -> BatchResult:
        return BatchResult(runs=runs, innovation=self.innov, innovation_sigma=self.innov_sig,
                           calibration=self.calib, nees_prior=self.nees["prior"],
                           nees_post=self.nees["post"], P_post_final=P_final, **self.out)


def _draw_soa(generators, n: int, d: int = 3) -> np.ndarray:
    """(d, n, B) standard normals: run b's next (n, d) draws of its own stream."""
    raw = np.empty((len(generators), n, d))
    for b, g in enumerate(generators):
        g.standard_normal((n, d), out=raw[b])
    return np.ascontiguousarray(raw.T)


ENGINES = ("numpy", "numba")


def machine_caches() -> dict[str, int]:
    """Data-cache sizes of this machine in bytes (``L1``, ``L2``, ``L3``; Linux sysfs, else typical
    values) and the number of CPUs sharing the last level (``L3_shared_by``)."""
    out = {"L1": 32 * 2**10, "L2": 2**20, "L3": 8 * 2**20, "L3_shared_by": os.cpu_count() or 1}
    base = "/sys/devices/system/cpu/cpu0/cache"
    try:
        for entry in sorted(os.listdir(base)):
            d = os.path.join(base, entry)
            if not entry.startswith("index"):
                continue
            with open(os.path.join(d, "type")) as fh:
                if fh.read().strip() == "Instruction":
                    continue
            with open(os.path.join(d, "level")) as fh:
                level = int(fh.read())
            with open(os.path.join(d, "size")) as fh:
                txt = fh.read().strip().upper()
            size = int(txt.rstrip("KMG")) * {"K": 2**10, "M": 2**20, "G": 2**30}.get(txt[-1], 1)
            out[f"L{level}"] = size
            if level == 3:
                try:
                    with open(os.path.join(d, "shared_cpu_list")) as fh:
                        cpus = 0
                        for part in fh.read().strip().split(","):
                            lo, _, hi = part.partition("-")
                            cpus += int(hi or lo) - int(lo) + 1
                        out["L3_shared_by"] = max(1, cpus)
                except (OSError, ValueError):
                    pass
    except (OSError, ValueError):
        pass
    return out


def working_bytes_per_run(plan: Plan, engine: str | None = None) -> int:
    """Memory one run of a batch touches at every step, besides its recorded history (bytes).

    numpy: ``[P ; xᵀ]`` with the update/predict buffers (≈ 8 KB) plus its share of the chunk
    arrays (≈ 2 KB per realisation-step of the chunk, CHUNK_RUN_STEPS per batch). numba: the lane
    block is a fixed NUMBA_LANES runs whatever the batch, so only the state and the chunk's draws.
    """
    m = plan.n_meas
    kf = 8 * (4 * 13 * 12 + 3 * 13 * 2 * m + 12 * 12)
    if engine_name(engine) == "numba":
        return 8 * (13 * 12 + 24) + 8 * 6 * plan.n_sub * NUMBA_CHUNK
    return kf + 2048 * CHUNK_RUN_STEPS // 512


def engine_name(requested: str | None = None) -> str:
    """The engine ``run_batch`` uses: ``numba`` when numba is installed (``pip install
    insalign[fast]``), else ``numpy``; ``INSALIGN_ENGINE=numpy|numba`` (or ``requested``) forces one.

    Only availability is checked (numba is not imported here: a parent process that merely
    plans the batches does not pay numba's ~100 MiB); the kernels are loaded by ``run_batch``,
    which falls back to numpy in automatic mode should that fail.
    """
    want = (requested or os.environ.get("INSALIGN_ENGINE", "auto")).lower()
    if want not in ("auto",) + ENGINES:
        raise ValueError(f"engine must be auto, numpy or numba, not {want!r}")
    if want == "numpy":
        return "numpy"
    if _numba_available():
        return "numba"
    if want == "numba":
        raise ImportError("INSALIGN_ENGINE=numba but numba is not installed: pip install 'insalign[fast]'")
    return "numpy"


def _numba_available() -> bool:
    name = f"{__package__}._numba_kernels"
    if name in sys.modules:
        return sys.modules[name] is not None
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):
        return False


#: Runs per vectorised lane block of the numba kernel (a multiple of the SIMD width). Passed to
#: the kernel at run time on purpose: with a compile-time count LLVM unrolls the lane loops
#: completely and then no longer vectorises them.
NUMBA_LANES = 64


def run_batch(plan: Plan, runs: np.ndarray, engine: str | None = None) -> BatchResult:
    """Simulate and filter the runs ``runs`` (global indices) in lock-step.

    ``engine``: ``"numpy"``, ``"numba"`` or None (automatic, see :func:`engine_name`). Both
    engines give the same results to rounding (1e-12 relative) and each is bit-identical
    whatever the batch.
    """
    runs = np.asarray(runs, dtype=np.int64)
    B = len(runs)
    seed = plan.scenario.monte_carlo.seed
    streams = [run_streams(seed, int(r)) for r in runs]

    bias, drift = draw_truth(plan, [s["truth"] for s in streams])
    n_samples = (plan.n_triad if plan.scenario.ins.alignment != "given" else 0) + plan.n_sub * plan.n_steps
    imu = ImuSimulator(plan, [s["imu"] for s in streams], bias, drift, total_samples=n_samples)
    ins = StrapdownINS(initial_attitude(plan, imu), plan.gravity_ned, plan.earth_rate_ned_rps,
                       plan.step_dt_s)
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s)
    meas = kalman.Measurement(measurement_matrix(plan), measurement_variances(plan))
    kf = kalman.StructuredKF(plan.P0, B, plan.qd_sigma ** 2, meas)
    hist = _History(plan, B)

    # record 0: the initial condition (x̂ = 0)
    t0 = np.empty((B, 12))
    t0[:, 0:3] = ins.v_ned
    t0[:, 3:6] = misalignment(ins.C_ned_from_body, plan.q_ned_from_body, ins.q_ned_from_body)
    t0[:, 6:9] = bias - 0.0
    t0[:, 9:12] = drift - 0.0
    PX0 = kf.PX.copy()
    hist.write(0, t0, PX0, PX0)

    ctx = _Context(plan, streams, imu, ins, disc, kf, hist, bias, drift)
    use = engine_name(engine)
    if use == "numba":
        try:
            importlib.import_module(f"{__package__}._numba_kernels")
        except ImportError:
            if (engine or os.environ.get("INSALIGN_ENGINE", "auto")).lower() == "numba":
                raise
            use = "numpy"                                  # automatic mode: numba is broken here
    if use == "numba":
        _run_numba(ctx)
    else:
        (_run_ekf if plan.kind == "ekf" else _run_lkf)(ctx)
    return hist.result(runs, kf.P.copy())


@dataclass
class _Context:
    plan: Plan
    streams: list
    imu: ImuSimulator
    ins: StrapdownINS
    disc: Discretisation
    kf: kalman.StructuredKF
    hist: _History
    bias: np.ndarray
    drift: np.ndarray

    def aiding_noise(self, n: int):
        """Velocity- and magnetometer-noise draws of the next n steps, (3, n, B) each (or None)."""
        p = self.plan
        vel = mag = None
        if p.velocity_noise_mps > 0:
            vel = _draw_soa([s["velocity"] for s in self.streams], n)
            vel *= p.velocity_noise_mps
        if p.magnetometer:
            mag = _draw_soa([s["mag"] for s in self.streams], n)
            mag *= p.mag_sigma_nT
            mag += (p.C_body_from_ned @ p.mag_field_ned_nT)[:, None, None]
        return vel, mag

    def measurements(self, v: np.ndarray, C: np.ndarray, vel_noise, mag_meas) -> np.ndarray:
        """z (m, n, B) from the INS velocity v (3, n, B) and attitude C (3, 3, n, B) after each step."""
        p = self.plan
        z = np.empty((p.n_meas,) + v.shape[1:])
        np.copyto(z[0:3], v)
        if vel_noise is not None:
            z[0:3] += vel_noise
        if mag_meas is not None:
            # NED residual D_p^b m̃_b − m_NED = [m_NED×] ψ + noise
            for i in range(3):
                zi = z[3 + i]
                np.multiply(C[i, 0], mag_meas[0], out=zi)
                zi += C[i, 1] * mag_meas[1]
                zi += C[i, 2] * mag_meas[2]
                zi -= p.mag_field_ned_nT[i]
        return z


def _run_lkf(ctx: _Context) -> None:
    """LKF: the INS does not depend on the filter, so each chunk runs the strapdown for n steps
    in bulk first, then the filter step by step; per-record quantities are computed in bulk."""
    plan, ins, kf, hist = ctx.plan, ctx.ins, ctx.kf, ctx.hist
    B, re = kf.PX.shape[0], plan.record_every
    nmax = chunk_steps(B)
    G, GT = ctx.disc.new_rows((nmax, B))
    r_max = nmax // re + 1
    snap_prior = np.empty((r_max, B, 13, 12))
    snap_post = np.empty((r_max, B, 13, 12))
    snap_nu = np.empty((r_max, B, plan.n_meas))
    snap_S = np.empty((r_max, B, plan.n_meas))
    k = 0
    while k < plan.n_steps:
        n = min(nmax, plan.n_steps - k)
        inc = ctx.imu.increments_soa(n)
        vel_noise, mag_meas = ctx.aiding_noise(n)
        q, C, v = ins.advance(inc[0:3], inc[3:6])
        ctx.disc.transition_rows(C[:, :, :n], G[:n], GT[:n])   # linearised at D_p,INS,k−1^b
        z = ctx.measurements(v, C[:, :, 1:], vel_noise, mag_meas).transpose(1, 2, 0)   # (n, B, m)
        rec_i = []
        for i in range(n):
            kf.predict(G[i], GT[i])
            if (k + i + 1) % re == 0:
                r = len(rec_i)
                rec_i.append(i)
                np.copyto(snap_prior[r], kf.PX)
                S, nu = kf.update(z[i])
                np.copyto(snap_post[r], kf.PX)
                np.copyto(snap_nu[r], nu)
                np.copyto(snap_S[r], np.diagonal(S, axis1=1, axis2=2))
            else:
                kf.update(z[i])
        if rec_i:
            r = len(rec_i)
            li = np.asarray(rec_i)
            truth = np.empty((B, r, 12))
            truth[..., 0:3] = v[:, li].T
            q_rec = q[:, li].T                                     # (B, r, 4)
            truth[..., 3:6] = misalignment(None, plan.q_ned_from_body, q_rec)
            truth[..., 6:9] = (ctx.bias - 0.0)[:, None]
            truth[..., 9:12] = (ctx.drift - 0.0)[:, None]
            j = (k + li + 1) // re
            hist.write(j, truth, snap_prior[:r].swapaxes(0, 1), snap_post[:r].swapaxes(0, 1),
                       snap_nu[:r].swapaxes(0, 1), snap_S[:r].swapaxes(0, 1))
        k += n


def _run_ekf(ctx: _Context) -> None:
    """EKF with reset: the INS uses the calibrated increments and is corrected by the filter,
    so the strapdown advances one step at a time between filter updates."""
    plan, ins, kf, hist = ctx.plan, ctx.ins, ctx.kf, ctx.hist
    B, re, T = kf.PX.shape[0], plan.record_every, plan.imu_dt_s
    q_true = plan.q_ned_from_body
    calib = np.zeros((B, 6))          # accumulated [Σ∇̂, Σε̂]
    G, GT = ctx.disc.new_rows((B,))
    x = kf.x
    nmax = chunk_steps(B)
    k = 0
    while k < plan.n_steps:
        n = min(nmax, plan.n_steps - k)
        inc = ctx.imu.increments_soa(n)
        vel_noise, mag_meas = ctx.aiding_noise(n)
        for i in range(n):
            k += 1
            ctx.disc.transition_rows(ins._C, G, GT)               # linearised at D_p,INS,k−1^b
            cT = (calib * T).T[:, None, None, :]                  # calibrated increments
            a = inc[0:3, i : i + 1] - cT[3:6]
            f = inc[3:6, i : i + 1] - cT[0:3]
            _, C, v = ins.advance(a, f)
            kf.predict(G, GT)
            z = ctx.measurements(v, C[:, :, 1:], None if vel_noise is None else vel_noise[:, i : i + 1],
                                 None if mag_meas is None else mag_meas[:, i : i + 1])[:, 0].T
            rec = k % re == 0
            if rec:
                truth = np.empty((B, 12))
                truth[:, 0:3] = ins.v_ned
                truth[:, 3:6] = misalignment(None, q_true, ins.q_ned_from_body)
                truth[:, 6:9] = ctx.bias - calib[:, 0:3]
                truth[:, 9:12] = ctx.drift - calib[:, 3:6]
                prior = kf.PX.copy()
            S, nu = kf.update(z)
            e_post = None
            if k % plan.reset_every == 0:
                _reset(ins, x, calib, plan.zupt)
                if rec:
                    e_post = _ekf_post_error(ins, q_true, truth, ctx.bias, ctx.drift, calib)
            if rec:
                j = k // re
                hist.write(j, truth, prior, kf.PX, nu, np.diagonal(S, axis1=1, axis2=2), e_post)
                hist.calib[:, j] = calib


#: Steps per call of the compiled kernel (no effect on the numbers).
NUMBA_CHUNK = 128


def _run_numba(ctx: _Context) -> None:
    """Both filters with the compiled kernel (:mod:`insalign._numba_kernels`): one call per chunk
    advances every run; the per-record quantities are computed in bulk as on the numpy path."""
    from . import _numba_kernels as nk
    from .strapdown import ANCHOR, CONING_4

    plan, ins, kf, hist, imu, disc = ctx.plan, ctx.ins, ctx.kf, ctx.hist, ctx.imu, ctx.disc
    if np.any(disc.Gamma[3:6, 0:3]) or np.any(disc.Phi_A[3:6, 0:3]):   # the kernel skips these zeros
        (_run_ekf if plan.kind == "ekf" else _run_lkf)(ctx)
        return
    B, re, m = kf.PX.shape[0], plan.record_every, plan.n_meas
    ekf = plan.kind == "ekf"
    q = np.ascontiguousarray(ins._q.T)
    C = np.ascontiguousarray(ins._C.transpose(2, 0, 1))
    p = np.ascontiguousarray(ins._p.T)
    v = np.ascontiguousarray(ins._v.T)
    j_anchor = ins._j
    PX = kf.PX
    calib = np.zeros((B, 6))
    mean = np.ascontiguousarray(imu._mean_soa[:, 0, :].T)
    nav = np.ascontiguousarray(ins._nav.T)
    tw = ins._two_omega
    A1, A2 = np.ascontiguousarray(tw[[1, 2, 0]]), np.ascontiguousarray(tw[[2, 0, 1]])
    meas = kf.meas
    r_max = NUMBA_CHUNK // re + 1
    rec = {"prior": np.empty((B, r_max, 13, 12)), "post": np.empty((B, r_max, 13, 12)),
           "nu": np.empty((B, r_max, m)), "S": np.empty((B, r_max, m)),
           "q": np.empty((B, r_max, 4)), "v": np.empty((B, r_max, 3))}
    re_ekf = r_max if ekf else 0
    rec.update(calib=np.empty((B, re_ekf, 6)), q_post=np.empty((B, re_ekf, 4)),
               calib_post=np.empty((B, re_ekf, 6)))
    none3 = np.empty((B, 0, 3))
    q_true = plan.q_ned_from_body
    lanes = int(min(NUMBA_LANES, -(-B // 8) * 8))       # speed only: every lane is independent
    k = 0
    while k < plan.n_steps:
        n = min(NUMBA_CHUNK, plan.n_steps - k)
        raw = np.ascontiguousarray(imu._draw(plan.n_sub * n))
        vel_noise, mag_meas = ctx.aiding_noise(n)
        vel_noise = none3 if vel_noise is None else np.ascontiguousarray(vel_noise.T)
        mag_meas = none3 if mag_meas is None else np.ascontiguousarray(mag_meas.T)
        j_anchor = nk.chunk(
            raw, imu.sigma, mean, imu.T, ins.coning, CONING_4, nav, ANCHOR, j_anchor,
            np.asarray(ins._zeta, float), A1, A2, ins.g_ned, ins.dt, disc.Phi_A, disc.Gamma, kf.qd,
            meas.Hc, meas.c, meas.direct, meas.R, vel_noise, vel_noise.shape[1] > 0,
            mag_meas, mag_meas.shape[1] > 0, np.zeros(3) if plan.mag_field_ned_nT is None else plan.mag_field_ned_nT,
            ekf, plan.reset_every, plan.zupt, k, re, q, C, p, v, PX, calib,
            rec["prior"], rec["post"], rec["nu"], rec["S"], rec["q"], rec["v"], rec["calib"],
            rec["q_post"], rec["calib_post"], lanes)
        steps = np.arange(k + 1, k + n + 1)
        ks = steps[steps % re == 0]
        r = len(ks)
        if r:
            truth = np.empty((B, r, 12))
            truth[..., 0:3] = rec["v"][:, :r]
            truth[..., 3:6] = misalignment(None, q_true, rec["q"][:, :r])
            if ekf:
                truth[..., 6:9] = ctx.bias[:, None] - rec["calib"][:, :r, 0:3]
                truth[..., 9:12] = ctx.drift[:, None] - rec["calib"][:, :r, 3:6]
            else:
                truth[..., 6:9] = (ctx.bias - 0.0)[:, None]
                truth[..., 9:12] = (ctx.drift - 0.0)[:, None]
            post = rec["post"][:, :r]
            e_post = None
            if ekf:
                e_post = post[..., 12, :] - truth
                reset = (ks % plan.reset_every) == 0
                if reset.any():
                    cp = rec["calib_post"][:, :r][:, reset]
                    e_post[:, reset, 0:3] = -truth[:, reset, 0:3]
                    e_post[:, reset, 3:6] = -misalignment(None, q_true, rec["q_post"][:, :r][:, reset])
                    e_post[:, reset, 6:9] = cp[..., 0:3] - ctx.bias[:, None]
                    e_post[:, reset, 9:12] = cp[..., 3:6] - ctx.drift[:, None]
            j = ks // re
            hist.write(j, truth, rec["prior"][:, :r], post, rec["nu"][:, :r], rec["S"][:, :r], e_post)
            if ekf:
                hist.calib[:, j] = rec["calib_post"][:, :r]
        k += n


def normalised_error_squared(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """NEES ``eᵀ P⁻¹ e`` per run, (B,), with the full covariance (Bar-Shalom et al. §5.4).

    Symmetric Gaussian elimination of ``[P | e]`` without pivoting, elementwise over the runs
    (fixed order): ``eᵀ P⁻¹ e = Σ_j ẽ_j² / d_j`` with the pivots d_j of ``P = L D Lᵀ`` and
    ``ẽ = L⁻¹ e``. A run whose P is not numerically positive definite (a pivot ≤ 0) falls back
    to ``np.linalg.solve`` for that run alone.
    """
    e = np.asarray(e, float)
    P = np.asarray(P, float)
    N, n = e.shape
    A = np.empty((n, n + 1, N))
    A[:, :n] = P.transpose(1, 2, 0)
    A[:, n] = e.T
    out = np.zeros(N)
    ok = np.ones(N, dtype=bool)
    t = np.empty((n, n + 1, N))
    with np.errstate(divide="ignore", invalid="ignore"):
        for j in range(n):
            d = A[j, j]
            ok &= d > 0
            row = A[j, j + 1 :]                                  # (n − j, N), includes e
            out += row[-1] * row[-1] / d
            if j + 1 < n:
                col = A[j + 1 : n, j] / d                        # (n − j − 1, N)
                tt = t[: n - j - 1, : n - j]
                np.multiply(col[:, None], row[None], out=tt)
                A[j + 1 : n, j + 1 :] -= tt
    if not ok.all():
        bad = np.flatnonzero(~ok)
        for b in bad:
            out[b] = e[b] @ np.linalg.solve(P[b], e[b])
    return out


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
