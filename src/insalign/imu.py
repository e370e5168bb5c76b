"""Stationary IMU simulator: angular and velocity increments at the IMU rate, body axes.

For a vehicle at rest at a known position (assignment, "Simulação")::

    f_b = D_b^t (−g_NED) + ∇_b + n_a ,   Δβ_j = f_b T
    ω_b = D_b^t Ω_NED    + ε_b + n_g ,   α_j  = ω_b T

``n_a``, ``n_g`` are white Gaussian sequences with σ per sample (per axis). Each run draws from
its own :class:`numpy.random.Generator`; the draw order of one run never depends on the batch.

:meth:`ImuSimulator.increments` is the plain form; :func:`increments_lanes` the compiled
per-lane form the engine uses (same arithmetic, from the same raw draws :meth:`ImuSimulator.draw`).
"""

from __future__ import annotations

import numpy as np

from .jit import kernel
from .plan import Plan


def true_specific_force_body(plan: Plan) -> np.ndarray:
    """Specific force the accelerometers sense at rest, body axes, m/s²: ``D_b^t (−g_NED)``."""
    return plan.C_body_from_ned @ (-plan.gravity_ned)


def true_angular_rate_body(plan: Plan) -> np.ndarray:
    """Angular rate the gyros sense at rest (Earth rate), body axes, rad/s: ``D_b^t Ω_NED``."""
    return plan.C_body_from_ned @ plan.earth_rate_ned_rps


class ImuSimulator:
    """Increments for a batch of runs, drawn chunk by chunk.

    Parameters
    ----------
    plan : Plan
    generators : list of numpy.random.Generator
        One stream per run (leading axis of every output).
    accel_bias_body, gyro_drift_body : ndarray, shape (B, 3)
        True ∇_b (m/s²) and ε_b (rad/s) of each run.
    """

    def __init__(self, plan: Plan, generators, accel_bias_body, gyro_drift_body, total_samples: int | None = None):
        self.T = plan.imu_dt_s
        self.generators = list(generators)
        self.f_true = true_specific_force_body(plan)
        self.w_true = true_angular_rate_body(plan)
        self.bias = np.asarray(accel_bias_body, float)
        self.drift = np.asarray(gyro_drift_body, float)
        self.sigma = np.concatenate([plan.gyro_noise_rps, plan.accel_noise_mps2])
        self.noisy = bool(np.any(self.sigma > 0))
        self._left = total_samples                  # samples still to be used (None: unknown)
        self._buf = np.empty((len(self.generators), 0, 6))
        self._pos = 0

    #: Samples drawn per run and Generator call (amortises the call; a Generator's normal stream
    #: does not depend on how it is split into calls, so this has no effect on the numbers).
    DRAW_BLOCK = 512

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
        rate *= self.T
        return rate[..., :3], rate[..., 3:]


def draw_truth(plan: Plan, generators) -> tuple[np.ndarray, np.ndarray]:
    """True ∇_b (m/s²) and ε_b (rad/s) of each run, (B, 3) each: the scenario's fixed values, plus
    a Gaussian draw from the run's own truth stream in drawn-truth mode (``imu.*_sigma_*``)."""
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


@kernel
def increments_lanes(raw, row0, b0, nb, sigma, mean, T, a, f, W):
    """:meth:`ImuSimulator.increments` of one step for the W runs ``b0 … b0 + W − 1`` of a batch.

    raw (B, rows, 6): standard normals from :meth:`ImuSimulator.draw`, the step's four samples
    at rows ``row0 … row0 + 3``; lanes ≥ nb repeat run ``b0 + nb − 1`` (computed, never stored).
    sigma (6,): σ per sample; mean (6, W): :attr:`ImuSimulator.mean_rate` of the lanes.
    Out: a, f (4, 3, W) angular (rad) and velocity (m/s) increments.
    """
    for s in range(4):
        for c in range(3):
            sa, sf = sigma[c], sigma[3 + c]
            for w in range(W):
                bb = b0 + min(w, nb - 1)
                a[s, c, w] = (raw[bb, row0 + s, c] * sa + mean[c, w]) * T
                f[s, c, w] = (raw[bb, row0 + s, 3 + c] * sf + mean[3 + c, w]) * T
