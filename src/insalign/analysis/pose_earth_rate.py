"""The Earth rate in a pose log's gyros (``align calibrate`` with a site): the gyro bias and the
first pose's heading from the poses' mean rates, the poses' attitudes chained by the gyros
(:func:`earth_rate_bias`). A gyro that resolves the Earth rate's horizontal part gets its bias
without the Earth rate's projection (≤ 15 °/h); a MEMS log that does not is left as it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.core.earth import earth_rate_ned


@dataclass
class EarthRate:
    """The gyro bias with the Earth rate taken out (:func:`earth_rate_bias`): bias (3,) rad/s and its
    covariance (3, 3); the horizontal Earth rate's direction cosines (u, v) in the first pose's
    reference frame with their σ (2,); ``resolved`` when both σ are below
    :data:`EARTH_RATE_RESOLVED`; ``consistent`` when |(u, v)| is 1 within :data:`EARTH_RATE_SIGMAS`
    σ (the poses' rates are the Earth rate's: no bias drifting between poses, the right latitude);
    the first pose's heading, rad; the Earth rate in body axes at each pose (P, 3), rad/s."""

    bias: np.ndarray
    cov: np.ndarray
    uv: np.ndarray
    uv_sigma: np.ndarray
    resolved: bool
    consistent: bool
    heading_rad: float
    body: np.ndarray


#: the Earth rate's horizontal part is taken as seen when the σ of its direction cosines is below this
EARTH_RATE_RESOLVED = 0.1
#: |(u, v)| must be 1 within this many σ for the Earth-rate model to be taken
EARTH_RATE_SIGMAS = 4.0


def pose_attitudes(deltas: np.ndarray) -> np.ndarray:
    """C_{b_0 ← b_k} (P, 3, 3) of every pose from the rotations C_{b_k ← b_k+1} (P − 1, 3, 3)."""
    out = [np.eye(3)]
    for d in deltas:
        out.append(out[-1] @ d)
    return np.array(out)


def earth_rate_bias(means: np.ndarray, n: np.ndarray, up: np.ndarray, attitudes: np.ndarray,
                    gyro_gain: np.ndarray, latitude_rad: float) -> EarthRate:
    """The gyro bias and the first pose's heading from the poses' mean rates with the Earth rate.

    ``m_k = (I + M_g) C_kᵀ Ω_n + b_g`` with C_k = R_z(ψ) C_ref R_k: C_ref the first pose's tilt
    (from its calibrated gravity direction) at a reference heading, R_k = C_{b_0 ← b_k} from the
    gyros; linear in (b_g, cos ψ, sin ψ), solved by weighted least squares (weights the poses'
    sample counts), covariance ``(AᵀWA)⁻¹ s²``.

    Parameters
    ----------
    means : (P, 3) each pose's mean sensed rate, rad/s.
    n : (P,) samples of each pose.
    up : (P, 3) calibrated unit specific-force direction of each pose, body axes.
    attitudes : (P, 3, 3) C_{b_0 ← b_k} (:func:`pose_attitudes`).
    gyro_gain : (3, 3) I + M_g.
    latitude_rad : float
        Geodetic latitude of the site, rad.

    Returns
    -------
    EarthRate
    """
    omega = earth_rate_ned(latitude_rad)
    d = -up[0]
    a = np.eye(3)[np.argmin(np.abs(d))]
    north = a - (a @ d) * d
    north /= np.linalg.norm(north)
    C_ref = np.stack([north, np.cross(d, north), d])                 # NED ← body at the reference heading
    Q = np.einsum("kji,lj->kil", attitudes, C_ref)                    # R_kᵀ C_refᵀ
    GQ = np.einsum("ij,kjl->kil", gyro_gain, Q)
    y = (means - GQ[:, :, 2] * omega[2]).ravel()
    A = np.zeros((3 * len(means), 5))
    A[:, 0:3] = np.tile(np.eye(3), (len(means), 1))
    A[:, 3] = (GQ[:, :, 0] * omega[0]).ravel()
    A[:, 4] = (-GQ[:, :, 1] * omega[0]).ravel()
    w = np.repeat(np.asarray(n, float), 3)
    N = A.T @ (w[:, None] * A)
    x = np.linalg.solve(N, A.T @ (w * y))
    r = y - A @ x
    s2 = float(w @ (r * r)) / max(1, len(y) - 5)
    cov = np.linalg.inv(N) * s2
    psi = float(np.arctan2(x[4], x[3]))
    body = np.einsum("kil,l->ki", Q, [np.cos(psi) * omega[0], -np.sin(psi) * omega[0], omega[2]])
    C0 = np.array([[np.cos(psi), -np.sin(psi), 0.0], [np.sin(psi), np.cos(psi), 0.0], [0.0, 0.0, 1.0]]) @ C_ref
    uv_sigma = np.sqrt(np.diag(cov)[3:5])
    consistent = abs(float(np.hypot(x[3], x[4])) - 1.0) <= EARTH_RATE_SIGMAS * float(uv_sigma.max())
    return EarthRate(x[0:3], cov[0:3, 0:3], x[3:5], uv_sigma, bool(uv_sigma.max() < EARTH_RATE_RESOLVED),
                     consistent, float(np.arctan2(C0[1, 0], C0[0, 0])), body)
