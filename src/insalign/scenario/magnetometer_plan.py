"""The magnetometer's part of the plan: the field at the site (the WMM or a given one), the noise
σ per axis, and — with ``magnetometer.model_errors: realistic`` — its constant errors and the prior
of their filter states (SI: nT, rad; NED and body axes). Built once by :func:`make_plan`."""

from __future__ import annotations

import dataclasses

import numpy as np

from insalign.core import units
from insalign.core.rotations import C_ned_from_body_euler
from insalign.core.states import DECLINATION, HARD_IRON, StateLayout
from insalign.physics.geomag import declination_sigma_deg, geomagnetic_field
from insalign.physics.measurements import MagnetometerErrors, hard_iron_moments
from insalign.scenario.config import Scenario


def mag_errors_in(e: MagnetometerErrors, layout: StateLayout) -> MagnetometerErrors:
    """The errors with the filter's state of δD and of the hard iron (−1: not in the layout)."""
    first = {g: layout.slice(g).start if layout.has(g) else -1 for g in (DECLINATION, HARD_IRON)}
    return dataclasses.replace(e, declination_state=first[DECLINATION], hard_iron_state=first[HARD_IRON])


def magnetometer_prior(s: Scenario, layout: StateLayout) -> tuple[dict, np.ndarray, np.ndarray]:
    """Prior of the magnetometer's error states: ``{state: variance}`` of δD (σ_D²), and the
    hard iron's mean (3,) and covariance (3, 3) at the scenario's attitude, nT
    (:func:`insalign.physics.measurements.hard_iron_moments`); (``{}``, None, None) without them."""
    if not (layout.has(DECLINATION) or layout.has(HARD_IRON)):
        return {}, None, None
    kw = magnetometer_plan(s)
    e, m = kw["mag_errors"], kw["mag_field_ned_nT"]
    var = {layout.slice(DECLINATION).start: e.declination_sigma_rad ** 2} if layout.has(DECLINATION) else {}
    if not layout.has(HARD_IRON):
        return var, None, None
    C_bn = C_ned_from_body_euler(s.attitude.roll_deg * units.DEG, s.attitude.pitch_deg * units.DEG,
                                 s.attitude.yaw_deg * units.DEG).T
    return (var, *hard_iron_moments(e, m, C_bn))


def magnetometer_plan(s: Scenario) -> dict:
    """True field (model or override), noise σ per axis (``noise_nT`` or H · σ_heading), nT; ``realistic``:
    the constant errors (σ_D from the WMM error model unless given, :func:`geomag.declination_sigma_deg`)."""
    m = s.magnetometer
    if m.field_ned_nT is not None:
        ned = np.asarray(m.field_ned_nT, float)
        info = {"model": "user", "epoch": float("nan")}
    else:
        f = geomagnetic_field(s.site.latitude_deg, s.site.longitude_deg, s.site.height_m,
                              s.site.date, model=m.model)
        ned = np.asarray(f.ned_nT, float)
        info = {"model": f.model, "epoch": float(f.epoch)}
    horizontal = float(np.hypot(ned[0], ned[1]))
    errors = None
    if m.realistic:
        sd = m.declination_sigma_deg
        if sd in (None, "wmm"):
            sd = declination_sigma_deg(horizontal, info["model"])
            info["declination_sigma"] = f"{info['model']} error model at H = {horizontal:.0f} nT"
        errors = MagnetometerErrors(
            declination_sigma_rad=float(sd) * units.DEG, hard_iron_nT=np.asarray(m.hard_iron_nT, float),
            hard_iron_sigma_nT=m.hard_iron_sigma_nT,
            soft_iron=np.zeros((3, 3)) if m.soft_iron_ppm is None else np.asarray(m.soft_iron_ppm, float) * 1e-6,
            soft_iron_sigma=m.soft_iron_sigma_ppm * 1e-6)
    return {
        "magnetometer": True,
        "mag_field_ned_nT": ned,
        "mag_sigma_nT": m.noise_nT if m.noise_nT is not None else horizontal * m.heading_sigma_deg * units.DEG,
        "mag_info": info,
        "mag_errors": errors,
    }
