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

A **hand rotation** (``motion.kind: poses``, :func:`poses_profile`) turns about the same fixed
body axis by Θ with θ(τ) = Θ (u − sin 2πu / 2π), u = τ / D: zero rate and zero angular
acceleration at both ends, as a hand lets go. Its sample's rate is the exact mean Θ Δu / T
(no coning about a fixed axis), its specific force and Earth rate those at the attitude of the
mean of the sample's end angles (second order in T: the rotation lasts seconds, a sample 10 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.core.rotations import (
    C_from_quat,
    C_from_rotvec,
    C_ned_from_body_euler,
    euler_from_C_ned_from_body,
    rotvec_from_C,
    skew,
)
from insalign.core.seeds import run_streams
from insalign.core.units import DEG


@dataclass(frozen=True)
class Segment:
    """One dwell (rate 0) or slew of a profile, in navigation steps."""

    start_step: int
    n_steps: int
    C_start: np.ndarray             #: C_ned_from_body at the start
    axis_body: np.ndarray           #: unit rotation axis, body axes (zeros for a dwell)
    rate_rps: float                 #: ω, rad/s (0 for a dwell); a hand rotation's mean rate Θ / D
    smooth: bool = False            #: a hand rotation θ(τ) = Θ (u − sin 2πu / 2π), not a constant rate

    def angle(self, tau_s):
        """Angle turned τ (s) after the segment's start, rad."""
        tau = np.asarray(tau_s, float)
        if not self.smooth:
            return self.rate_rps * tau
        duration = self.n_steps * self._step_s
        return self.rate_rps * duration * _ease(tau / duration)

    #: the step of the profile the segment belongs to, s (set by :meth:`Profile.build`)
    _step_s: float = 0.0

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
    def build(cls, attitudes, dwell_steps, slew_rate_rps: float, step_dt_s: float,
              rotation_steps: int | None = None, slews=None) -> Profile:
        """From held attitudes (C_ned_from_body each), their dwell lengths in steps, and the
        largest slew rate (rad/s); with ``rotation_steps`` each slew is a hand rotation of that
        many steps instead (the rate then unused). ``slews``: per attitude None (the shortest
        rotation from the previous one) or the rotation vector (3,) body axes, rad, that a named
        slew turns through (any angle, a full turn included; it must end on the attitude)."""
        segs, k = [], 0
        Cs = [np.asarray(C, float) for C in attitudes]
        slews = [None] * len(Cs) if slews is None else list(slews)
        for i, (C, n) in enumerate(zip(Cs, dwell_steps, strict=True)):
            if i:
                rel = Cs[i - 1].T @ C                             # exp([u×] θ), body axes
                phi = rotvec_from_C(rel) if slews[i] is None else np.asarray(slews[i], float)
                theta = float(np.linalg.norm(phi))
                if theta > 0:
                    smooth = rotation_steps is not None
                    n_slew = int(rotation_steps) if smooth else slew_steps(theta, slew_rate_rps, step_dt_s)
                    segs.append(Segment(k, n_slew, Cs[i - 1], phi / theta, theta / (n_slew * step_dt_s), smooth,
                                        float(step_dt_s)))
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
            # a constant-rate slew in its own order of operations (results bit-identical to before)
            phi = s.axis_body * s.angle(tau) if s.smooth else s.axis_body * s.rate_rps * tau
            out[idx] = s.C_start @ C_from_rotvec(phi)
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
        if s.smooth:
            out[sel] = _smooth_rates(s, t_a[sel] - t0, imu_dt_s, w_n, f_n)
            continue
        I = rotation_integral(s.axis_body, s.rate_rps, t_a[sel] - t0, t_a[sel] + imu_dt_s - t0)
        CbT = s.C_start.T
        out[sel, 0:3] = (s.rate_rps * imu_dt_s * s.axis_body + I @ (CbT @ w_n)) / imu_dt_s
        out[sel, 3:6] = (I @ (CbT @ f_n)) / imu_dt_s
    return out


def _ease(u):
    """A hand rotation's fraction of its angle at u = τ / D ∈ [0, 1]: u − sin 2πu / 2π."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    return u - np.sin(2 * np.pi * u) / (2 * np.pi)


def _smooth_rates(s: Segment, tau_a: np.ndarray, T: float, w_n: np.ndarray, f_n: np.ndarray) -> np.ndarray:
    """``[ω | f]`` (n, 6) of the samples starting τ_a after a hand rotation's start: the exact mean
    rate of the turn, the Earth rate and −g at the mid-sample attitude."""
    mid = 0.5 * (s.angle(tau_a) + s.angle(tau_a + T))                 # the mean of the ends' angles
    Cm = s.C_start @ C_from_rotvec(mid[:, None] * s.axis_body)          # (n, 3, 3)
    turn = (s.angle(tau_a + T) - s.angle(tau_a)) / T
    return np.concatenate([turn[:, None] * s.axis_body + np.einsum("nji,j->ni", Cm, w_n),
                           np.einsum("nji,j->ni", Cm, f_n)], axis=1)


def cover_sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` attitudes C_ned_from_body (n, 3, 3) whose "up" directions in the body cover the sphere:
    a Fibonacci lattice of n points (covering radius ≈ 2.73/√n rad, so every axis points within it of
    up and of down), turned by one uniform random rotation, in random order, each with a random
    heading. The draws: one rotation (4 normals), a permutation, n headings."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    lon = np.pi * (1.0 + 5 ** 0.5) * i
    up = np.column_stack([np.sqrt(1 - z**2) * np.cos(lon), np.sqrt(1 - z**2) * np.sin(lon), z])
    q = rng.standard_normal(4)
    up = up @ C_from_quat(q / np.linalg.norm(q)).T
    up = up[rng.permutation(n)]
    heading = rng.uniform(-np.pi, np.pi, n)
    out = np.empty((n, 3, 3))
    for k in range(n):
        # the body's up u_b is NED's −z: C_ned_from_body u_b = (0, 0, −1); any C with that, then a heading
        a = np.cross(up[k], [0.0, 0.0, -1.0])
        s_, c = np.linalg.norm(a), float(up[k] @ [0.0, 0.0, -1.0])
        tilt = C_from_rotvec(a / s_ * np.arctan2(s_, c)) if s_ > 1e-12 else (np.eye(3) if c > 0 else
                                                                               np.diag([1.0, -1.0, -1.0]))
        out[k] = C_from_rotvec(np.array([0.0, 0.0, heading[k]])) @ tilt
    return out


@dataclass(frozen=True)
class PosesSpec:
    """A hand-placed pose sequence (``motion.kind: poses``, SI): ``count`` poses, dwells drawn
    uniformly in ``dwell_range_s`` (whole steps), hand rotations of ``rotation_s`` between them."""

    count: int
    dwell_range_s: tuple[float, float]
    rotation_s: float


def poses_profile(spec: PosesSpec, first: np.ndarray, seed: int, step_dt_s: float) -> Profile:
    """The :class:`Profile` of a pose sequence: the first pose ``first`` (C_ned_from_body, the
    scenario's attitude), the other ``count − 1`` from :func:`cover_sphere`, joined by hand
    rotations of whole steps. Draws from the seed's ``poses`` stream (:func:`poses_stream`), in
    order: the dwells (``count`` uniforms, rounded to whole steps), then the attitudes."""
    rng = poses_stream(seed)
    dwell = _poses_dwells(spec, rng, step_dt_s)
    Cs = [np.asarray(first, float)] + list(cover_sphere(spec.count - 1, rng))
    return Profile.build(Cs, dwell, 1.0, step_dt_s, rotation_steps=_rotation_steps(spec, step_dt_s))


def poses_stream(seed: int) -> np.random.Generator:
    """The generator a scenario seed's pose sequence is drawn from (run 0's ``poses`` stream)."""
    return run_streams(int(seed), 0)["poses"]


def poses_length_s(spec: PosesSpec, seed: int, step_dt_s: float) -> float:
    """Length (s) of the pose sequence seed ``seed`` draws: its dwells and ``count − 1`` rotations
    (the dwells are the stream's first draws, so the attitudes need not be drawn)."""
    dwell = _poses_dwells(spec, poses_stream(seed), step_dt_s)
    return float(dwell.sum() + (spec.count - 1) * _rotation_steps(spec, step_dt_s)) * step_dt_s


def _poses_dwells(spec: PosesSpec, rng: np.random.Generator, step_dt_s: float) -> np.ndarray:
    return np.maximum(1, np.rint(rng.uniform(*spec.dwell_range_s, spec.count) / step_dt_s)).astype(int)


def _rotation_steps(spec: PosesSpec, step_dt_s: float) -> int:
    return max(1, int(round(spec.rotation_s / step_dt_s)))


#: a named slew's body axis → unit vector
AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def slew_rotvec(slew) -> np.ndarray:
    """The rotation vector (3,) body axes, rad, of a named slew ``{axis: x|y|z, angle_deg}``."""
    return AXES[str(slew["axis"])] * float(slew["angle_deg"]) * DEG


def resolve_slews(positions, defaults: dict) -> list[dict]:
    """Raw positions (dicts) with each named slew's attitude filled in: the previous position's
    attitude turned by the slew about its body axis, C_k = C_k−1 exp([u×] θ), as 3-2-1 angles
    (roll and yaw unwrapped to within 180° of the previous's, inside ±360°). A position that gives
    both a slew and angles must agree with it (1e-6 rad): else ``ValueError`` naming it. Angles
    missing elsewhere are ``defaults``'."""
    keys = ("roll_deg", "pitch_deg", "yaw_deg")
    out, prev = [], None
    for i, p in enumerate(positions):
        q = dict(p)
        slew = q.get("slew")
        if slew is not None:
            if prev is None:
                raise ValueError("motion.positions.0.slew: the first position has no previous attitude to turn "
                                 "from: give its angles")
            C = C_ned_from_body_euler(*(float(prev[k]) * DEG for k in keys)) @ C_from_rotvec(slew_rotvec(slew))
            eul = np.round(np.degrees(euler_from_C_ned_from_body(C)), 12) + 0.0     # no −0 or 1e-15° left
            for j in (0, 2):                                        # roll, yaw: nearest the previous's
                eul[j] += 360.0 * np.round((float(prev[keys[j]]) - eul[j]) / 360.0)
                eul[j] = eul[j] - 360.0 * np.sign(eul[j]) if abs(eul[j]) > 360.0 else eul[j]
            given = [k for k in keys if k in q]
            if given:
                Cg = C_ned_from_body_euler(*(float(q.get(k, defaults[k])) * DEG for k in keys))
                off = float(np.linalg.norm(rotvec_from_C(Cg.T @ C)))
                if off > 1e-6:
                    raise ValueError(f"motion.positions.{i}: slew {slew['axis']} {float(slew['angle_deg']):g}° "
                                     f"from the previous position ends at roll {eul[0]:.6g}°, pitch {eul[1]:.6g}°, "
                                     f"yaw {eul[2]:.6g}°, {np.degrees(off):.3g}° from the angles given: give one "
                                     "of the two")
            else:
                q.update({k: float(v) for k, v in zip(keys, eul, strict=True)})
        out.append(q)
        prev = {k: q.get(k, defaults[k]) for k in keys}
    return out


def profile_length_s(positions, slew_rate_dps: float, step_dt_s: float) -> float:
    """Length (s) of a profile from its raw positions (dicts with ``roll_deg``, ``pitch_deg``,
    ``yaw_deg``, ``dwell_s``, optionally a named ``slew``; missing angles 0): the dwells plus the
    whole-step slews."""
    Cs = [C_ned_from_body_euler(*(float(p.get(k, 0.0)) * DEG for k in ("roll_deg", "pitch_deg", "yaw_deg")))
          for p in positions]
    steps = sum(round(float(p["dwell_s"]) / step_dt_s) for p in positions)
    for a, b, p in zip(Cs[:-1], Cs[1:], positions[1:], strict=True):
        named = p.get("slew")
        theta = (float(np.linalg.norm(slew_rotvec(named))) if named is not None
                 else float(np.linalg.norm(rotvec_from_C(a.T @ b))))
        if theta > 0:
            steps += slew_steps(theta, slew_rate_dps * DEG, step_dt_s)
    return steps * step_dt_s
