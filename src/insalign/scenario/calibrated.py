"""``align run --calibration cal.yaml``: the scenario of an IMU whose log is compensated with a
calibration file before alignment (docs/calibrate.md, "A calibration file in a simulation").

A simulation has no log to compensate; what compensation does to it is known: the sensor then
keeps the errors the file leaves, :func:`insalign.physics.calibration.residual` of the scenario's
fixed terms (its truth) and the file's estimate. Each run draws its residual about that with the
file's σ — the calibration's own uncertainty — in place of the scenario's spread of the terms
(the spread is what the calibration took out). The filter's P(0) of every term it reads from the
imu keys (``biases: from_imu``, the scale-factor, misalignment and k₂ σ when not given in
``filter.p0``) follows; a σ given in ``filter.p0`` is kept as written. Noise, bias instability
and random walks are the scenario's (no calibration removes them).
"""

from __future__ import annotations

import numpy as np

from insalign.core import units
from insalign.physics.calibration import UG_PER_G2, Calibration, residual
from insalign.scenario.config import ConfigError, Scenario, scenario_from_dict

#: imu key (fixed part) → (its σ key, Calibration attribute, SI per key unit)
KEYS = {
    "accel_scale_factor_ppm": ("accel_scale_factor_sigma_ppm", "accel_scale", 1e-6),
    "accel_misalignment_arcsec": ("accel_misalignment_sigma_arcsec", "accel_misalignment", units.ARCSEC),
    "accel_bias_mg": ("accel_bias_sigma_mg", "accel_bias", units.MILLI_G),
    "accel_k2_ug_per_g2": ("accel_k2_sigma_ug_per_g2", "accel_k2", UG_PER_G2),
    "gyro_scale_factor_ppm": ("gyro_scale_factor_sigma_ppm", "gyro_scale", 1e-6),
    "gyro_misalignment_arcsec": ("gyro_misalignment_sigma_arcsec", "gyro_misalignment", units.ARCSEC),
    "gyro_drift_dph": ("gyro_drift_sigma_dph", "gyro_bias", units.DEG_PER_HOUR),
}


def scenario_truth(scenario: Scenario) -> Calibration:
    """The scenario's fixed sensor terms as a :class:`Calibration` (SI; the drawn spread left out)."""
    im = scenario.imu
    return Calibration(**{attr: np.asarray(getattr(im, key), float) * si for key, (_, attr, si) in KEYS.items()})


def calibrated_scenario(scenario: Scenario, calibration: Calibration, where: str) -> Scenario:
    """The scenario whose IMU keeps what ``calibration`` leaves (module docstring).

    Parameters
    ----------
    scenario : Scenario
    calibration : Calibration
        Read from a calibration file (its ``sigma`` holds every term, SI).
    where : str
        The file's name, for a refusal: ``<where>: <why>``.

    Returns
    -------
    Scenario
        A copy with the imu's fixed terms the residual, their σ the file's.

    Raises
    ------
    ConfigError
        When the result breaks a scenario rule (e.g. misalignments left on a turntable profile
        without their filter states), one line naming the file.
    """
    res = residual(scenario_truth(scenario), calibration)
    imu = scenario.imu.model_dump(mode="json")
    for key, (sigma_key, attr, si) in KEYS.items():
        imu[key] = [float(v) for v in getattr(res, attr) / si]
        sig = calibration.sigma.get(attr)
        imu[sigma_key] = None if sig is None or not np.any(sig) else [float(v) for v in np.asarray(sig) / si]
    imu.pop("preset", None)                  # the values are all given: a preset would only fill them again
    data = scenario.model_dump(mode="json", by_alias=True)
    data["imu"] = imu
    try:
        return scenario_from_dict(data, source="the scenario compensated with it")
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None
