"""Stationary IMU simulator: angular and velocity increments at the IMU rate, body axes.

For a vehicle at rest at a known position (assignment, "Simulação")::

    f_b = (1 + s_a) ⊙ D_b^t (−g_NED) + ∇_b + ∇_v(t) + n_a ,   Δβ_j = f_b T
    ω_b = (1 + s_g) ⊙ D_b^t Ω_NED    + ε_b + ε_v(t) + n_g ,   α_j  = ω_b T

With axis misalignments and k₂ (``imu.*_misalignment_arcsec``, ``imu.accel_k2_ug_per_g2``) the
scale factors become the diagonal of full matrices (docs/imu-model.md §1a)::

    ω̃ = (I + M_g) ω + ε + n_g ,   f̃ = (I + M_a) f + ∇ + k₂ ⊙ f² + n_a

``n_a``, ``n_g`` are white Gaussian sequences with σ per sample (per axis); ``s`` the scale-factor
errors and ``∇_v``, ``ε_v`` the time-varying biases (first-order Gauss–Markov bias instability
plus rate random walk, :class:`BiasWalk`) of the IMU spec (:mod:`insalign.physics.imu_spec`); both are
absent unless the scenario sets them. At rest the scale factor adds a constant, so
``∇_b + s_a ⊙ f`` and ``ε_b + s_g ⊙ ω`` are the *effective* constant biases (:attr:`ImuSimulator.bias`,
:attr:`ImuSimulator.drift`), what the filter's bias states estimate. Each run draws from its own
:class:`numpy.random.Generator`; the draw order of one run never depends on the batch.

:meth:`ImuSimulator.increments` is the plain form; :func:`increments_lanes` the compiled
per-lane form the engine uses (same arithmetic, from the same raw draws :meth:`ImuSimulator.draw`
and the same :meth:`ImuSimulator.variation`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from insalign.core.jit import kernel
from insalign.core.rotations import quat_from_C
from insalign.physics.imu_source import ImuSource
from insalign.physics.motion import sensed_rates
from insalign.physics.sensor_model import calibration_gain, draw_calibration_terms

if TYPE_CHECKING:        # a type only: importing imu_spec (scipy.linalg) here would slow the CLI's start
    from insalign.physics.imu_spec import SensorSpec


@dataclass(frozen=True)
class ImuSite:
    """What the simulator needs of the site, the attitude and the sensor (SI, NED; the plan builds
    it, ``Plan.imu_site``)."""

    T: float                            #: IMU sample period, s
    C_body_from_ned: np.ndarray         #: (3, 3) the true attitude at the start ``D_b^t``
    gravity_ned: np.ndarray             #: (3,) g_NED, m/s²
    earth_rate_ned_rps: np.ndarray      #: (3,) Ω_NED, rad/s
    noise: np.ndarray                   #: (6,) white-noise σ per sample [gyro | accel], rad/s, m/s²
    motion: object | None = None        #: a turntable profile (:mod:`insalign.physics.motion`), None: at rest
    #: samples spent at the first attitude before navigation starts (the coarse window, 0 when given)
    samples_before_navigation: int = 0
    #: sway / rocking of the base (:class:`insalign.physics.base_motion.BaseMotionSpec`), None: still
    base_motion: object | None = None
    #: (3,) the mean roll, pitch, yaw the base sways about, rad
    euler_mean_rad: np.ndarray | None = None


@dataclass(frozen=True)
class ImuTruth:
    """The true constant sensor errors of a batch and how each run draws them (SI, body axes; the
    plan builds it, ``Plan.imu_truth``)."""

    accel_bias_body: np.ndarray                  #: (3,) the fixed part of ∇_b, m/s²
    gyro_drift_body: np.ndarray                  #: (3,) the fixed part of ε_b, rad/s
    #: each run draws 6 standard normals from its ``truth`` stream (drawn-truth mode), whether or
    #: not a σ below is set: the draw order never depends on which terms are random
    drawn: bool = False
    accel_bias_sigma: np.ndarray | None = None   #: (3,) σ of the drawn part of ∇_b, m/s²; None: none
    gyro_drift_sigma: np.ndarray | None = None   #: (3,) σ of the drawn part of ε_b, rad/s; None: none


def true_specific_force_body(site: ImuSite) -> np.ndarray:
    """Specific force the accelerometers sense at rest, body axes, m/s²: ``D_b^t (−g_NED)``.

    Parameters
    ----------
    site : ImuSite
        Its ``C_body_from_ned`` (3, 3) ``D_b^t`` and ``gravity_ned`` (3,) g_NED, m/s².

    Returns
    -------
    ndarray, shape (3,)
        f_b, body axes, m/s².
    """
    return site.C_body_from_ned @ (-site.gravity_ned)


def true_angular_rate_body(site: ImuSite) -> np.ndarray:
    """Angular rate the gyros sense at rest (Earth rate), body axes, rad/s: ``D_b^t Ω_NED``.

    Parameters
    ----------
    site : ImuSite
        Its ``C_body_from_ned`` (3, 3) ``D_b^t`` and ``earth_rate_ned_rps`` (3,) Ω_NED, rad/s.

    Returns
    -------
    ndarray, shape (3,)
        ω_b, body axes, rad/s.
    """
    return site.C_body_from_ned @ site.earth_rate_ned_rps


class ImuSimulator(ImuSource):
    """Increments for a batch of runs, drawn chunk by chunk: the engine's
    :class:`~insalign.physics.imu_source.ImuSource` of a Monte Carlo batch.

    Parameters
    ----------
    site : ImuSite
    generators : list of numpy.random.Generator
        One stream per run (leading axis of every output).
    accel_bias_body, gyro_drift_body : ndarray, shape (B, 3)
        True turn-on ∇_b (m/s²) and ε_b (rad/s) of each run.
    scale_factor : ndarray, shape (B, 6), optional
        Scale-factor errors ``[s_g | s_a]`` of each run (1); None: none.
    walk : BiasWalk, optional
        The time-varying biases; None: constant biases.
    """

    def __init__(self, site: ImuSite, generators, accel_bias_body, gyro_drift_body, total_samples: int | None = None,
                 scale_factor=None, walk: BiasWalk | None = None, base_motion=None, *, misalignment=None, k2=None):
        self.T = site.T
        self.generators = list(generators)
        #: B, the number of runs
        self.n_runs = len(self.generators)
        self.f_true = true_specific_force_body(site)
        self.w_true = true_angular_rate_body(site)
        self.bias = np.asarray(accel_bias_body, float)
        self.drift = np.asarray(gyro_drift_body, float)
        #: the turn-on ∇_b, ε_b themselves (what scale-factor states separate from s ⊙ true value)
        self.bias_turn_on, self.drift_turn_on = self.bias.copy(), self.drift.copy()
        self.scale_factor = None if scale_factor is None else np.asarray(scale_factor, float)
        if scale_factor is not None:                 # at rest: a constant, part of the effective bias
            sf = self.scale_factor
            self.drift = self.drift + sf[:, 0:3] * self.w_true
            self.bias = self.bias + sf[:, 3:6] * self.f_true
        #: (B, 9) the off-diagonal terms ``[M_g xy … zy | M_a yx, zx, zy]`` (1) and (B, 3) k₂ (1/(m/s²));
        #: None: none. At rest they too add constants (their part of the effective bias, kept apart
        #: so that the filter's bias states can be given the part they hold)
        self.misalignment = None if misalignment is None else np.asarray(misalignment, float)
        self.k2 = None if k2 is None else np.asarray(k2, float)
        self.drift_misalignment = self.bias_misalignment = self.bias_k2 = None
        #: (B, 6, 6) I + blockdiag(M_g, M_a) per run when misalignments or k₂ are simulated, else None
        self.gain = None
        if self.misalignment is not None or self.k2 is not None:
            B = len(self.generators)
            sf = np.zeros((B, 6)) if self.scale_factor is None else self.scale_factor
            mis = np.zeros((B, 9)) if self.misalignment is None else self.misalignment
            self.gain = calibration_gain(sf, mis)
            off = self.gain - np.eye(6) * (1.0 + sf)[:, None, :]           # the off-diagonal part
            r0 = np.concatenate([self.w_true, self.f_true])
            moff = off @ r0
            self.drift_misalignment, self.bias_misalignment = moff[:, 0:3], moff[:, 3:6]
            self.drift = self.drift + self.drift_misalignment
            self.bias = self.bias + self.bias_misalignment
            kk = np.zeros((B, 3)) if self.k2 is None else self.k2
            self.bias_k2 = kk * self.f_true**2
            self.bias = self.bias + self.bias_k2
        self.walk = walk
        #: the biases vary in time (a bias walk): the engine records them per step
        self.time_varying_errors = walk is not None
        # turntable motion: the true sensed values change per sample (site.motion); the sample
        # count starts with the TRIAD window, spent at the first attitude
        self.profile = site.motion
        #: the batch's base motion (:class:`insalign.physics.base_motion.BaseMotion`), None: still
        self.base_motion = base_motion
        self._site = site
        self._nav_sample = -int(site.samples_before_navigation)
        #: the time-varying part of the last :meth:`increments` call, (B, n, 6) (None: constant)
        self.last_variation = None
        self.sigma = np.asarray(site.noise, float)
        self.noisy = bool(np.any(self.sigma > 0))
        self._left = total_samples                  # samples still to be used (None: unknown)
        self._buf = np.empty((len(self.generators), 0, 6))
        self._pos = 0

    #: Samples drawn per run and Generator call (amortises the call; a Generator's normal stream
    #: does not depend on how it is split into calls, so this has no effect on the numbers).
    DRAW_BLOCK = 512

    def variation(self, n: int) -> np.ndarray | None:
        """Time-varying sensor errors of the next ``n`` samples, (B, n, 6) ``[ε_v | ∇_v]`` (rad/s,
        m/s²), from the runs' own bias-walk streams; None when the biases are constant."""
        return None if self.walk is None else self.walk.next(n)

    def motion_delta(self, n: int) -> np.ndarray | None:
        """What the IMU senses of the motion over the next ``n`` samples beyond the first attitude:
        ``(1 + s) ⊙ (r_j − r_0)`` with r the true ``[ω_ib^b | f^b]`` (:func:`insalign.physics.motion.sensed_rates`),
        rad/s and m/s²; (n, 6) without scale factors (the same for every run), else (B, n, 6);
        None when static."""
        if self.base_motion is not None:             # the window sways too: every sample moves
            j0 = self._nav_sample
            self._nav_sample += n
            out = self.base_motion.sensed_rates(j0, n, self.T)
            out[..., 0:3] -= self.w_true
            out[..., 3:6] -= self.f_true
            return out
        if self.profile is None:
            return None

        j0 = self._nav_sample
        self._nav_sample += n
        out = np.zeros((n, 6))
        first = max(0, -j0)                              # samples of the TRIAD window: at rest
        if first < n:
            p = self._site
            out[first:] = sensed_rates(self.profile, j0 + first, n - first, self.T, p.earth_rate_ned_rps,
                                       p.gravity_ned)
            out[first:, 0:3] -= self.w_true
            out[first:, 3:6] -= self.f_true
        if self.gain is not None:             # (I + M)(r_j − r_0) and k₂ (f_j² − f_0²) = k₂ d (2 f_0 + d)
            res = np.einsum("bij,nj->bni", self.gain, out)
            if self.k2 is not None:
                d = out[None, :, 3:6]
                res[..., 3:6] += self.k2[:, None, :] * d * (2.0 * self.f_true + d)
            return res
        if self.scale_factor is not None:
            return out[None] * (1.0 + self.scale_factor[:, None, :])
        return out

    def sensor_errors(self, variation: np.ndarray | None = None) -> np.ndarray:
        """Total sensor error at rest (sensed minus true) ``[ε | ∇]`` (B, 6), or (B, r, 6) with the
        time-varying part ``variation`` (B, r, 6) of r chosen samples added."""
        const = np.concatenate([np.broadcast_to(self.drift, (len(self.generators), 3)),
                                np.broadcast_to(self.bias, (len(self.generators), 3))], axis=1)
        return const if variation is None else const[:, None] + variation

    #: a simulator knows its sensor errors and attitude (a recorded log may not)
    has_truth = True
    #: the true attitude is the plan's (``Plan.true_attitude_q``)
    q_true_ned_from_body = None

    def true_motion(self, t_s) -> tuple[np.ndarray, np.ndarray] | None:
        """True ``q_ned_from_body`` (B, r, 4) and IMU velocity (B, r, 3, m/s NED) of each run at
        navigation times t (r,) s on a moving base; None when the base is still."""
        if self.base_motion is None:
            return None
        C, _, _, v, _ = self.base_motion.kinematics(np.asarray(t_s, float))
        return quat_from_C(C), v

    def step_sensor_errors(self, variation: np.ndarray | None, rows) -> np.ndarray | None:
        """:meth:`sensor_errors` (B, r, 6) at the chosen ``rows`` of the chunk ``variation`` of the
        last :meth:`variation` (or :meth:`increments`) call; None when the errors are constant."""
        return None if variation is None else self.sensor_errors(variation[:, rows])

    def step_instability(self, rows) -> np.ndarray | None:
        """The Gauss–Markov part ``[ε_GM | ∇_GM]`` (B, r, 6) of :meth:`step_sensor_errors` at the same
        ``rows`` of the last chunk; None without a bias walk."""
        return None if self.walk is None else self.walk.last_gm[:, rows]

    def current_instability(self) -> np.ndarray:
        """The Gauss–Markov part (B, 6) of :meth:`current_sensor_errors`."""
        return np.zeros((self.n_runs, 6)) if self.walk is None else self.walk.gm.copy()

    def current_sensor_errors(self) -> np.ndarray:
        """:meth:`sensor_errors` (B, 6) of the last sample drawn (before any: the initial state)."""
        if self.walk is None:
            return self.sensor_errors()
        return self.sensor_errors() + (self.walk.gm + self.walk.rw)

    @property
    def mean_rate(self) -> np.ndarray:
        """Noise-free sensed values of each run (B, 6): ``[ω_b + ε_b | f_b + ∇_b]`` (rad/s, m/s²)."""
        B = len(self.generators)
        out = np.empty((B, 6))
        out[:, 0:3] = self.w_true + np.broadcast_to(self.drift, (B, 3))
        out[:, 3:6] = self.f_true + np.broadcast_to(self.bias, (B, 3))
        return out

    def draw(self, n: int) -> np.ndarray:
        """Next ``n`` samples of every run, (B, n, 6) [rate | specific force], before the scaling
        (possibly a view of the draw buffer)."""
        B = len(self.generators)
        if not self.noisy:
            return np.zeros((B, n, 6))
        if self._pos + n <= self._buf.shape[1]:
            out = self._buf[:, self._pos : self._pos + n]
            self._pos += n
            return out
        if self._pos == self._buf.shape[1]:
            self._refill(n)
            if self._buf.shape[1] == n:                 # exactly the request: no copy
                self._pos = n
                return self._buf
            self._pos = n
            return self._buf[:, :n]
        out = np.empty((B, n, 6))
        got = 0
        while got < n:
            if self._pos == self._buf.shape[1]:
                self._refill(n - got)
            take = min(n - got, self._buf.shape[1] - self._pos)
            out[:, got : got + take] = self._buf[:, self._pos : self._pos + take]
            self._pos += take
            got += take
        return out

    def _refill(self, need: int) -> None:
        size = max(need, self.DRAW_BLOCK)
        if self._left is not None:
            size = max(need, min(size, self._left))
            self._left -= size
        if self._buf.shape[1] != size:
            self._buf = np.empty((len(self.generators), size, 6))
        # one (size, 6) draw per run keeps each run's stream independent of the batch layout
        for b, g in enumerate(self.generators):
            g.standard_normal((size, 6), out=self._buf[b])
        self._pos = 0

    def increments(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Next ``n`` increments of every run.

        Returns
        -------
        dtheta : ndarray, shape (B, n, 3)
            Angular increments α_j, rad.
        dv : ndarray, shape (B, n, 3)
            Velocity increments Δβ_j, m/s.
        """
        rate = self.draw(n).copy()
        if self.noisy:
            rate *= self.sigma
        rate += self.mean_rate[:, None, :]
        self.last_variation = self.variation(n)
        if self.last_variation is not None:
            rate += self.last_variation
        moving = self.motion_delta(n)
        if moving is not None:
            rate += moving
        rate *= self.T
        return rate[..., :3], rate[..., 3:]


class BiasWalk:
    """Time-varying sensor biases of a batch, sample by sample at the IMU period T: per channel
    ``[gyro x, y, z | accel x, y, z]`` the sum of

    * a first-order Gauss–Markov process, the exact AR(1) ``g_j = φ g_{j−1} + σ_GM √(1 − φ²) w_j``,
      ``φ = e^{−T/τ_c}``, whose state before the first sample is drawn from its stationary
      N(0, σ_GM²) (:func:`draw_sensor_constants`), and
    * a random walk ``r_j = r_{j−1} + K √T w'_j`` from ``r_0 = 0`` (rate random walk K),

    with w, w' standard normals, 12 per sample and run from the run's own ``bias_walk`` stream
    (one (n, 12) draw per call: a Generator's stream does not depend on how it is split into
    calls, and the recursions carry their state across calls, so the numbers do not depend on
    the chunking).
    """

    def __init__(self, spec, T: float, generators, gm_initial_normals):
        self.generators = list(generators)
        self.phi = spec.gm_phi(T)
        gm = np.where(np.isfinite(spec.gm_tau_s), spec.gm_sigma, 0.0)
        self.c = gm * np.sqrt(1.0 - self.phi**2)
        self.k = spec.rrw * math.sqrt(T)
        self.gm = np.asarray(gm_initial_normals, float) * gm            # (B, 6), state before sample 1
        self.rw = np.zeros_like(self.gm)

    def next(self, n: int) -> np.ndarray:
        """The next ``n`` samples' biases (B, n, 6), rad/s and m/s²."""
        from scipy.signal import lfilter

        B = len(self.generators)
        w = np.empty((B, n, 12))
        for b, g in enumerate(self.generators):
            g.standard_normal((n, 12), out=w[b])
        out = np.empty((B, n, 6))
        self.last_gm = np.empty((B, n, 6))                 #: the Gauss–Markov part of the chunk
        for ch in range(6):
            # y_j = c w_j + φ y_{j−1}: lfilter's recursion with the carried state zi = φ y_prev
            gm, _ = lfilter([1.0], [1.0, -self.phi[ch]], self.c[ch] * w[:, :, ch], axis=1,
                            zi=(self.phi[ch] * self.gm[:, ch])[:, None])
            rw, _ = lfilter([1.0], [1.0, -1.0], self.k[ch] * w[:, :, 6 + ch], axis=1, zi=self.rw[:, ch, None])
            self.gm[:, ch], self.rw[:, ch] = gm[:, -1], rw[:, -1]
            out[:, :, ch] = gm + rw
            self.last_gm[:, :, ch] = gm
        return out


def draw_sensor_constants(spec: SensorSpec, generators) -> tuple[np.ndarray, np.ndarray]:
    """Per-run constants of the IMU spec from each run's ``sensor`` stream (12 normals per run,
    always, whichever terms are set).

    Parameters
    ----------
    spec : SensorSpec
        The IMU error model (SI): its ``scale_factor`` and ``scale_factor_sigma`` (6,) ``[gyro | accel]``, 1.
    generators : list of numpy.random.Generator
        Each run's ``sensor`` stream.

    Returns
    -------
    scale_factor : ndarray, shape (B, 6)
        ``[s_g | s_a]`` = fixed + σ z, 1 (body axes).
    gm_normals : ndarray, shape (B, 6)
        Standard normals of the Gauss–Markov initial states (scaled by :class:`BiasWalk`).
    """
    z = np.stack([g.standard_normal(12) for g in generators]) if len(generators) else np.zeros((0, 12))
    return spec.scale_factor + spec.scale_factor_sigma * z[:, 0:6], z[:, 6:12]


def make_simulator(site: ImuSite, truth: ImuTruth, spec: SensorSpec | None, streams,
                   total_samples: int | None = None) -> ImuSimulator:
    """The :class:`ImuSimulator` of a batch from its runs' streams: the truth draws, and the spec's
    scale factors, misalignments, k₂ and bias walk where it sets them.

    Parameters
    ----------
    site : ImuSite
        Site, true attitude and white noise (SI, NED; ``Plan.imu_site``).
    truth : ImuTruth
        The true constant biases and their draws (SI, body axes; ``Plan.imu_truth``).
    spec : SensorSpec or None
        The IMU error model (SI; ``Plan.sensor_spec``): scale factors and the bias walk. None: neither.
    streams : list of dict
        Each run's named generators (:func:`insalign.core.seeds.run_streams`).
    total_samples : int, optional
        Samples the batch will draw per run (bounds the draw buffer); None: unknown.

    Returns
    -------
    ImuSimulator
    """
    bias, drift = draw_truth(truth, [s["truth"] for s in streams])
    sp = spec
    scale, walk = None, None
    if sp is not None and (sp.varies or np.any(sp.scale_factor != 0) or sp.drawn_scale_factor):
        scale, gm0 = draw_sensor_constants(sp, [s["sensor"] for s in streams])
        if sp.varies:
            walk = BiasWalk(sp, site.T, [s["bias_walk"] for s in streams], gm0)
    moving = None
    if site.base_motion is not None:
        bm = site.base_motion
        moving = bm.draw([s["motion"] for s in streams], site.euler_mean_rad, site.earth_rate_ned_rps,
                         site.gravity_ned, [s["centre_motion"] for s in streams] if bm.centre_random else None)
    mis, k2 = None, None
    if sp is not None and sp.has_calibration_terms:
        mis, k2 = draw_calibration_terms(sp, [s["calibration"] for s in streams])
    return ImuSimulator(site, [s["imu"] for s in streams], bias, drift, total_samples=total_samples,
                        scale_factor=scale, walk=walk, base_motion=moving, misalignment=mis, k2=k2)


def draw_truth(truth: ImuTruth, generators) -> tuple[np.ndarray, np.ndarray]:
    """True turn-on ∇_b and ε_b of each run: the fixed values, plus a Gaussian draw from the run's
    own truth stream in drawn-truth mode (``imu.*_sigma_*``).

    Parameters
    ----------
    truth : ImuTruth
        The fixed values, the σ and whether runs draw (SI, body axes).
    generators : list of numpy.random.Generator
        Each run's ``truth`` stream.

    Returns
    -------
    accel_bias_body : ndarray, shape (B, 3)
        ∇_b, body axes, m/s².
    gyro_drift_body : ndarray, shape (B, 3)
        ε_b, body axes, rad/s.
    """
    B = len(generators)
    bias = np.broadcast_to(truth.accel_bias_body, (B, 3)).copy()
    drift = np.broadcast_to(truth.gyro_drift_body, (B, 3)).copy()
    if truth.drawn:
        z = np.stack([g.standard_normal(6) for g in generators])   # same 6 draws per run always
        if truth.accel_bias_sigma is not None:
            bias += truth.accel_bias_sigma * z[:, 0:3]
        if truth.gyro_drift_sigma is not None:
            drift += truth.gyro_drift_sigma * z[:, 3:6]
    return bias, drift


@kernel
def increments_lanes(raw, row0, b0, nb, sigma, mean, var, T, a, f, W):
    """:meth:`ImuSimulator.increments` of one step for the W runs ``b0 … b0 + W − 1`` of a batch.

    raw (B, rows, 6): standard normals from :meth:`ImuSimulator.draw`, the step's four samples
    at rows ``row0 … row0 + 3``; lanes ≥ nb repeat run ``b0 + nb − 1`` (computed, never stored).
    sigma (6,): σ per sample; mean (6, W): :attr:`ImuSimulator.mean_rate` of the lanes;
    var (B, rows, 6): :meth:`ImuSimulator.variation` of the same rows, or (B, 0, 6) for constant
    biases. Out: a, f (4, 3, W) angular (rad) and velocity (m/s) increments.
    """
    if var.shape[1] > 0:
        for s in range(4):
            for c in range(3):
                sa, sf = sigma[c], sigma[3 + c]
                for w in range(W):
                    bb = b0 + min(w, nb - 1)
                    a[s, c, w] = (raw[bb, row0 + s, c] * sa + mean[c, w] + var[bb, row0 + s, c]) * T
                    f[s, c, w] = (raw[bb, row0 + s, 3 + c] * sf + mean[3 + c, w] + var[bb, row0 + s, 3 + c]) * T
        return
    for s in range(4):
        for c in range(3):
            sa, sf = sigma[c], sigma[3 + c]
            for w in range(W):
                bb = b0 + min(w, nb - 1)
                a[s, c, w] = (raw[bb, row0 + s, c] * sa + mean[c, w]) * T
                f[s, c, w] = (raw[bb, row0 + s, 3 + c] * sf + mean[3 + c, w]) * T


def increments_lanes_numpy(raw, row0, b0, nb, sigma, mean, var, T, a, f, W):
    """Plain twin of :func:`increments_lanes` (the same arithmetic, numpy over the lanes)."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    rows = raw[bb, row0:row0 + 4] * sigma + np.swapaxes(mean, 0, 1)[:, None, :]      # (W, 4, 6)
    if var.shape[1] > 0:
        rows = rows + var[bb, row0:row0 + 4]
    rows = rows * T
    a[...] = np.moveaxis(rows[..., 0:3], 0, -1)
    f[...] = np.moveaxis(rows[..., 3:6], 0, -1)


@kernel
def mean_sensed_lanes(a, f, T, fb, wb, W):
    """The step's mean sensed specific force fb (m/s²) and rate wb (rad/s), (3, W), from its four
    increments a, f (4, 3, W) (where the scale-factor columns of Φ are evaluated)."""
    for c in range(3):
        for w in range(W):
            fb[c, w] = (f[0, c, w] + f[1, c, w] + f[2, c, w] + f[3, c, w]) / (4.0 * T)
            wb[c, w] = (a[0, c, w] + a[1, c, w] + a[2, c, w] + a[3, c, w]) / (4.0 * T)


def mean_sensed_lanes_numpy(a, f, T, fb, wb, W):
    """Plain twin of :func:`mean_sensed_lanes`."""
    fb[...] = f.mean(axis=0) / T
    wb[...] = a.mean(axis=0) / T
