"""The inertial-frame coarse σ holds for any window the motion allows (issue 34): the sway's
residual in the window is in P(0)_ψψ, and a window too short for the motion is refused.

What the window does not average out of the base's motion (the IMU's displacement, integrated
twice more and projected) turns Wahba's solution; :func:`displacement_map` is that map to first
order. Checked here: the map against the alignment itself on tiny displacements (where the
neglected terms are below 1e-3 of the effect), the rocking's closed-form frequency average against
a brute-force one, and the coarse ψ/σ of the shipped sway and rocking over runs against χ² bands
for every window the motion allows (the shortest included), the others refused with the reason.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from insalign.analysis.coarse_windows import inertial_frame_errors
from insalign.core import earth
from insalign.core.rotations import rotvec_from_C
from insalign.core.units import DEG
from insalign.physics.base_motion import DISTURBANCE_COMPONENTS, DISTURBANCE_LOW, BaseMotionSpec
from insalign.physics.inertial_frame import (
    displacement_map,
    inertial_frame_alignment,
    lever_arm_directions,
    motion_covariance,
    sinusoid_response,
    sway_displacements,
)
from insalign.scenario.config import ConfigError, load_scenario
from insalign.scenario.motion_window import (
    base_motion_spec,
    check_coarse_window,
    coarse_window_samples,
    shortest_motion_window_s,
)

ROOT = Path(__file__).resolve().parents[1]
T = 0.01
LAT = 34.0 * DEG
G, W = earth.gravity_ned(LAT, 0.0), earth.earth_rate_ned(LAT)
EULER = np.array([2.0, -3.0, 60.0]) * DEG
PERIODS = 2 * np.pi / np.array([15.0, 12.0, 30.0]), 2 * np.pi / np.array([8.0, 9.0, 10.0])


def _spec(angles_rad, linear_m, lever_m, window_s, rocking_rps=0.0):
    return BaseMotionSpec(np.asarray(angles_rad, float), PERIODS[0], np.asarray(linear_m, float), PERIODS[1], False,
                          np.asarray(lever_m, float), rocking_rps, 0.5, window_s)


@pytest.mark.parametrize("part", ["centre", "lever arm"])
def test_displacement_map_is_the_alignments_first_order(part):
    """A sway with phase zero and perfect sensors: the alignment's ψ after 60 s equals
    ``Σ a · ψ_sin(u, ω)`` of the first-order map to 1e-3 of it. The amplitudes are tiny (1 mm of
    centre motion; 0.01° of the angles on a 2.3 m lever arm, 0.4 mm) so that what the map leaves
    out is below that: Wahba's second order (relative |ψ| ≈ 4e-5 rad), the lever arm's second order
    in the angle (a ≈ 2e-4 rad), rounding (1e-9 rad of heading at 60 s, 3e-5 of ψ)."""
    if part == "centre":
        spec = _spec([0.0, 0.0, 0.0], [1e-3, 1e-3, 5e-4], [0.0, 0.0, 0.0], 60.0)
    else:
        spec = _spec(np.array([1.0, 0.6, 0.4]) * 0.01 * DEG, [0.0, 0.0, 0.0], [1.0, 0.5, -2.0], 60.0)
    m = spec.draw([np.random.default_rng(1)], EULER, W, G)
    n = int(round(60.0 / T))
    r = m.sensed_rates(-n, n, T)
    C = inertial_frame_alignment(r[..., 0:3] * T, r[..., 3:6] * T, T, G, W)
    C_true = m.attitude(np.zeros(1))[:, 0]
    psi = -rotvec_from_C(C @ np.swapaxes(C_true, -1, -2))[0]
    tau, V = displacement_map(n, T, G, W)
    pred = sum(a * sinusoid_response(V, tau, u, w)[0] for u, a, w in sway_displacements(spec, EULER))
    assert np.linalg.norm(pred) > 1e-6                               # the effect is there to compare
    assert np.linalg.norm(psi - pred) < 1e-3 * np.linalg.norm(pred)


def test_rocking_average_over_frequencies_in_closed_form():
    """The rocking's covariance (frequencies uniform over [0.1, 1] × the bandwidth, ∫cos(Δω)/ω² by
    the sine integral, lag sums by FFT) equals the brute-force mean over 80 000 frequencies of
    ``(ψ_s ψ_sᵀ + ψ_c ψ_cᵀ)/ω²`` per axis: the midpoint rule's error is below (h²/24) max|f''|,
    h = 3.5e-5 rad/s and f varying on the scale 1/τ_max = 1/40 s: ≈ (hτ)²/24 = 1e-7 relative (1e-6 asked)."""
    window = 40.0
    rate = 0.05 * DEG
    spec = _spec([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.3, 0.0, -1.2], window, rocking_rps=rate)
    n = int(round(window / T))
    P = motion_covariance(spec, EULER, n, T, G, W)
    tau, V = displacement_map(n, T, G, W)
    w_hi = 2 * np.pi * 0.5
    edges = np.linspace(DISTURBANCE_LOW * w_hi, w_hi, 80_001)
    w = 0.5 * (edges[1:] + edges[:-1])
    lever = lever_arm_directions(EULER, spec.lever_arm_m)
    brute = np.zeros((3, 3))
    for i in range(3):
        psi = sinusoid_response(V, tau, lever[:, i], w)            # (M, 2, 3)
        brute += rate ** 2 * np.einsum("m,msi,msj->ij", 1.0 / w ** 2, psi, psi) / len(w)
    assert np.allclose(P, brute, rtol=1e-6, atol=1e-6 * np.max(np.abs(brute)))


#: (scenario, window s, refused?): the issue's windows and the shortest each motion allows
#: (82 s and 33 s, :func:`shortest_motion_window_s`, asserted below); "sway-inertial" is the
#: shipped sway with its centre as exact sinusoids (``linear_damping_ratio: 0``), "sway-damped" the
#: shipped sway as it is (a narrow-band random centre, ζ = 0.1: its slow wander needs 152 s)
CASES = [("sway-inertial", 30.0, True), ("sway-inertial", 60.0, True), ("sway-inertial", 82.0, False),
         ("sway-inertial", 120.0, False), ("sway-inertial", 300.0, False),
         ("sway-damped", 120.0, True), ("sway-damped", 152.0, False),
         ("rocking-inertial", 30.0, True), ("rocking-inertial", 33.0, False), ("rocking-inertial", 60.0, False),
         ("rocking-inertial", 120.0, False)]
RUNS = 20
#: Family-wise 1 % over every window × axis compared (two-sided per comparison)
N_COMPARED = 3 * sum(not refused for _, _, refused in CASES)
ALPHA = 0.01 / N_COMPARED


def _scenario(name):
    if name == "sway-damped":
        return load_scenario(ROOT / "configs" / "assignment" / "sway-inertial.yaml")
    keys = {"motion.sway.linear_damping_ratio": 0.0} if name == "sway-inertial" else {}
    return load_scenario(ROOT / "configs" / "assignment" / f"{name}.yaml", keys)


@pytest.mark.parametrize("name, window, refused", [c for c in CASES if c[2]])
def test_window_too_short_for_the_motion_is_refused(name, window, refused):
    """The refusal names the key, its value and the shortest window the motion allows."""
    s = _scenario(name).model_copy(update={"ins": _scenario(name).ins.model_copy(update={"coarse_window_s": window})})
    with pytest.raises(ConfigError) as err:
        check_coarse_window(s)
    least = shortest_motion_window_s(s)
    assert f"ins.coarse_window_s: {window:g} s is too short" in str(err.value)
    assert f"the shortest window this motion allows is {least:g} s" in str(err.value)
    assert least == {"sway-inertial": 82.0, "sway-damped": 152.0, "rocking-inertial": 33.0}[name]
    with pytest.raises(ConfigError):
        inertial_frame_errors(_scenario(name), window, 1)


def _excess_kurtosis(s, P_psi: np.ndarray) -> np.ndarray:
    """The excess kurtosis (3,) of ψ/σ per axis the model implies: the sensor errors and the noise
    are Gaussian (no fourth cumulant); each motion component c = A cos(φ + α), φ uniform, adds
    E c⁴ − 3 (E c²)² = (3/8) E A⁴ − (3/4) (E A²)² (a sway's fixed ω: −(3/8) A⁴, lighter tails than a
    Gaussian's; the rocking's ω drawn, A ∝ 1/ω: heavier), summed over the independent components."""
    bm = base_motion_spec(s)
    e0 = np.array([s.attitude.roll_deg, s.attitude.pitch_deg, s.attitude.yaw_deg]) * DEG
    lat = s.site.latitude_deg * DEG
    T = 1.0 / s.imu.rate_hz
    tau, V = displacement_map(coarse_window_samples(s), T, earth.gravity_ned(lat, s.site.height_m),
                              earth.earth_rate_ned(lat))
    k4 = np.zeros(3)
    for u, a, w in sway_displacements(bm, e0, angles_only=bm.linear_damping > 0):   # a random centre: Gaussian
        A2 = a ** 2 * np.sum(sinusoid_response(V, tau, u, w) ** 2, axis=0)
        k4 += 3 / 8 * A2 ** 2 - 3 / 4 * A2 ** 2
    if bm.disturbance_rate_rps > 0:
        K, w_hi = DISTURBANCE_COMPONENTS, 2 * np.pi * bm.disturbance_bandwidth_hz
        edges = np.linspace(DISTURBANCE_LOW * w_hi, w_hi, 20_001)
        w = 0.5 * (edges[1:] + edges[:-1])                       # ω uniform: the mean over a fine grid
        lever = lever_arm_directions(e0, bm.lever_arm_m)
        for i in range(3):
            amp2 = 2.0 / K * (bm.disturbance_rate_rps / w) ** 2    # angle amplitude² of one component
            A2 = amp2[:, None] * np.sum(sinusoid_response(V, tau, lever[:, i], w) ** 2, axis=1)
            k4 += K * (3 / 8 * np.mean(A2 ** 2, axis=0) - 3 / 4 * np.mean(A2, axis=0) ** 2)
    return k4 / np.diag(P_psi) ** 2


def test_coarse_psi_over_sigma_in_its_chi2_band():
    """Coarse phase only, 20 runs per case, truth (biases 0.1 mg, 0.01 °/h) and phases drawn per run:
    per window and axis Σ_runs (ψ/σ)² has mean N if σ holds, and variance N (κ − 1) for the kurtosis
    κ of ψ/σ the model implies (:func:`_excess_kurtosis`; 3 for a Gaussian). The band is that of a
    scaled χ², c χ²(N/c) with c = (κ − 1)/2 (moments matched), never narrower than the Gaussian's
    (c ≥ 1: a bounded sway's lighter tails); family-wise 1 % over the 21 comparisons. Before, ψ_D at
    60 s was 62 σ; at the shortest windows (82 s, 33 s) the motion is 93–99 % of σ_D²; the rocking's
    random frequencies make its ψ heavy-tailed there (κ ≈ 6)."""
    bad = []
    for name, window, refused in CASES:
        if refused:
            continue
        sc = _scenario(name)
        psi, P = inertial_frame_errors(sc, window, RUNS)
        s = sc.model_copy(update={"ins": sc.ins.model_copy(update={"coarse_window_s": window})})
        c = np.maximum(1.0, (2.0 + _excess_kurtosis(s, P)) / 2.0)
        stat = np.sum(psi ** 2 / np.diag(P), axis=0)
        for axis in range(3):
            lo, hi = c[axis] * chi2.ppf([ALPHA / 2, 1 - ALPHA / 2], RUNS / c[axis])
            if not lo <= stat[axis] <= hi:
                bad.append(f"{name} {window:g} s ψ_{'NED'[axis]}: χ² {stat[axis]:.1f} outside [{lo:.1f}, {hi:.1f}] "
                           f"(std/σ {math.sqrt(stat[axis] / RUNS):.2f}, c {c[axis]:.2f})")
    assert not bad, "; ".join(bad)
