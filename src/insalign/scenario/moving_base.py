"""The filter's model of a moving base's centre (``motion.centre_model: oscillator``): which level
axes carry an oscillator, their columns of H and their P(0) (:mod:`insalign.physics.centre_motion`
has the per-step terms, docs/base-motion.md §4)."""

from __future__ import annotations

import numpy as np

from insalign.core import units
from insalign.core.states import CENTRE_GROUPS, StateLayout, V
from insalign.scenario.config import Scenario


def centre_axes(s: Scenario) -> tuple[int, ...]:
    """The level axes (0 surge, 1 sway, 2 heave) whose centre velocity the filter carries as an
    oscillator (``motion.centre_model: oscillator`` and a sway moving that axis)."""
    sw = s.motion.sway
    if sw is None or s.motion.centre_model != "oscillator":
        return ()
    return tuple(k for k, a in enumerate(sw.linear_amplitude_m) if a > 0)


def centre_oscillators(layout: StateLayout, bm) -> dict:
    """:meth:`insalign.physics.error_model.Discretisation.build`'s keywords for the centre
    oscillators of ``layout`` on the base motion ``bm`` (:class:`BaseMotionSpec`): ω per level
    axis (rad/s), the damping ζ (``motion.sway.linear_damping_ratio``) and the stationary variance
    ½ (a ω)² (m²/s²); empty when the layout has none."""
    if not layout.centre_axes:
        return {}
    w = np.asarray(bm.linear_rate_rps, float)
    return {"centre_rate_rps": w, "centre_damping": float(bm.linear_damping),
            "centre_variance": 0.5 * (np.asarray(bm.linear_amplitude_m, float) * w) ** 2}


def level_axes(yaw_rad: float) -> np.ndarray:
    """Level axes (forward, right, down at the mean heading) → NED."""
    c, s_ = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])


def centre_columns(layout: StateLayout, yaw_rad: float) -> np.ndarray:
    """(3, n) the velocity rows' columns of the centre oscillators: ``z = ΔV + C_level v_c``, each
    axis's in-phase state on its level axis turned to NED (the quadrature state is not measured)."""
    H = np.zeros((3, layout.n))
    C = level_axes(yaw_rad)
    for k in layout.centre_axes:
        H[:, layout.slice(CENTRE_GROUPS[k]).start] = C[:, k]
    return H


def centre_prior(P: np.ndarray, s: Scenario, layout: StateLayout, bm) -> None:
    """P(0) of the centre oscillators in place: with the phase uniform, ``v_c`` and ``v_q`` are
    uncorrelated with variance ½(a ω)² each; the INS starts at rest, so ΔV(0) = −(C_level v_c + …)
    and ``Cov(ΔV, v_c) = −C_level[:, k] ½(a ω)²`` (P_VV holds the centre's variance already)."""
    C = level_axes(s.attitude.yaw_deg * units.DEG)
    var = 0.5 * (bm.linear_amplitude_m * bm.linear_rate_rps) ** 2
    for k in layout.centre_axes:
        i = layout.slice(CENTRE_GROUPS[k]).start
        P[..., i, i] = P[..., i + 1, i + 1] = var[k]
        P[..., V, i] = -C[:, k] * var[k]
        P[..., i, V] = -C[:, k] * var[k]
