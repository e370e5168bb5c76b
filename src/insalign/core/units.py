"""Unit conversions used at the edges (config files, plots, tables). SI inside.

Multiply a value in the named unit by the constant to get SI; divide to go back.
"""

import math

DEG = math.pi / 180.0                 #: degree -> rad
ARCMIN = DEG / 60.0                   #: arc minute -> rad
ARCSEC = DEG / 3600.0                 #: arc second -> rad
HOUR = 3600.0                         #: hour -> s
DEG_PER_HOUR = DEG / HOUR             #: deg/h -> rad/s
STANDARD_GRAVITY = 9.80665            #: g0, m/s^2 (defines the mg used for sensor specs)
MILLI_G = 1e-3 * STANDARD_GRAVITY     #: mg -> m/s^2
MICRO_G = 1e-6 * STANDARD_GRAVITY     #: µg -> m/s^2
NANOTESLA = 1e-9                      #: nT -> T (magnetic field is kept in nT everywhere)

# How each state group is shown to engineers (unit label, SI → display factor) belongs to the
# group: ``display_unit`` / ``display_factor`` of the groups of ``insalign.core.states.LAYOUT``.
# Misalignment is chosen per magnitude by :func:`misalignment_unit`.


def misalignment_unit(max_abs_rad: float) -> tuple[str, float]:
    """deg above 1°, arcmin above 1′, else arcsec: (label, SI → display factor)."""
    if max_abs_rad >= DEG:
        return "deg", 1.0 / DEG
    if max_abs_rad >= ARCMIN:
        return "arcmin", 1.0 / ARCMIN
    return "arcsec", 1.0 / ARCSEC
