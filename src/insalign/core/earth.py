"""WGS-84 Earth model: normal gravity and Earth rotation rate in the local NED frame.

Sources: NIMA TR8350.2 (WGS-84), Somigliana closed formula with the second-order height
correction (TR8350.2 eq. 4-3). Reference numbers are in ``physics-notes.md``.
"""

import numpy as np

A = 6378137.0                         #: semi-major axis, m
F = 1.0 / 298.257223563               #: flattening
E2 = 0.00669437999013                 #: first eccentricity squared
GAMMA_E = 9.7803253359                #: normal gravity at the equator, m/s^2
K_SOMIGLIANA = 0.00193185265241       #: Somigliana constant
M_RATIO = 0.00344978650684            #: omega^2 a^2 b / GM
OMEGA_IE = 7.292115e-5                #: Earth rotation rate, rad/s


def normal_gravity(latitude_rad: float, height_m: float) -> float:
    """Magnitude of WGS-84 normal gravity, m/s^2, at geodetic latitude and ellipsoidal height.

    Points along +D of the local NED frame (``g_NED = (0, 0, γ)``).
    """
    s2 = np.sin(latitude_rad) ** 2
    gamma0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    h = height_m
    return float(gamma0 * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * h
                           + 3.0 * h * h / (A * A)))


def gravity_ned(latitude_rad: float, height_m: float) -> np.ndarray:
    """Normal gravity vector in NED, m/s^2: ``(0, 0, +γ)``."""
    return np.array([0.0, 0.0, normal_gravity(latitude_rad, height_m)])


def earth_rate_ned(latitude_rad: float) -> np.ndarray:
    """Earth rotation rate Ω_ie resolved in the local NED frame, rad/s.

    ``Ω_NED = Ω_ie (cos λ, 0, −sin λ)``; in the southern hemisphere Ω_D > 0.
    """
    return OMEGA_IE * np.array([np.cos(latitude_rad), 0.0, -np.sin(latitude_rad)])
