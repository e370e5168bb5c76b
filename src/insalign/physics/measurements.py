"""Aiding measurements: each one gives (z, H, R) for a batch of runs.

A measurement is simulated from its own seed stream (:meth:`simulate`: the sensor's samples
for the next n steps of every run), turned into a filter measurement by :meth:`z` (plain numpy)
or its compiled per-lane form (``*_z_lanes``, with its plain twin ``*_z_lanes_numpy``), and
modelled by a row block ``H`` (m, N) and variances ``R`` (m,): the :class:`Measurement`
protocol. :class:`Aiding` stacks the measurements of a plan (:meth:`Aiding.of` builds them
from an :class:`AidingSpec`, SI numbers the plan derives once); the time loop's *measure* phase is
:func:`aiding_z_lanes`, which runs each part's kernel on its rows. A new aiding sensor is one
class here, its kernel and twin, and its branch in :func:`aiding_z_lanes` (and its twin): the
engine and the loop do not change.

* :class:`Velocity` — the vehicle is at rest, so the INS velocity is the velocity error:
  ``z = V_INS (+ white noise if simulated)``, ``H = [I 0 0 0]``.
* :class:`Velocity` with a lever arm r (an IMU off the centre of a swaying or rocking base): the
  IMU moves by ``ω_nb^b × r`` about the centre, so ``z = V_INS − D_p^b (ω̂_nb^b × r)`` with ω̂ the
  gyros' rate at the step's end less the Earth rate. The centre's own motion (a sway's surge,
  sway, heave) is in z too: by default (``motion.centre_model: oscillator``) it is a state
  group per moving axis, an undamped oscillator whose in-phase state enters the velocity rows
  (``AidingSpec.centre_H``); with ``centre_model: white_peak`` it enters R at its peak square
  ``(a ω)²`` per axis instead (the earlier model: pessimistic at the end, optimistic in the
  first minute, docs/base-motion.md §4).
* :class:`Magnetometer` — body-axes field ``m̃_b = D_b^t m_NED + n`` resolved with the INS
  attitude: ``z = D_p^b m̃_b − m_NED ≈ [m_NED×] ψ + noise``, ``H = [0 [m_NED×] 0 0]`` (the
  derivation and the sign are in ``docs/algorithms.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from insalign.core.jit import kernel
from insalign.core.rotations import skew
from insalign.core.states import N_STATES, PSI, V

#: The kinds the compiled measure phase (:func:`aiding_z_lanes`) dispatches on.
VELOCITY, MAGNETOMETER, LEVER_ARM_VELOCITY = 0, 1, 2


@runtime_checkable
class Measurement(Protocol):
    """One aiding measurement of the filter (z, H, R), simulated from its own seed stream."""

    name: str       #: what it is called in results and options
    stream: str     #: the run's seed stream it draws from (:func:`insalign.core.seeds.run_streams`)
    m: int          #: its rows
    kind: int       #: its branch of :func:`aiding_z_lanes`

    @property
    def H(self) -> np.ndarray:
        """(m, 12) its rows of the measurement matrix over the 12-state core."""

    @property
    def R(self) -> np.ndarray:
        """(m,) its measurement variances (SI)."""

    @property
    def constants(self) -> np.ndarray:
        """(m,) what its z kernel needs besides the samples (SI; e.g. the magnetometer's m_NED)."""

    needs_rates: bool  #: its z needs the gyros' rate at each step (:meth:`Aiding.samples` passes them)

    def simulate(self, generators, n: int, C_body_from_ned=None) -> np.ndarray | None:
        """Its samples for the next n steps of every run (B, n, m), or None when nothing is drawn;
        ``C_body_from_ned`` (B or 1, n, 3, 3): the true attitude at each step's end when the body turns."""

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray | None) -> np.ndarray:
        """z (B, m) after a step from the INS velocity (B, 3) m/s, attitude (B, 3, 3) and the sample."""


def step_end_weights(n_sub: int) -> np.ndarray:
    """(n_sub,) weights of the gyro rate at a step's end from its n_sub samples (centres at
    (i + ½) T): the least-squares quadratic through them evaluated at the end (a line for two or
    three samples). A line left the sway's curvature in ω̂: for four samples ``1.375 T² ω̈``, on a
    5° roll at 15 s and a 25 m lever arm 1e-5 m/s, σ_v, with the sway's phase; the quadratic's
    miss is third order."""
    c = np.arange(n_sub) + 0.5 - 0.5 * n_sub                  # sample centres from the step's middle
    deg = 2 if n_sub >= 4 else 1
    X = np.vander(c, deg + 1, increasing=True)
    end = (0.5 * n_sub) ** np.arange(deg + 1)
    return end @ np.linalg.pinv(X)


def _draw(generators, n: int) -> np.ndarray:
    """(B, n, 3) standard normals: run b's next (n, 3) draws of its own stream."""
    out = np.empty((len(generators), n, 3))
    for b, g in enumerate(generators):
        g.standard_normal((n, 3), out=out[b])
    return out


class Velocity:
    """The INS velocity against the known zero velocity of the vehicle (m/s, NED)."""

    name = "velocity"
    stream = "velocity"
    m = 3
    kind = VELOCITY
    constants = np.zeros(3)

    def __init__(self, sigma_mps: float, noise_mps: float = 0.0, lever_arm_m=None, motion_var_mps2=None,
                 earth_rate_ned=None):
        self.sigma_mps = float(sigma_mps)            #: σ the filter assumes (R)
        self.noise_mps = float(noise_mps)            #: σ of the noise simulated on z (0: none)
        r = np.zeros(3) if lever_arm_m is None else np.asarray(lever_arm_m, float)
        self.lever_arm_m = r                         #: IMU from the centre of rotation, body axes, m
        #: (3,) the centre's velocity variance per NED axis that R adds, m²/s²
        self.motion_var = np.zeros(3) if motion_var_mps2 is None else np.asarray(motion_var_mps2, float)
        self.earth_rate_ned = np.zeros(3) if earth_rate_ned is None else np.asarray(earth_rate_ned, float)
        if np.any(r != 0):
            self.kind = LEVER_ARM_VELOCITY

    @property
    def needs_rates(self) -> bool:
        """z needs the gyros' rate at each step (a lever arm)."""
        return self.kind == LEVER_ARM_VELOCITY

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, N_STATES))
        H[:, V] = np.eye(3)
        return H

    @property
    def R(self) -> np.ndarray:
        return np.full(self.m, self.sigma_mps ** 2) + self.motion_var

    def simulate(self, generators, n: int, C_body_from_ned=None) -> np.ndarray | None:
        """Noise on z for the next n steps, (B, n, 3) m/s, or None when not simulated (the true
        attitude ``C_body_from_ned`` does not enter it)."""
        if self.noise_mps <= 0:
            return None
        out = _draw(generators, n)
        out *= self.noise_mps
        return out

    def lever_samples(self, noise, rates, C_first) -> np.ndarray:
        """The samples of the lever-arm kind (B, n, 3), body axes, m/s: ``ω̂_nb^b × r`` from the
        step-end gyro rates (B, n, 3) less the Earth rate at the coarse attitude C_first (B, 3, 3),
        minus the simulated noise (isotropic: in body axes it has the same law as in NED)."""
        w_ie = np.einsum("bji,j->bi", C_first, self.earth_rate_ned)        # C_bn Ω_NED
        out = np.cross(rates - w_ie[:, None], self.lever_arm_m)
        return out if noise is None else out - noise

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray | None) -> np.ndarray:
        """z (B, 3) after a step: ``V_INS`` plus the simulated noise ``sample`` (B, 3) if any; with
        a lever arm ``V_INS − D_p^b sample`` (:meth:`lever_samples`)."""
        if self.kind == LEVER_ARM_VELOCITY:
            return v_ned - (C_ned_from_body @ sample[..., None])[..., 0]
        return v_ned.copy() if sample is None else v_ned + sample


class Magnetometer:
    """A three-axis magnetometer resolved in the computed NED frame (nT)."""

    name = "magnetometer"
    stream = "mag"
    m = 3
    kind = MAGNETOMETER
    needs_rates = False

    def __init__(self, field_ned_nT: np.ndarray, sigma_nT: float, C_body_from_ned: np.ndarray):
        self.field_ned_nT = np.asarray(field_ned_nT, float)
        self.sigma_nT = float(sigma_nT)
        self.field_body_nT = np.asarray(C_body_from_ned, float) @ self.field_ned_nT   #: true m_b

    @property
    def constants(self) -> np.ndarray:
        return self.field_ned_nT

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, N_STATES))
        H[:, PSI] = skew(self.field_ned_nT)
        return H

    @property
    def R(self) -> np.ndarray:
        return np.full(self.m, self.sigma_nT ** 2)

    def simulate(self, generators, n: int, C_body_from_ned=None) -> np.ndarray:
        """The sensor's body-axes samples m̃_b for the next n steps, (B, n, 3) nT: the true field in
        body axes at each step's end — ``C_body_from_ned`` (B or 1, n, 3, 3) when the body turns
        (a turntable, a moving base), else the one attitude's — plus the noise."""
        out = _draw(generators, n)
        out *= self.sigma_nT
        if C_body_from_ned is None:
            out += self.field_body_nT
        else:
            out += np.asarray(C_body_from_ned, float) @ self.field_ned_nT
        return out

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray) -> np.ndarray:
        """z (B, 3): ``D_p^b m̃_b − m_NED`` from the INS attitude after the step."""
        return (C_ned_from_body @ sample[..., None])[..., 0] - self.field_ned_nT


@dataclass(frozen=True)
class AidingSpec:
    """What the aiding measurements need (SI; NED and body axes; the plan builds it,
    ``Plan.aiding_spec``): :meth:`Aiding.of` turns it into the stacked measurements."""

    velocity_sigma_mps: float                       #: σ of the velocity measurement the filter assumes (R), m/s
    earth_rate_ned_rps: np.ndarray                  #: (3,) Ω_NED, rad/s (the lever arm's ω̂_nb^b)
    C_body_from_ned: np.ndarray                     #: (3, 3) the true attitude ``D_b^t`` (the magnetometer's m_b)
    n_states: int = N_STATES                        #: the filter's state count (later groups: zero columns of H)
    velocity_noise_mps: float = 0.0                 #: σ of the white noise simulated on z, m/s (0: none)
    lever_arm_m: np.ndarray | None = None           #: (3,) IMU from the centre of rotation, body axes, m; None: 0
    #: (3,) the centre's velocity variance per NED axis that R adds (a moving base), m²/s²; None: still
    centre_velocity_var_mps2: np.ndarray | None = None
    #: (3, n_states) the velocity rows' columns of the centre-velocity states (``v_c`` in NED:
    #: ``C_level`` on each in-phase state), None: the centre is in R or does not move
    centre_H: np.ndarray | None = None
    mag_field_ned_nT: np.ndarray | None = None      #: (3,) m_NED, nT; None: no magnetometer
    mag_sigma_nT: float = 0.0                       #: σ of each magnetometer axis, nT


class Aiding:
    """The measurements of a plan, stacked: velocity first, then the magnetometer."""

    def __init__(self, parts, n_states: int = N_STATES):
        self.parts = tuple(parts)
        self.m = sum(p.m for p in self.parts)
        self.n_states = n_states          #: the filter's state count (later groups: zero columns)

    @classmethod
    def of(cls, spec: AidingSpec) -> Aiding:
        """The stacked measurements of an aiding specification.

        Parameters
        ----------
        spec : AidingSpec
            σ, lever arm, the centre's motion variance and the magnetometer's field (SI; NED and
            body axes), and the filter's state count.

        Returns
        -------
        Aiding
            :class:`Velocity` (with its lever arm when set), then :class:`Magnetometer` when
            ``spec.mag_field_ned_nT`` is set.
        """
        parts = [Velocity(spec.velocity_sigma_mps, spec.velocity_noise_mps, spec.lever_arm_m,
                          spec.centre_velocity_var_mps2, spec.earth_rate_ned_rps)]
        if spec.mag_field_ned_nT is not None:
            parts.append(Magnetometer(spec.mag_field_ned_nT, spec.mag_sigma_nT, spec.C_body_from_ned))
        out = cls(parts, spec.n_states)
        out.centre_H = spec.centre_H
        return out

    centre_H = None       #: (3, n) the centre states' columns of the velocity rows (None: none)

    def part(self, name: str):
        return next((p for p in self.parts if p.name == name), None)

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, self.n_states))
        H[:, :N_STATES] = np.concatenate([p.H for p in self.parts])
        if self.centre_H is not None:            # z = ΔV + v_c: the velocity part is first
            H[0:3] += self.centre_H
        return H

    @property
    def R(self) -> np.ndarray:
        return np.concatenate([p.R for p in self.parts])

    def simulate(self, streams, n: int, C_body_from_ned=None) -> list:
        """Samples of every part for the next n steps (each (B, n, 3) or None); ``C_body_from_ned``
        (B or 1, n, 3, 3): the true attitude at each step's end when the body turns."""
        return [p.simulate([s[p.stream] for s in streams], n, C_body_from_ned) for p in self.parts]

    @property
    def part_rows(self) -> np.ndarray:
        """(k, 2) int: each part's kind and first row (what :func:`aiding_z_lanes` reads)."""
        rows = np.cumsum([0] + [p.m for p in self.parts])[:-1]
        return np.array([[p.kind, r] for p, r in zip(self.parts, rows, strict=True)], dtype=np.int64).reshape(-1, 2)

    @property
    def constants(self) -> np.ndarray:
        """(m,) the parts' constants side by side."""
        return np.concatenate([np.asarray(p.constants, float) for p in self.parts])

    @property
    def needs_rates(self) -> bool:
        """A part's z needs the gyros' rate at each step (:meth:`samples` then takes them)."""
        return any(p.needs_rates for p in self.parts)

    @property
    def needs_attitude(self) -> bool:
        """A part's simulated samples follow the true attitude (the magnetometer's field in body axes)."""
        return any(p.kind == MAGNETOMETER for p in self.parts)

    def samples(self, streams, n: int, rates=None, C_first=None, C_body_from_ned=None) -> np.ndarray:
        """(B, n, m) every part's samples side by side for the next n steps (zeros for a part that
        draws none: its z kernel then adds exact zeros). ``rates`` (B, n, 3): the gyro rate at
        each step's end, and ``C_first`` (B, 3, 3) the coarse attitude, when :attr:`needs_rates`;
        ``C_body_from_ned`` (B or 1, n, 3, 3) the true attitude at each step's end when the body
        turns (None: it does not)."""
        out = np.zeros((len(streams), n, self.m))
        r = 0
        for p, x in zip(self.parts, self.simulate(streams, n, C_body_from_ned), strict=True):
            if p.needs_rates:
                x = p.lever_samples(x, rates, C_first)
            if x is not None:
                out[:, :, r:r + p.m] = x
            r += p.m
        return out

    def z(self, v_ned, C_ned_from_body, samples) -> np.ndarray:
        """Stacked z (B, m) from the INS state after a step and each part's sample of that step."""
        return np.concatenate([p.z(v_ned, C_ned_from_body, s) for p, s in zip(self.parts, samples, strict=True)],
                              axis=-1)


# --- compiled per-lane forms -------------------------------------------------------------------

@kernel
def velocity_z_lanes(v, samples, col0, i, b0, nb, z, row0, W):
    """:meth:`Velocity.z` into rows row0..row0+2 of z (m, W): ``V_INS`` plus the noise in columns
    col0..col0+2 of samples (B, n, m) at step i of the chunk (zeros when none is simulated);
    lanes ≥ nb repeat run b0 + nb − 1."""
    for s in range(3):
        for w in range(W):
            z[row0 + s, w] = v[s, w] + samples[b0 + min(w, nb - 1), i, col0 + s]


def velocity_z_lanes_numpy(v, samples, col0, i, b0, nb, z, row0, W):
    """Plain twin of :func:`velocity_z_lanes`."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    z[row0:row0 + 3] = v + np.moveaxis(samples[bb, i, col0:col0 + 3], 0, -1)


@kernel
def lever_arm_velocity_z_lanes(v, C, samples, col0, i, b0, nb, z, row0, W):
    """:meth:`Velocity.z` with a lever arm into rows row0..row0+2 of z (m, W): ``V_INS − D_p^b s``
    with s (body axes, m/s) in columns col0..col0+2 of samples (B, n, m) at step i of the chunk."""
    for r in range(3):
        for w in range(W):
            bb = b0 + min(w, nb - 1)
            s = (C[r, 0, w] * samples[bb, i, col0] + C[r, 1, w] * samples[bb, i, col0 + 1]
                 + C[r, 2, w] * samples[bb, i, col0 + 2])
            z[row0 + r, w] = v[r, w] - s


def lever_arm_velocity_z_lanes_numpy(v, C, samples, col0, i, b0, nb, z, row0, W):
    """Plain twin of :func:`lever_arm_velocity_z_lanes`."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    Cb = np.ascontiguousarray(np.moveaxis(C, -1, 0))
    zb = (Cb @ np.ascontiguousarray(samples[bb, i, col0:col0 + 3])[..., None])[..., 0]
    z[row0:row0 + 3] = v - np.moveaxis(zb, 0, -1)


@kernel
def magnetometer_z_lanes(C, samples, col0, i, b0, nb, consts, z, row0, W):
    """:meth:`Magnetometer.z` into rows row0..row0+2 of z (m, W) from the INS attitudes
    C (3, 3, W), the samples m̃_b (nT) in columns col0..col0+2 of samples (B, n, m) at step i
    of the chunk, and m_NED in consts[row0:row0 + 3]."""
    for r in range(3):
        for w in range(W):
            bb = b0 + min(w, nb - 1)
            s = (C[r, 0, w] * samples[bb, i, col0] + C[r, 1, w] * samples[bb, i, col0 + 1]
                 + C[r, 2, w] * samples[bb, i, col0 + 2])
            z[row0 + r, w] = s - consts[row0 + r]


def magnetometer_z_lanes_numpy(C, samples, col0, i, b0, nb, consts, z, row0, W):
    """Plain twin of :func:`magnetometer_z_lanes`: ``D_p^b m̃_b − m_NED``."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    Cb = np.ascontiguousarray(np.moveaxis(C, -1, 0))
    zb = (Cb @ np.ascontiguousarray(samples[bb, i, col0:col0 + 3])[..., None])[..., 0] - consts[row0:row0 + 3]
    z[row0:row0 + 3] = np.moveaxis(zb, 0, -1)


@kernel
def aiding_z_lanes(parts, v, C, samples, consts, i, b0, nb, z, W):
    """The loop's *measure* phase: z (m, W) of the aiding set after step i of the chunk, each part
    (``parts`` (k, 2): kind, first row; :attr:`Aiding.part_rows`) on its rows, from its columns of
    samples (B, n, m) and consts (m,) (:meth:`Aiding.samples`, :attr:`Aiding.constants`)."""
    for j in range(parts.shape[0]):
        kind, r0 = parts[j, 0], parts[j, 1]
        if kind == VELOCITY:
            velocity_z_lanes(v, samples, r0, i, b0, nb, z, r0, W)
        elif kind == MAGNETOMETER:
            magnetometer_z_lanes(C, samples, r0, i, b0, nb, consts, z, r0, W)
        elif kind == LEVER_ARM_VELOCITY:
            lever_arm_velocity_z_lanes(v, C, samples, r0, i, b0, nb, z, r0, W)


def aiding_z_lanes_numpy(parts, v, C, samples, consts, i, b0, nb, z, W):
    """Plain twin of :func:`aiding_z_lanes`."""
    for kind, r0 in parts:
        if kind == VELOCITY:
            velocity_z_lanes_numpy(v, samples, r0, i, b0, nb, z, r0, W)
        elif kind == MAGNETOMETER:
            magnetometer_z_lanes_numpy(C, samples, r0, i, b0, nb, consts, z, r0, W)
        elif kind == LEVER_ARM_VELOCITY:
            lever_arm_velocity_z_lanes_numpy(v, C, samples, r0, i, b0, nb, z, r0, W)
