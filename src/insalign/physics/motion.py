"""Turntable motion profiles: attitudes held in turn, constant-rate slews between them.

The IMU sits on the centre of a turntable standing still at the known site (velocity zero,
lever arm ignored). The body attitude ``D_t^b(t)`` (``C_ned_from_body``) is piecewise:

* **dwell** at an attitude ``C_k`` for a whole number of navigation steps;
* **slew** from ``C_k`` to ``C_{k+1}`` about the rotation's own body axis ``u`` at a constant rate
  ω: ``C(τ) = C_k exp([u×] ω τ)``, ``exp([u×] θ) = C_kᵀ C_{k+1}``, θ = ω · (whole steps). The
  scenario's ``slew_rate_dps`` is an upper bound: ω is lowered just enough to end on a step.

What the IMU senses over a sample interval [t_a, t_b] is exact (no quadrature): with
``C_b^t(τ) = exp(−[u×] ω τ) C_kᵀ`` and ``I(τ_a, τ_b) = ∫ exp(−[u×] ω τ) dτ`` in closed form,

    α = ω u (t_b − t_a) + I C_kᵀ Ω_NED,         Δβ = I C_kᵀ (−g_NED)

(angular and velocity increments; Coriolis is zero at zero velocity, Earth's centripetal term is
in g). :func:`sensed_rates` returns them divided by T, the mean rates the IMU model scales and
corrupts. Time 0 is the end of the TRIAD window, which is spent at the first attitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.core.rotations import C_from_rotvec, C_ned_from_body_euler, rotvec_from_C, skew
from insalign.core.units import DEG


@dataclass(frozen=True)
class Segment:
    """One dwell (rate 0) or slew of a profile, in navigation steps."""

    start_step: int
    n_steps: int
    C_start: np.ndarray             #: C_ned_from_body at the start
    axis_body: np.ndarray           #: unit rotation axis, body axes (zeros for a dwell)
    rate_rps: float                 #: ω, rad/s (0 for a dwell)

    @property
    def end_step(self) -> int:
        return self.start_step + self.n_steps


@dataclass(frozen=True)
class Profile:
    """A sequence of dwells and slews covering ``n_steps`` navigation steps of ``step_dt_s``."""

    segments: tuple[Segment, ...]
    step_dt_s: float
    positions: tuple[np.ndarray, ...]      #: the held attitudes C_ned_from_body, in order

    @property
    def n_steps(self) -> int:
        return self.segments[-1].end_step

    @classmethod
    def build(cls, attitudes, dwell_steps, slew_rate_rps: float, step_dt_s: float) -> Profile:
        """From held attitudes (C_ned_from_body each), their dwell lengths in steps, and the
        largest slew rate (rad/s)."""
        segs, k = [], 0
        Cs = [np.asarray(C, float) for C in attitudes]
        for i, (C, n) in enumerate(zip(Cs, dwell_steps, strict=True)):
            if i:
                rel = Cs[i - 1].T @ C                             # exp([u×] θ), body axes
                phi = rotvec_from_C(rel)
                theta = float(np.linalg.norm(phi))
                if theta > 0:
                    n_slew = slew_steps(theta, slew_rate_rps, step_dt_s)
                    segs.append(Segment(k, n_slew, Cs[i - 1], phi / theta, theta / (n_slew * step_dt_s)))
                    k += n_slew
            segs.append(Segment(k, int(n), C, np.zeros(3), 0.0))
            k += int(n)
        return cls(tuple(segs), float(step_dt_s), tuple(Cs))

    def segment_at(self, t_s: float) -> Segment:
        """The segment holding time t (s, from the end of the TRIAD window); a boundary belongs
        to the segment that starts there (the last segment's end to the last segment)."""
        step = t_s / self.step_dt_s
        for s in self.segments:
            if step < s.end_step - 1e-9:
                return s
        return self.segments[-1]

    def attitude(self, t_s) -> np.ndarray:
        """True C_ned_from_body at times t (s), shape (..., 3, 3)."""
        t = np.atleast_1d(np.asarray(t_s, float))
        out = np.empty(t.shape + (3, 3))
        for idx, tt in np.ndenumerate(t):
            s = self.segment_at(float(tt))
            tau = tt - s.start_step * self.step_dt_s
            out[idx] = s.C_start @ C_from_rotvec(s.axis_body * s.rate_rps * tau)
        return out.reshape(np.shape(t_s) + (3, 3))

    def linearisation_schedule(self, imu_dt_s: float, earth_rate_ned, gravity_ned) -> list[tuple]:
        """``(C_ned_from_body, n_steps, f_body, w_body)`` pieces for the covariance recursion:
        each dwell whole, each slew step by step at its mid attitude ½(C_k−1 + C_k) (where the
        engine's Φ is) with the step's mean sensed specific force and rate (scale factors)."""
        out = []
        dt = self.step_dt_s
        n_sub = int(round(dt / imu_dt_s))
        for s in self.segments:
            if s.rate_rps == 0:
                out.append((s.C_start, s.n_steps, None, None))
                continue
            for i in range(s.n_steps):
                k = s.start_step + i
                C = 0.5 * (self.attitude(k * dt) + self.attitude((k + 1) * dt))
                r = sensed_rates(self, k * n_sub, n_sub, imu_dt_s, earth_rate_ned, gravity_ned).mean(axis=0)
                out.append((C, 1, r[3:6], r[0:3]))
        return out


def slew_steps(theta_rad: float, max_rate_rps: float, step_dt_s: float) -> int:
    """Whole steps a slew of θ needs at no more than ``max_rate_rps``."""
    return max(1, int(np.ceil(theta_rad / (max_rate_rps * step_dt_s) - 1e-9)))


def rotation_integral(axis: np.ndarray, rate: float, tau_a, tau_b) -> np.ndarray:
    """``∫_{τa}^{τb} exp(−[u×] ω τ) dτ`` (..., 3, 3) in closed form, for τ arrays of one shape.

    ``exp(−[u×]φ) = I − sin φ [u×] + (1 − cos φ) [u×]²``; the differences of sin and cos are
    written as products (no cancellation for short intervals)."""
    ta, tb = np.asarray(tau_a, float), np.asarray(tau_b, float)
    d = tb - ta
    U = skew(np.asarray(axis, float))
    I3 = np.eye(3)
    if rate == 0:
        return d[..., None, None] * I3
    w = rate
    mid, half = 0.5 * w * (ta + tb), 0.5 * w * d
    dcos = -2.0 * np.sin(mid) * np.sin(half)                   # cos ωτb − cos ωτa
    dsin = 2.0 * np.cos(mid) * np.sin(half)                    # sin ωτb − sin ωτa
    return (d[..., None, None] * I3 + (dcos / w)[..., None, None] * U
            + (d - dsin / w)[..., None, None] * (U @ U))


def sensed_rates(profile: Profile, first_sample: int, n: int, imu_dt_s: float,
                 earth_rate_ned: np.ndarray, gravity_ned: np.ndarray) -> np.ndarray:
    """True mean ``[ω_ib^b | f^b]`` (rad/s, m/s²) over the navigation IMU samples
    ``first_sample … first_sample + n − 1`` (sample j spans [j T, (j + 1) T]), shape (n, 6).

    Segment boundaries fall on step boundaries and a step is a whole number of samples, so each
    sample lies in one segment."""
    out = np.empty((n, 6))
    j = np.arange(first_sample, first_sample + n)
    t_a = j * imu_dt_s
    mid = t_a + 0.5 * imu_dt_s
    seg_of = np.empty(n, dtype=np.int64)
    for i, s in enumerate(profile.segments):
        lo, hi = s.start_step * profile.step_dt_s, s.end_step * profile.step_dt_s
        seg_of[(mid >= lo) & (mid < hi)] = i
    seg_of[mid >= profile.n_steps * profile.step_dt_s] = len(profile.segments) - 1
    w_n, f_n = np.asarray(earth_rate_ned, float), -np.asarray(gravity_ned, float)
    for i in np.unique(seg_of):
        s = profile.segments[i]
        sel = seg_of == i
        t0 = s.start_step * profile.step_dt_s
        I = rotation_integral(s.axis_body, s.rate_rps, t_a[sel] - t0, t_a[sel] + imu_dt_s - t0)
        CbT = s.C_start.T
        out[sel, 0:3] = (s.rate_rps * imu_dt_s * s.axis_body + I @ (CbT @ w_n)) / imu_dt_s
        out[sel, 3:6] = (I @ (CbT @ f_n)) / imu_dt_s
    return out


def profile_length_s(positions, slew_rate_dps: float, step_dt_s: float) -> float:
    """Length (s) of a profile from its raw positions (dicts with ``roll_deg``, ``pitch_deg``,
    ``yaw_deg``, ``dwell_s``; missing angles 0): the dwells plus the whole-step slews."""
    Cs = [C_ned_from_body_euler(*(float(p.get(k, 0.0)) * DEG for k in ("roll_deg", "pitch_deg", "yaw_deg")))
          for p in positions]
    steps = sum(round(float(p["dwell_s"]) / step_dt_s) for p in positions)
    for a, b in zip(Cs[:-1], Cs[1:], strict=True):
        theta = float(np.linalg.norm(rotvec_from_C(a.T @ b)))
        if theta > 0:
            steps += slew_steps(theta, slew_rate_dps * DEG, step_dt_s)
    return steps * step_dt_s
