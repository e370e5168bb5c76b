"""Aiding measurements: each one gives (z, H, R) for a batch of runs.

A measurement is simulated from its own seed stream (:meth:`simulate`: the sensor's samples
for the next n steps of every run), turned into a filter measurement by :meth:`z` (plain numpy)
or its compiled per-lane form (``*_z_lanes``, what the engine calls), and modelled by a row
block ``H`` (m, N) and variances ``R`` (m,). :class:`Aiding` stacks the measurements of a plan.
A new aiding sensor is one more class here (and one line in the engine's measurement step).

* :class:`Velocity` — the vehicle is at rest, so the INS velocity is the velocity error:
  ``z = V_INS (+ white noise if simulated)``, ``H = [I 0 0 0]``.
* :class:`Magnetometer` — body-axes field ``m̃_b = D_b^t m_NED + n`` resolved with the INS
  attitude: ``z = D_p^b m̃_b − m_NED ≈ [m_NED×] ψ + noise``, ``H = [0 [m_NED×] 0 0]`` (the
  derivation and the sign are in ``docs/algorithms.md``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from insalign.core.jit import kernel
from insalign.core.rotations import skew
from insalign.core.states import N_STATES, PSI, V

if TYPE_CHECKING:        # the plan is only a type here: physics does not import the layer above
    from insalign.scenario.plan import Plan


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

    def __init__(self, sigma_mps: float, noise_mps: float = 0.0):
        self.sigma_mps = float(sigma_mps)            #: σ the filter assumes (R)
        self.noise_mps = float(noise_mps)            #: σ of the noise simulated on z (0: none)

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, N_STATES))
        H[:, V] = np.eye(3)
        return H

    @property
    def R(self) -> np.ndarray:
        return np.full(self.m, self.sigma_mps ** 2)

    def simulate(self, generators, n: int) -> np.ndarray | None:
        """Noise on z for the next n steps, (B, n, 3) m/s, or None when not simulated."""
        if self.noise_mps <= 0:
            return None
        out = _draw(generators, n)
        out *= self.noise_mps
        return out

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray | None) -> np.ndarray:
        """z (B, 3) after a step: ``V_INS`` plus the simulated noise ``sample`` (B, 3) if any."""
        return v_ned.copy() if sample is None else v_ned + sample


class Magnetometer:
    """A three-axis magnetometer resolved in the computed NED frame (nT)."""

    name = "magnetometer"
    stream = "mag"
    m = 3

    def __init__(self, field_ned_nT: np.ndarray, sigma_nT: float, C_body_from_ned: np.ndarray):
        self.field_ned_nT = np.asarray(field_ned_nT, float)
        self.sigma_nT = float(sigma_nT)
        self.field_body_nT = np.asarray(C_body_from_ned, float) @ self.field_ned_nT   #: true m_b

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, N_STATES))
        H[:, PSI] = skew(self.field_ned_nT)
        return H

    @property
    def R(self) -> np.ndarray:
        return np.full(self.m, self.sigma_nT ** 2)

    def simulate(self, generators, n: int) -> np.ndarray:
        """The sensor's body-axes samples m̃_b for the next n steps, (B, n, 3) nT."""
        out = _draw(generators, n)
        out *= self.sigma_nT
        out += self.field_body_nT
        return out

    def z(self, v_ned: np.ndarray, C_ned_from_body: np.ndarray, sample: np.ndarray) -> np.ndarray:
        """z (B, 3): ``D_p^b m̃_b − m_NED`` from the INS attitude after the step."""
        return (C_ned_from_body @ sample[..., None])[..., 0] - self.field_ned_nT


class Aiding:
    """The measurements of a plan, stacked: velocity first, then the magnetometer."""

    def __init__(self, parts, n_states: int = N_STATES):
        self.parts = tuple(parts)
        self.m = sum(p.m for p in self.parts)
        self.n_states = n_states          #: the filter's state count (later groups: zero columns)

    @classmethod
    def of(cls, plan: Plan) -> Aiding:
        parts = [Velocity(plan.velocity_sigma_mps, plan.velocity_noise_mps)]
        if plan.magnetometer:
            parts.append(Magnetometer(plan.mag_field_ned_nT, plan.mag_sigma_nT, plan.C_body_from_ned))
        return cls(parts, plan.layout.n)

    def part(self, name: str):
        return next((p for p in self.parts if p.name == name), None)

    @property
    def H(self) -> np.ndarray:
        H = np.zeros((self.m, self.n_states))
        H[:, :N_STATES] = np.concatenate([p.H for p in self.parts])
        return H

    @property
    def R(self) -> np.ndarray:
        return np.concatenate([p.R for p in self.parts])

    def simulate(self, streams, n: int) -> list:
        """Samples of every part for the next n steps (each (B, n, 3) or None)."""
        return [p.simulate([s[p.stream] for s in streams], n) for p in self.parts]

    def z(self, v_ned, C_ned_from_body, samples) -> np.ndarray:
        """Stacked z (B, m) from the INS state after a step and each part's sample of that step."""
        return np.concatenate([p.z(v_ned, C_ned_from_body, s) for p, s in zip(self.parts, samples, strict=True)],
                              axis=-1)


# --- compiled per-lane forms -------------------------------------------------------------------

@kernel
def velocity_z_lanes(v, noise, i, b0, nb, z, row0, W):
    """:meth:`Velocity.z` into rows row0..row0+2 of z (m, W); noise (B, n, 3) at step i of the
    chunk, or an empty (B, 0, 3) array for none; lanes ≥ nb repeat run b0 + nb − 1."""
    if noise.shape[1] == 0:
        for s in range(3):
            for w in range(W):
                z[row0 + s, w] = v[s, w]
        return
    for s in range(3):
        for w in range(W):
            z[row0 + s, w] = v[s, w] + noise[b0 + min(w, nb - 1), i, s]


@kernel
def magnetometer_z_lanes(C, sample, i, b0, nb, field, z, row0, W):
    """:meth:`Magnetometer.z` into rows row0..row0+2 of z (m, W) from the INS attitudes
    C (3, 3, W) and the samples (B, n, 3) nT at step i of the chunk."""
    for r in range(3):
        for w in range(W):
            bb = b0 + min(w, nb - 1)
            s = C[r, 0, w] * sample[bb, i, 0] + C[r, 1, w] * sample[bb, i, 1] + C[r, 2, w] * sample[bb, i, 2]
            z[row0 + r, w] = s - field[r]


def velocity_z_lanes_numpy(v, noise, i, b0, nb, z, row0, W):
    """Plain twin of :func:`velocity_z_lanes` (:meth:`Velocity.z`)."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    z[row0:row0 + 3] = v if noise.shape[1] == 0 else v + np.moveaxis(noise[bb, i], 0, -1)


def magnetometer_z_lanes_numpy(C, sample, i, b0, nb, field, z, row0, W):
    """Plain twin of :func:`magnetometer_z_lanes`: ``D_p^b m̃_b − m_NED`` (:meth:`Magnetometer.z`)."""
    bb = b0 + np.minimum(np.arange(W), nb - 1)
    Cb = np.moveaxis(C, -1, 0)
    z[row0:row0 + 3] = np.moveaxis((Cb @ sample[bb, i][..., None])[..., 0] - field, 0, -1)
