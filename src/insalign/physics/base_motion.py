"""Base motion of a vehicle standing at a known site: periodic sway and random rocking.

A ship at its mooring rolls, pitches, yaws and heaves; a parked car rocks on its suspension when
the engine runs or people get in. Both are modelled as sums of sinusoids (per run, from the
run's own ``motion`` stream for the random parts):

* **attitude**: the 3-2-1 Euler angles of ``C_ned_from_body`` are the scenario's mean angles plus
  ``Σ_k a_k sin(ω_k τ + φ_k)`` per axis (roll, pitch, yaw). ``sway`` gives one component per
  axis (amplitude, period, phase zero or drawn); ``disturbance`` a band-limited random rate:
  ``K`` components per axis, frequencies drawn uniformly in [0.1, 1] × ``bandwidth_hz``, random
  phases and equal rate amplitudes whose RMS is ``angular_rate_dps`` per axis (a random-phase
  multisine, the usual generator of a band-limited random signal; its spectrum is flat in rate);
* **centre**: the centre of rotation moves by ``d(τ) = Σ a_i sin(ω_i τ + φ_i)`` along the
  vehicle's level axes (surge, sway, heave: forward, right, down at the mean heading);
* **lever arm**: the IMU sits at ``r`` (body axes) from the centre.

Time τ starts at the beginning of the coarse-alignment window (the window sways too); the
navigation time t is ``τ − window``. With ``ω_nb^b`` from the Euler rates (closed form) and the
IMU position ``p = C_yaw d + C_nb r``::

    ω_ib^b = ω_nb^b + C_bn Ω_NED
    f^b    = C_bn (p̈ + 2 Ω_NED × ṗ − g_NED),   ṗ = C_yaw ḋ + C_nb (ω_nb^b × r),
    p̈      = C_yaw d̈ + C_nb (ω̇_nb^b × r + ω_nb^b × (ω_nb^b × r))

in the site's NED frame, which turns with the Earth (the INS's frame: transport rate and the
gravity gradient over the ±1 m excursions — 1.6e-7 rad, 0.3 µg per metre — are left out of both).
The IMU's increments are the integrals of ω_ib^b and f^b over each sample, by Gauss–Legendre
quadrature with :data:`GAUSS_NODES` nodes: for an integrand whose highest angular frequency is
ω_max the relative error per sample is below the Gauss–Legendre remainder
``T^{2n} (n!)^4 / ((2n+1) ((2n)!)^3) · ω_max^{2n}`` (:func:`quadrature_error_bound`;
tests/test_base_motion.py compares with a closed-form case).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from insalign.core.rotations import C_ned_from_body_euler
from insalign.physics.centre_motion import oscillator_step

#: Gauss–Legendre nodes per IMU sample (error ∝ (ωT)^{2n}: n = 4 is at rounding for sway rates).
GAUSS_NODES = 4
#: Sinusoids per axis of the random disturbance.
DISTURBANCE_COMPONENTS = 6
#: The lowest disturbance frequency as a fraction of the bandwidth (keeps the angles bounded).
DISTURBANCE_LOW = 0.1
#: Knots of a random centre drawn at a time (:class:`CentreChain`; speed only: no effect on the numbers).
CHAIN_BLOCK = 4096
#: Samples evaluated at once by :meth:`BaseMotion.sensed_rates` (memory only: no effect on the numbers).
SAMPLES_PER_BLOCK = 256


@dataclass(frozen=True)
class BaseMotionSpec:
    """The scenario's base motion in SI (built by the plan); per-run draws happen in :meth:`draw`."""

    angle_amplitude_rad: np.ndarray     #: (3,) sway amplitude of roll, pitch, yaw, rad
    angle_rate_rps: np.ndarray          #: (3,) their angular frequencies 2π/period, rad/s (0: none)
    linear_amplitude_m: np.ndarray      #: (3,) surge, sway, heave amplitude of the centre, m
    linear_rate_rps: np.ndarray         #: (3,) their angular frequencies, rad/s (0: none)
    random_phase: bool                  #: sway phases drawn per run (else zero)
    lever_arm_m: np.ndarray             #: (3,) IMU from the centre of rotation, body axes, m
    disturbance_rate_rps: float         #: RMS of the random angular rate per axis, rad/s (0: none)
    disturbance_bandwidth_hz: float     #: its upper frequency, Hz
    window_s: float                     #: the coarse window before navigation (τ = t + window)
    #: relative damping ζ of the centre's surge/sway/heave (``motion.sway.linear_damping_ratio``):
    #: 0 the exact sinusoids, else a narrow-band random process drawn per run from the filter's
    #: own oscillator model at the knots ``centre_step_s`` apart (:class:`CentreChain`)
    linear_damping: float = 0.0
    centre_step_s: float = 0.0          #: the knots' spacing, s (the filter's step)

    @property
    def max_rate_rps(self) -> float:
        """The highest angular frequency of the motion (rad/s; products in the Euler composition
        reach a few times it, which the quadrature bound allows for)."""
        w = [float(np.max(self.angle_rate_rps, initial=0.0)), float(np.max(self.linear_rate_rps, initial=0.0))]
        if self.disturbance_rate_rps > 0:
            w.append(2 * math.pi * self.disturbance_bandwidth_hz)
        return max(w)

    def centre_velocity_variance(self, yaw_rad: float, peak: bool = False) -> np.ndarray:
        """Time-average variance of the centre's velocity per NED axis (m²/s²): ``(a ω)²/2`` per
        level axis, turned to NED by the mean heading; ``peak``: the peak square ``(a ω)²`` (what
        the zero-velocity measurement's R adds, :mod:`insalign.physics.measurements`)."""
        var_level = (1.0 if peak else 0.5) * (self.linear_amplitude_m * self.linear_rate_rps) ** 2
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        Cz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return (Cz ** 2) @ var_level

    def lever_arm_velocity_variance(self, C_ned_from_body: np.ndarray) -> np.ndarray:
        """Time-average variance of the IMU's velocity about the centre, ``ω_nb × r``, per NED axis
        (m²/s²) at the mean attitude: the sway's ``(a ω)²/2`` and the disturbance's σ² per body
        axis, ``var (ω × r)_x = σ_y² r_z² + σ_z² r_y²`` and cyclically, turned to NED."""
        var_w = 0.5 * (self.angle_amplitude_rad * self.angle_rate_rps) ** 2 + self.disturbance_rate_rps ** 2
        r2 = np.asarray(self.lever_arm_m, float) ** 2
        var_b = np.array([var_w[1] * r2[2] + var_w[2] * r2[1], var_w[2] * r2[0] + var_w[0] * r2[2],
                          var_w[0] * r2[1] + var_w[1] * r2[0]])
        return (np.asarray(C_ned_from_body, float) ** 2) @ var_b

    @property
    def centre_random(self) -> bool:
        """The centre moves as a narrow-band random process (damping > 0 on a moving axis)."""
        return self.linear_damping > 0 and bool(np.any(self.linear_amplitude_m * self.linear_rate_rps > 0))

    def draw(self, generators, euler_mean_rad, earth_rate_ned, gravity_ned, centre_generators=None) -> BaseMotion:
        """The batch's motion: one set of components per run, random parts from each run's own
        stream (``generators``, one per run; a run draws the same numbers whatever its batch); the
        random centre (:attr:`centre_random`) from ``centre_generators`` (each run's
        ``centre_motion`` stream)."""
        B = len(generators)
        amp, rate, phase = [], [], []
        amp.append(np.broadcast_to(self.angle_amplitude_rad, (B, 3))[..., None])
        rate.append(np.broadcast_to(self.angle_rate_rps, (B, 3))[..., None])
        ph = np.zeros((B, 3, 1))
        lin_ph = np.zeros((B, 3))
        K = DISTURBANCE_COMPONENTS
        dist = np.zeros((B, 3, 3 * K))            # uniform(0,1): frequency, phase; then spare
        for b, g in enumerate(generators):
            # the same draws per run always (whichever parts are set): sway phases (3 angle, 3
            # linear), then the disturbance's frequencies and phases
            u = g.random(6)
            if self.random_phase:
                ph[b, :, 0] = 2 * math.pi * u[0:3]
                lin_ph[b] = 2 * math.pi * u[3:6]
            dist[b] = g.random((3, 3 * K))
        phase.append(ph)
        if self.disturbance_rate_rps > 0:
            bw = 2 * math.pi * self.disturbance_bandwidth_hz
            w_k = bw * (DISTURBANCE_LOW + (1 - DISTURBANCE_LOW) * dist[..., 0:K])
            rate_amp = self.disturbance_rate_rps * math.sqrt(2.0 / K)     # Σ (a ω)²/2 = σ²
            amp.append(rate_amp / w_k)
            rate.append(w_k)
            phase.append(2 * math.pi * dist[..., K:2 * K])
        return BaseMotion(np.concatenate(amp, -1), np.concatenate(rate, -1), np.concatenate(phase, -1),
                          lin_amp=np.broadcast_to(self.linear_amplitude_m, (B, 3)).copy(),
                          lin_rate=np.broadcast_to(self.linear_rate_rps, (B, 3)).copy(), lin_phase=lin_ph,
                          lever_arm_m=np.asarray(self.lever_arm_m, float),
                          euler_mean_rad=np.asarray(euler_mean_rad, float),
                          earth_rate_ned=np.asarray(earth_rate_ned, float), gravity_ned=np.asarray(gravity_ned, float),
                          window_s=self.window_s,
                          centre=(CentreChain(self, centre_generators) if self.centre_random else None))


class BaseMotion:
    """The base motion of a batch of B runs (arrays (B, 3, K): per run, axis, component).

    Methods take navigation times t (s, 0 = end of the coarse window; negative inside it)."""

    def __init__(self, amp, rate, phase, *, lin_amp, lin_rate, lin_phase, lever_arm_m, euler_mean_rad,
                 earth_rate_ned, gravity_ned, window_s, centre=None):
        self.centre = centre            #: :class:`CentreChain` of a random centre, None: sinusoids
        self.amp, self.rate, self.phase = amp, rate, phase
        self.lin_amp, self.lin_rate, self.lin_phase = lin_amp, lin_rate, lin_phase
        self.r = lever_arm_m
        self.euler0 = euler_mean_rad
        self.W = earth_rate_ned
        self.g = gravity_ned
        self.window_s = float(window_s)
        c, s = math.cos(euler_mean_rad[2]), math.sin(euler_mean_rad[2])
        self.C_level = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])   #: level axes → NED

    @property
    def n_runs(self) -> int:
        return self.amp.shape[0]

    def _angles(self, tau):
        """Euler angles and their first two derivatives at τ (B, r): each (B, r, 3)."""
        arg = self.rate[:, None] * tau[..., None, None] + self.phase[:, None]     # (B, r, 3, K)
        a = self.amp[:, None]
        w = self.rate[:, None]
        s, c = np.sin(arg), np.cos(arg)
        e = self.euler0 + (a * s).sum(-1)
        de = (a * w * c).sum(-1)
        dde = -(a * w * w * s).sum(-1)
        return e, de, dde

    def _centre(self, tau):
        """Centre velocity and acceleration (B, r, 3) in NED."""
        if self.centre is not None:
            x, acc = self.centre.at(np.asarray(tau, float) - self.window_s)
            return x[..., 0] @ self.C_level.T, acc @ self.C_level.T
        arg = self.lin_rate[:, None] * tau[..., None] + self.lin_phase[:, None]    # (B, r, 3)
        a, w = self.lin_amp[:, None], self.lin_rate[:, None]
        vel = a * w * np.cos(arg)
        acc = -a * w * w * np.sin(arg)
        return vel @ self.C_level.T, acc @ self.C_level.T

    def kinematics(self, t_s):
        """True ``C_ned_from_body`` (B, r, 3, 3), ``ω_nb^b`` and ``ω̇_nb^b`` (B, r, 3), IMU velocity
        ṗ and acceleration p̈ (B, r, 3, NED) at navigation times t (B, r) or (r,)."""
        t = np.asarray(t_s, float)
        if t.ndim == 1:
            t = np.broadcast_to(t, (self.n_runs,) + t.shape)
        tau = t + self.window_s
        e, de, dde = self._angles(tau)
        ph, th, ps = e[..., 0], e[..., 1], e[..., 2]
        dph, dth, dps = de[..., 0], de[..., 1], de[..., 2]
        ddph, ddth, ddps = dde[..., 0], dde[..., 1], dde[..., 2]
        sf, cf, st, ct = np.sin(ph), np.cos(ph), np.sin(th), np.cos(th)
        w = np.stack([dph - dps * st, dth * cf + dps * sf * ct, -dth * sf + dps * cf * ct], -1)
        dw = np.stack([
            ddph - ddps * st - dps * dth * ct,
            ddth * cf - dth * dph * sf + ddps * sf * ct + dps * dph * cf * ct - dps * dth * sf * st,
            -ddth * sf - dth * dph * cf + ddps * cf * ct - dps * dph * sf * ct - dps * dth * cf * st], -1)
        C = np.moveaxis(C_ned_from_body_euler(ph, th, ps), (0, 1), (-2, -1))
        vc, ac = self._centre(tau)
        wr = np.cross(w, self.r)
        vel = vc + (C @ wr[..., None])[..., 0]
        acc = ac + (C @ (np.cross(dw, self.r) + np.cross(w, wr))[..., None])[..., 0]
        return C, w, dw, vel, acc

    def centre_states(self, t_s) -> np.ndarray:
        """The centre oscillators' true states (B, r, 3, 2) at navigation times t (r,) s: per level
        axis ``[a ω cos(ω τ + φ), a ω sin(ω τ + φ)]``, m/s (:data:`insalign.core.states.CENTRE_GROUPS`)."""
        if self.centre is not None:
            return self.centre.at(t_s)[0]
        tau = np.asarray(t_s, float) + self.window_s
        arg = self.lin_rate[:, None] * tau[None, :, None] + self.lin_phase[:, None]     # (B, r, 3)
        aw = (self.lin_amp * self.lin_rate)[:, None]
        return np.stack([aw * np.cos(arg), aw * np.sin(arg)], -1)

    def attitude(self, t_s) -> np.ndarray:
        """True ``C_ned_from_body`` (B, r, 3, 3) at navigation times t (s)."""
        return self.kinematics(t_s)[0]

    def velocity_ned(self, t_s) -> np.ndarray:
        """True IMU velocity over the ground (B, r, 3), m/s, NED."""
        return self.kinematics(t_s)[3]

    def sensed(self, t_s) -> np.ndarray:
        """True ``[ω_ib^b | f^b]`` (B, r, 6) at navigation times t (rad/s, m/s²)."""
        C, w, _, vel, acc = self.kinematics(t_s)
        out = np.empty(C.shape[:-2] + (6,))
        Cbn = np.swapaxes(C, -1, -2)
        out[..., 0:3] = w + (Cbn @ self.W)
        f_n = acc + 2.0 * np.cross(self.W, vel) - self.g
        out[..., 3:6] = (Cbn @ f_n[..., None])[..., 0]
        return out

    def sensed_rates(self, first_sample: int, n: int, imu_dt_s: float) -> np.ndarray:
        """Exact mean ``[ω_ib^b | f^b]`` (B, n, 6) over the samples ``first_sample …`` (sample j
        spans [j T, (j + 1) T] of navigation time; negative j: the coarse window), by
        Gauss–Legendre quadrature (:data:`GAUSS_NODES`)."""
        x, wq = np.polynomial.legendre.leggauss(GAUSS_NODES)
        out = np.empty((self.n_runs, n, 6))
        for a in range(0, n, SAMPLES_PER_BLOCK):         # bounded memory: (B, block, nodes, 3, 3) at most
            m = min(SAMPLES_PER_BLOCK, n - a)
            j = np.arange(first_sample + a, first_sample + a + m, dtype=float)
            t = (j[:, None] + 0.5 * (1.0 + x[None])) * imu_dt_s        # (m, nodes)
            r = self.sensed(t.reshape(-1)).reshape(self.n_runs, m, GAUSS_NODES, 6)
            out[:, a:a + m] = 0.5 * np.einsum("bnqc,q->bnc", r, wq)
        return out


class CentreChain:
    """A random centre (``linear_damping`` > 0): per run and level axis the oscillator states
    ``[v_c, v_q] = [ḋ, ω d]`` drawn at knots ``t_j = (j0 + j) T`` (navigation time, the filter's
    steps; ``j0 T`` at or before the coarse window's start) from the filter's own exact discrete
    model (:func:`insalign.physics.centre_motion.oscillator_step`): ``x_0 ~ N(0, σ² I)``, the
    stationary law, then ``x_{j+1} = Φ x_j + w_j``, ``w_j ~ N(0, Q_d)``, each run from its own
    ``centre_motion`` stream, drawn on demand in blocks of :data:`CHAIN_BLOCK` knots (a run's
    numbers do not depend on its batch or on how far a caller reads). Between knots the velocity
    is linear (its acceleration constant over each step, whose ends are IMU-sample boundaries, so
    the sample's quadrature is exact): at the steps, where the filter measures and the truth is
    compared, the states follow the filter's model exactly."""

    def __init__(self, spec: BaseMotionSpec, generators):
        if generators is None:
            raise ValueError("a random centre (linear_damping > 0) needs each run's centre_motion stream")
        self.T = float(spec.centre_step_s)
        self.j0 = -int(math.ceil(spec.window_s / self.T - 1e-9))
        w = np.asarray(spec.linear_rate_rps, float)
        var = 0.5 * (np.asarray(spec.linear_amplitude_m, float) * w) ** 2
        phi, q = oscillator_step(np.where(w > 0, w, 1.0), spec.linear_damping, self.T, np.where(w > 0, var, 0.0))
        self.phi = phi                                            # (3, 2, 2)
        ev, U = np.linalg.eigh(q)                                 # Q_d^{1/2} (PSD; exact zeros stay zero)
        self.L = U * np.sqrt(np.clip(ev, 0.0, None))[..., None, :]
        self.sigma = np.sqrt(np.where(w > 0, var, 0.0))
        self.g = list(generators)
        self.x = np.empty((0, len(self.g), 3, 2))

    def _extend(self, n_knots: int) -> None:
        while self.x.shape[0] < n_knots:              # time-major (knot, run, axis, state): steps contiguous
            z = np.ascontiguousarray(np.stack([g.standard_normal((CHAIN_BLOCK, 3, 2)) for g in self.g], 1))
            w = np.matmul(self.L, z[..., None])[..., 0]                                 # Q_d^{1/2} z
            out = np.empty_like(z)
            first = self.x.shape[0] == 0
            if first:                                                        # x_0 ~ N(0, σ² I)
                out[0] = self.sigma[:, None] * z[0]
            v, q = (out[0, ..., 0], out[0, ..., 1]) if first else (self.x[-1, ..., 0], self.x[-1, ..., 1])
            (p00, p01), (p10, p11) = self.phi[:, 0].T, self.phi[:, 1].T
            for k in range(1 if first else 0, CHAIN_BLOCK):
                v, q = p00 * v + p01 * q + w[k, ..., 0], p10 * v + p11 * q + w[k, ..., 1]
                out[k, ..., 0], out[k, ..., 1] = v, q
            self.x = np.concatenate([self.x, out], 0)

    def at(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """States (B, r, 3, 2) and the centre's acceleration ``v̇_c`` (B, r, 3) (level axes) at
        navigation times t (B, r) or (r,)."""
        u = np.asarray(t_s, float) / self.T - self.j0
        if u.ndim == 1:
            u = np.broadcast_to(u, (self.x.shape[1], u.size))
        j = np.floor(u).astype(np.int64)
        if j.min() < 0:
            raise ValueError("a time before the coarse window's start")
        self._extend(int(j.max()) + 2)
        f = (u - j)[..., None, None]
        b = np.arange(self.x.shape[1]).reshape((-1,) + (1,) * (j.ndim - 1))
        x0, x1 = self.x[j, b], self.x[j + 1, b]
        return x0 + f * (x1 - x0), (x1[..., 0] - x0[..., 0]) / self.T


def nominal_motion(spec: BaseMotionSpec, euler_mean_rad, earth_rate_ned, gravity_ned, seed: int = 0) -> BaseMotion:
    """One realisation of the base motion with the sway's phases at zero and the disturbance drawn
    from a fixed stream (``seed``): what the covariance mode and the observability analysis
    linearise along (a run's own phases differ; the σ depend on them only through the attitude's
    excursions, a few degrees)."""
    fixed = BaseMotionSpec(**{**spec.__dict__, "random_phase": False, "linear_damping": 0.0})
    return fixed.draw([np.random.default_rng(seed)], euler_mean_rad, earth_rate_ned, gravity_ned)


def linearisation_schedule(motion: BaseMotion, n_steps: int, step_dt_s: float) -> list[tuple]:
    """``(C_ned_from_body, 1, None, None)`` per navigation step at its mid attitude ½(C_k−1 + C_k),
    where the engine's Φ is (run 0 of ``motion``), for the covariance recursion."""
    C = motion.attitude(np.arange(n_steps + 1) * step_dt_s)[0]
    mid = 0.5 * (C[:-1] + C[1:])
    return [(m, 1, None, None) for m in mid]


def disturbance_angle_rms_rad(rate_rps: float, bandwidth_hz: float) -> float:
    """Expected RMS angle per axis of the random disturbance, rad.

    Each of the ``K`` components has angle amplitude ``a_k = σ √(2/K) / ω_k`` with ``ω_k`` uniform
    in ``[DISTURBANCE_LOW, 1] × 2π bandwidth``, so ``E[Σ a_k²/2] = σ² E[1/ω²] = σ² / (ω_lo ω_hi)``.

    Parameters
    ----------
    rate_rps : float
        RMS angular rate per body axis, rad/s.
    bandwidth_hz : float
        Upper frequency of the disturbance, Hz.
    """
    w_hi = 2 * math.pi * bandwidth_hz
    return rate_rps / (math.sqrt(DISTURBANCE_LOW) * w_hi)      # not √(ω_lo ω_hi): ω² underflows


def quadrature_error_bound(max_rate_rps: float, imu_dt_s: float, nodes: int = GAUSS_NODES) -> float:
    """Bound on the relative error of an n-node Gauss–Legendre mean over a sample of a sinusoid of
    angular frequency ≤ ω: the remainder ``(b−a)^{2n} (n!)^4 / ((2n+1) ((2n)!)^3) · ω^{2n}``, with
    ``ω^{2n}`` the bound of the 2n-th derivative of a unit sinusoid (relative to the mean)."""
    h = float(imu_dt_s)
    num = h ** (2 * nodes) * math.factorial(nodes) ** 4
    den = (2 * nodes + 1) * math.factorial(2 * nodes) ** 3
    return num / den * float(max_rate_rps) ** (2 * nodes)


def mean_level_attitude(euler_mean_rad) -> np.ndarray:
    """``C_ned_from_body`` of the mean Euler angles (rad): what the base sways about."""
    e = np.asarray(euler_mean_rad, float)
    return C_ned_from_body_euler(e[0], e[1], e[2])


def lever_arm_velocity_body(omega_nb_body: np.ndarray, lever_arm_m: np.ndarray) -> np.ndarray:
    """``ω_nb^b × r`` (..., 3), m/s in body axes: the IMU's velocity relative to the centre."""
    return np.cross(omega_nb_body, lever_arm_m)

