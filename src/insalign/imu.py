"""Stationary IMU simulator: angular and velocity increments at the IMU rate, body axes.

For a vehicle at rest at a known position (assignment, "Simulação")::

    f_b = D_b^t (−g_NED) + ∇_b + n_a ,   Δβ_j = f_b T
    ω_b = D_b^t Ω_NED    + ε_b + n_g ,   α_j  = ω_b T

``n_a``, ``n_g`` are white Gaussian sequences with σ per sample (per axis). Each run draws from
its own :class:`numpy.random.Generator`; the draw order of one run never depends on the batch.
"""

from __future__ import annotations

import numpy as np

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

    def __init__(self, plan: Plan, generators, accel_bias_body, gyro_drift_body):
        self.T = plan.imu_dt_s
        self.generators = list(generators)
        self.f_true = true_specific_force_body(plan)
        self.w_true = true_angular_rate_body(plan)
        self.bias = np.asarray(accel_bias_body, float)
        self.drift = np.asarray(gyro_drift_body, float)
        self.sigma = np.concatenate([plan.gyro_noise_rps, plan.accel_noise_mps2])
        self.noisy = bool(np.any(self.sigma > 0))

    def increments(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Next ``n`` increments of every run.

        Returns
        -------
        dtheta : ndarray, shape (B, n, 3)
            Angular increments α_j, rad.
        dv : ndarray, shape (B, n, 3)
            Velocity increments Δβ_j, m/s.
        """
        B = len(self.generators)
        rate = np.empty((B, n, 6))
        if self.noisy:
            # one (n, 6) draw per run keeps each run's stream independent of the batch layout
            for b, g in enumerate(self.generators):
                g.standard_normal((n, 6), out=rate[b])
            rate *= self.sigma
        else:
            rate[...] = 0.0
        rate[..., :3] += self.w_true + self.drift[:, None, :]
        rate[..., 3:] += self.f_true + self.bias[:, None, :]
        rate *= self.T
        return rate[..., :3], rate[..., 3:]
