"""The two stages of ``align calibrate --filter`` together (``docs/calibrate.md``): the
least-squares calibration from the static poses (:func:`insalign.analysis.static_poses.calibrate_log`)
takes out the large errors, the log is compensated with it, and the EKF through the rotations
(:func:`insalign.engine.calibrate_log.filter_stage`) estimates what is left; the final terms are
the composition of the two, with the filter's covariance carried through it.

Composition (SI, body = the accelerometer triad's frame, ``K = I + M``): the least-squares model
``x̃ = K_L x_c + b_L + k₂_L x_c²`` of the compensated output ``x_c``, and the filter's
``x_c = K_F x + b_F + k₂_F x²`` of the truth, give ``K = K_L K_F`` (lower-triangular for the
accelerometers: a product of lower-triangular matrices), ``b = b_L + K_L b_F`` and
``k₂ = k₂_L + diag(K_L) k₂_F`` (dropped: the off-diagonal K_L mixing of k₂_F, ≤ 0.03 × 30 µg/g²
for degrees of misalignment, and k₂_L's product with M_F, ≤ 1e-3 k₂_L). The least-squares part is
taken as exact: the filter's σ is the σ of the result (the two stages see the same data; the
filter's prior is the scenario's, not the least-squares σ).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.analysis.static_poses import calibrate_log, compensate_log, detect_poses
from insalign.core.errors import BadInputError
from insalign.core.states import (
    ACCEL_BIAS,
    ACCEL_K2,
    ACCEL_MISALIGNMENT,
    ACCEL_SCALE,
    GYRO_DRIFT,
    GYRO_MISALIGNMENT,
    GYRO_SCALE,
)
from insalign.physics.calibration import ACCEL_MISALIGNMENT as ACCEL_PAIRS
from insalign.physics.calibration import GYRO_MISALIGNMENT as GYRO_PAIRS
from insalign.physics.calibration import Calibration, accel_matrix, gyro_matrix, to_yaml

#: the file's terms in one vector: (Calibration attribute, length), in order (24 in all)
VECTOR = (("accel_scale", 3), ("accel_misalignment", 3), ("accel_bias", 3), ("accel_k2", 3),
          ("gyro_scale", 3), ("gyro_misalignment", 6), ("gyro_bias", 3))
#: the filter's state group of each term
GROUP_OF = {"accel_scale": ACCEL_SCALE, "accel_misalignment": ACCEL_MISALIGNMENT, "accel_bias": ACCEL_BIAS,
            "accel_k2": ACCEL_K2, "gyro_scale": GYRO_SCALE, "gyro_misalignment": GYRO_MISALIGNMENT,
            "gyro_bias": GYRO_DRIFT}


def _offsets() -> dict:
    out, k = {}, 0
    for attr, n in VECTOR:
        out[attr] = slice(k, k + n)
        k += n
    return out


SLICES = _offsets()
N_TERMS = sum(n for _, n in VECTOR)


def to_vector(c: Calibration) -> np.ndarray:
    """(24,) the terms of ``c`` in :data:`VECTOR` order, SI."""
    return np.concatenate([np.asarray(getattr(c, a), float) for a, _ in VECTOR])


def from_vector(v: np.ndarray) -> Calibration:
    """A :class:`Calibration` with the terms of the (24,) vector ``v`` (SI)."""
    return Calibration(**{a: np.array(v[SLICES[a]], float) for a, _ in VECTOR})


def filter_vector(layout, estimate: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The filter's calibration estimate (its ``calibration_states`` order) and covariance in the
    :data:`VECTOR` order (24,), (24, 24); a term without states (k₂ not asked) is 0 with σ 0."""
    x, P = np.zeros(N_TERMS), np.zeros((N_TERMS, N_TERMS))
    idx = np.full(N_TERMS, -1)
    for attr, _n in VECTOR:
        start = layout.calibration_start(GROUP_OF[attr])
        if start >= 0:
            idx[SLICES[attr]] = start + np.arange(SLICES[attr].stop - SLICES[attr].start)
    have = idx >= 0
    x[have] = estimate[idx[have]]
    P[np.ix_(have, have)] = covariance[np.ix_(idx[have], idx[have])]
    return x, P


def compose(lsq: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """The final terms (24,) of the least-squares terms ``lsq`` and the filter's ``residual`` (module
    docstring), SI."""
    L, F = from_vector(lsq), from_vector(residual)
    KaL, KgL = np.eye(3) + L.M_a, np.eye(3) + L.M_g
    Ka = KaL @ (np.eye(3) + accel_matrix(F.accel_scale, F.accel_misalignment))
    Kg = KgL @ (np.eye(3) + gyro_matrix(F.gyro_scale, F.gyro_misalignment))
    out = Calibration(accel_scale=np.diag(Ka) - 1.0, accel_misalignment=np.array([Ka[1, 0], Ka[2, 0], Ka[2, 1]]),
                      accel_bias=L.accel_bias + KaL @ F.accel_bias, accel_k2=L.accel_k2 + np.diag(KaL) * F.accel_k2,
                      gyro_scale=np.diag(Kg) - 1.0,
                      gyro_misalignment=np.array([Kg[0, 1], Kg[0, 2], Kg[1, 0], Kg[1, 2], Kg[2, 0], Kg[2, 1]]),
                      gyro_bias=L.gyro_bias + KgL @ F.gyro_bias)
    return to_vector(out)


def compose_jacobian(lsq: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """d :func:`compose` / d residual (24, 24), central differences (the map is bilinear: exact to
    rounding)."""
    J = np.empty((N_TERMS, N_TERMS))
    for j in range(N_TERMS):
        h = 1e-6
        e = np.zeros(N_TERMS)
        e[j] = h
        J[:, j] = (compose(lsq, residual + e) - compose(lsq, residual - e)) / (2 * h)
    return J


@dataclass
class Combined:
    """The final calibration (σ and covariance from the filter), the least-squares part and the
    filter's residual estimate (SI, :data:`VECTOR` order)."""

    calibration: Calibration
    lsq: np.ndarray
    residual: np.ndarray
    residual_covariance: np.ndarray
    covariance: np.ndarray
    #: (24, 24) the filter's P(0) of the terms (σ₀: what a term with σ/σ₀ > 0.5 is not calibrated against)
    prior_covariance: np.ndarray | None = None


def combine(lsq: Calibration, layout, estimate: np.ndarray, covariance: np.ndarray) -> Combined:
    """The least-squares calibration ``lsq`` and the filter stage's final ``estimate`` and
    ``covariance`` (``layout``'s calibration order) → :class:`Combined`; the calibration's
    ``sigma`` is the filter's carried through :func:`compose`, its ``covariance["filter"]`` the
    (24, 24) of :data:`VECTOR`, and the provenance the least-squares one."""
    x_l = to_vector(lsq)
    x_f, P_f = filter_vector(layout, estimate, covariance)
    final = compose(x_l, x_f)
    J = compose_jacobian(x_l, x_f)
    P = J @ P_f @ J.T
    cal = from_vector(final)
    s = np.sqrt(np.clip(np.diag(P), 0.0, None))
    cal.sigma = {a: s[SLICES[a]].copy() for a, _ in VECTOR}
    cal.covariance = {"filter": P}
    cal.provenance = dict(lsq.provenance)
    return Combined(cal, x_l, x_f, P_f, P)


def term_names() -> list[str]:
    """The (24,) names ``"accel scale factor x"`` … ``"gyro bias z"`` of :data:`VECTOR`."""
    axes = {"accel_misalignment": [n for n, _ in ACCEL_PAIRS], "gyro_misalignment": [n for n, _ in GYRO_PAIRS]}
    return [f"{a.replace('_', ' ').replace('scale', 'scale factor')} {x}" for a, n in VECTOR
            for x in axes.get(a, "xyz")]


def correlations(P: np.ndarray, at_least: float = 0.3, limit: int = 4) -> list[tuple[str, str, float]]:
    """The largest correlations |ρ| ≥ ``at_least`` of the final terms (at most ``limit``)."""
    s = np.sqrt(np.diag(P))
    ok = s > 0
    names = np.array(term_names())[ok]
    R = P[np.ix_(ok, ok)] / np.outer(s[ok], s[ok])
    i, j = np.triu_indices(len(names), 1)
    order = np.argsort(-np.abs(R[i, j]))
    return [(str(names[i[k]]), str(names[j[k]]), float(R[i[k], j[k]])) for k in order[:limit]
            if abs(R[i[k], j[k]]) >= at_least]


@dataclass
class LeastSquares:
    """The least-squares stage as the filter stage takes it: the fit (None when skipped), the
    segmentation, the calibration the log is compensated with (zeros when skipped), whether its
    gyro bias had the Earth rate taken out, and a note when it was skipped."""

    fit: object
    segmentation: object
    calibration: Calibration
    earth_removed: bool
    note: str | None = None


def least_squares_stage(rate, force, dt: float, *, gravity_mps2: float, min_pose_s: float,
                        latitude_rad: float | None, where: str) -> LeastSquares:
    """:func:`insalign.analysis.static_poses.calibrate_log` (no k₂: the filter estimates it) ahead of the
    filter stage. When the poses do not separate its terms — a turntable sequence of axis-aligned
    positions only: |f| = g sees an accelerometer misalignment only to second order — the stage is
    skipped with a note and the filter starts from the scenario's priors (the log is then expected to
    be within them); too few poses (fewer than its 9 unknowns + 1) is refused as without the filter."""
    try:
        res = calibrate_log(rate, force, dt, gravity_mps2=gravity_mps2, min_pose_s=min_pose_s, k2=False,
                            latitude_rad=latitude_rad, where=where)
    except BadInputError as err:
        msg = str(err)
        if "not observable" not in msg:          # too few poses: refused as without the filter
            raise
        seg = detect_poses(rate, force, dt, min_pose_s)
        cal = Calibration(sigma={a: np.zeros(n) for a, n in VECTOR})
        why = msg.split(": ", 1)[1] if msg.startswith(where) else msg
        return LeastSquares(None, seg, cal, False, f"least-squares stage skipped ({why[:160]}…); the filter "
                                                   "starts from the scenario's priors")
    er = res.earth_rate
    return LeastSquares(res, res.segmentation, res.calibration,
                        bool(er is not None and er.resolved and er.consistent))


def run_filter_stage(ls: LeastSquares, log, scenario, *, k2: bool, engine: str | None = None):
    """The filter stage after the least-squares one (:func:`least_squares_stage` of ``log``): the log
    compensated in place with the least-squares terms,
    :func:`insalign.engine.calibrate_log.filter_stage`, and :func:`combine`. Returns
    (:class:`Combined`, the stage).

    The least-squares gyro bias is kept only when it had the Earth rate taken out (its note): else
    it holds the Earth rate's mean projection over the poses (≤ 15 °/h), and the filter, which
    knows the Earth rate, estimates the whole bias from its prior instead."""
    from insalign.engine.calibrate_log import filter_stage  # start-up: the engine (numba) for this stage only

    lsq = ls.calibration
    if not ls.earth_removed:
        lsq.gyro_bias = np.zeros(3)
        lsq.sigma["gyro_bias"] = np.zeros(3)
    compensate_log(log, lsq)
    stage = filter_stage(log, scenario, k2=k2, first_pose=tuple(int(i) for i in ls.segmentation.poses[0]),
                         engine=engine)
    comb = combine(lsq, stage.plan.layout, stage.estimate, stage.covariance)
    comb.calibration.provenance["stages"] = ("least squares (static poses) + EKF through the rotations"
                                             if ls.fit is not None else "EKF through the rotations (least squares "
                                             "skipped: the poses do not separate its terms)")
    comb.prior_covariance = filter_vector(stage.plan.layout, np.zeros(len(stage.estimate)),
                                     stage.plan.P0[np.ix_(*[list(stage.plan.layout.calibration_states)] * 2)])[1]
    return comb, stage


def results_header(comb: Combined) -> dict:
    """What the results file of the filter stage adds to its header: both calibrations (the
    calibration file's YAML) and the final terms' covariance (24, 24) SI in :data:`VECTOR` order
    with their names."""
    lsq = from_vector(comb.lsq)
    lsq.provenance = dict(comb.calibration.provenance, stages="least squares (static poses)")
    return {"calibration_lsq_yaml": to_yaml(lsq),
            "calibration_final_yaml": to_yaml(comb.calibration),
            "calibration_final_covariance": comb.covariance,
            "calibration_terms": np.array(term_names(), dtype="S")}

