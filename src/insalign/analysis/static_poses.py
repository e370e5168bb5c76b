"""Calibrating an IMU from a log of static poses joined by rotations, without a turntable: the
method of IMU-TK (Tedaldi, Pretto & Menegatti, ICRA 2014) with the model and the convention of
:mod:`insalign.physics.calibration`.

**Static detection** (:func:`detect_poses`). For each sample, the variance of each axis over a
centred window of :data:`WINDOW_S` (at least :data:`WINDOW_MIN` samples), averaged over the
three axes, for the accelerometers and for the gyros. The noise floor of each is the 10th
percentile of that statistic over the log (the log's own quietest windows: a pose log is mostly
at rest). For white noise the statistic of a window is σ² χ²(ν)/ν with ν = 3(W − 1), so a
threshold ``floor · q(1 − 1e-6)/q(0.1)`` (the χ²(ν) quantiles) passes a static sample with
probability 1 − 1e-6 whatever σ is: nothing for the user to tune. A sample is static when both
sensors are below their threshold (the gyros catch a turn about the vertical, which the
accelerometers do not see); a pose is a run of static samples at least ``min_pose_s`` long; a
rotation is what lies between two consecutive poses.

**Accelerometers** (:func:`fit_accel`): nonlinear least squares (``scipy.optimize.least_squares``)
of ``|f_i(θ)| − g`` over the poses' mean specific forces, f_i = the inverse model
(:func:`insalign.physics.calibration.apply`) of the mean, each residual divided by the σ of that
mean (the pose's own sample scatter / √N). θ = 3 scale factors, 3 misalignments, 3 biases
(+ 3 k₂ when asked). Covariance ``(JᵀJ)⁻¹ s²``, s² the residuals' χ² over their degrees of freedom.

**Gyros** (:func:`fit_gyro`): the bias is the mean rate of the static samples; its σ from the
scatter of the poses' means (which holds the Earth rate's varying projection too). With a site's
latitude, and when the log resolves the Earth rate's horizontal part, the bias comes instead from
:func:`insalign.analysis.pose_earth_rate.earth_rate_bias` (the poses chained by the gyros, one
heading fitted) and the Earth's turn is taken out of each rotation; a MEMS log that does not
resolve it is left as it is. Then Tedaldi's cost: for
each rotation the compensated gyro is integrated (the product of each sample's rotation-vector
quaternion, exact for a constant rate over the sample) and turns the calibrated gravity
direction of pose k into a prediction for pose k + 1; the residual is the prediction's two
components across the measured direction (rad), divided by their σ (the two poses' mean
directions and the gyro's white noise over the rotation). 9 parameters, covariance as above.

**What a sequence cannot separate** (:func:`null_directions`): every direction of the parameter
space (in units of each term's plausible size: 10 % scale, 0.1 rad, 1 g, 0.1 g/g²) whose σ
exceeds :data:`NOT_OBSERVABLE` of that size, or whose curvature is below 1e-12 of the largest,
is refused, named as its combination of terms.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import optimize, stats
from scipy.ndimage import uniform_filter1d

from insalign.analysis.pose_earth_rate import EarthRate, earth_rate_bias, pose_attitudes
from insalign.core import units
from insalign.core.errors import BadInputError
from insalign.core.rotations import C_from_quat, C_from_rotvec, quat_from_rotvec, quat_multiply
from insalign.io.logs import ImuLog
from insalign.physics.calibration import ACCEL_MISALIGNMENT, GYRO_MISALIGNMENT, Calibration, apply, from_yaml

#: the detection window, s, and its fewest samples
WINDOW_S = 0.25
WINDOW_MIN = 10
#: the quantile of the window statistic taken as the noise floor
FLOOR_QUANTILE = 0.10
#: a static window exceeds the threshold with this probability (white noise)
FALSE_ALARM = 1e-6
#: a direction whose σ exceeds this fraction of the terms' plausible size is not observable
NOT_OBSERVABLE = 0.1
#: the smallest threshold, relative to the log's mean square: the rounding of a noise-free log
ROUNDING = 1e-12
#: a time step further than this fraction from the median is a gap
STEP_TOLERANCE = 0.1

ACCEL_NAMES = ([f"accel scale factor {a}" for a in "xyz"] + [f"accel misalignment {n}" for n, _ in ACCEL_MISALIGNMENT]
               + [f"accel bias {a}" for a in "xyz"] + [f"accel k2 {a}" for a in "xyz"])
GYRO_NAMES = [f"gyro scale factor {a}" for a in "xyz"] + [f"gyro misalignment {n}" for n, _ in GYRO_MISALIGNMENT]
#: the plausible size of each accelerometer / gyro term (SI), the unit of :func:`null_directions`
ACCEL_SIZE = np.array([0.1] * 6 + [units.STANDARD_GRAVITY] * 3 + [0.1 / units.STANDARD_GRAVITY] * 3)
GYRO_SIZE = np.full(9, 0.1)


@dataclass
class Segmentation:
    """The static poses of a log: ``poses`` (P, 2) first and last+1 sample index; the window (samples)
    and the thresholds of the accelerometer and gyro statistics (m²/s⁴, rad²/s²)."""

    poses: np.ndarray
    window: int
    threshold: tuple[float, float]


@dataclass
class Fit:
    """One least-squares fit: estimate x, covariance P (SI, the names' order), s² and degrees of
    freedom, normalised residuals, Jacobian of the normalised residuals."""

    names: list[str]
    x: np.ndarray
    P: np.ndarray
    s2: float
    dof: int
    residuals: np.ndarray
    jac: np.ndarray

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.P))


@dataclass
class PoseCalibration:
    """What :func:`calibrate_log` found: the calibration, the segmentation, the fits, and the checks
    after compensation: |f| − g of each pose (m/s²) with its σ, and the angle between predicted
    and measured gravity direction after each rotation (rad); notes for the user; the Earth-rate
    fit when a latitude was given."""

    calibration: Calibration
    segmentation: Segmentation
    accel: Fit
    gyro: Fit
    gravity_error_mps2: np.ndarray
    gravity_sigma_mps2: np.ndarray
    rotation_error_rad: np.ndarray
    notes: list[str] = field(default_factory=list)
    earth_rate: EarthRate | None = None


# --------------------------------------------------------------------------------------------- reading

def log_rates(log: ImuLog) -> tuple[float, np.ndarray, np.ndarray]:
    """A log read by :func:`insalign.io.logs.read_log` as (sample period s, rate (n, 3) rad/s,
    specific force (n, 3) m/s²), after the checks a fit needs (finite values, time increasing,
    evenly spaced); :class:`~insalign.io.logs.DataError`-style one line otherwise."""
    where = str(log.path)
    every = np.concatenate([log.time_s[:, None], log.dtheta_rad, log.dv_mps], axis=1)
    bad = np.argwhere(~np.isfinite(every))
    if bad.size:
        j, c = bad[0]
        what = ("time", "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")[c]
        raise BadInputError(f"{where}: sample {j}: {what} is {every[j, c]}: every value must be a finite number")
    if log.n < 2 * WINDOW_MIN:
        raise BadInputError(f"{where}: {log.n} sample(s): too short for a calibration")
    step = np.diff(log.time_s)
    dt = float(np.median(step))
    off = np.flatnonzero((step <= 0) | (np.abs(step - dt) > STEP_TOLERANCE * dt))
    if dt <= 0 or off.size:
        j = int(off[0]) + 1 if off.size else 1
        raise BadInputError(f"{where}: time stamps: sample {j} at t = {log.time_s[j]:.9g} s follows "
                            f"t = {log.time_s[j - 1]:.9g} s, the median step is {dt:.6g} s (a gap, or not sorted)")
    pending = log.rates_pending
    rate = log.dtheta_rad if pending and log.gyro_kind == "gyro" else log.dtheta_rad / dt
    force = log.dv_mps if pending and log.accel_kind == "accel" else log.dv_mps / dt
    return dt, rate, force


# --------------------------------------------------------------------------------------------- detection

def _window_statistic(x: np.ndarray, w: int) -> np.ndarray:
    """Mean over the three axes of the variance over a centred window of ``w`` samples, (n,)."""
    x = x - x.mean(axis=0)
    m = uniform_filter1d(x, w, axis=0, mode="nearest")
    m2 = uniform_filter1d(x * x, w, axis=0, mode="nearest")
    return np.maximum(m2 - m * m, 0.0).mean(axis=1) * w / (w - 1)


def detect_poses(rate: np.ndarray, force: np.ndarray, dt: float, min_pose_s: float = 1.0) -> Segmentation:
    """The static poses of a log (module docstring).

    Parameters
    ----------
    rate : (n, 3) sensed angular rate, rad/s.
    force : (n, 3) sensed specific force, m/s².
    dt : float
        Sample period, s.
    min_pose_s : float
        Shortest pose kept, s.

    Returns
    -------
    Segmentation
    """
    w = max(WINDOW_MIN, int(round(WINDOW_S / dt)))
    nu = 3 * (w - 1)
    ratio = stats.chi2.ppf(1 - FALSE_ALARM, nu) / stats.chi2.ppf(FLOOR_QUANTILE, nu)
    static = np.ones(len(rate), bool)
    thresholds = []
    for x in (force, rate):
        v = _window_statistic(np.asarray(x, float), w)
        floor = float(np.quantile(v, FLOOR_QUANTILE))
        # a noise-free log: its rounding only (1e-12 of the mean square, far below any sensor's noise)
        thr = max(floor * ratio, 1e-30 + ROUNDING * float(np.mean(x * x)))
        thresholds.append(thr)
        static &= v <= thr
    edges = np.flatnonzero(np.diff(np.concatenate([[0], static.astype(np.int8), [0]])))
    runs = edges.reshape(-1, 2)
    # a real motion spreads over the whole window (≥ w samples above the threshold): a shorter
    # break is one window's noise beyond the false-alarm quantile, and the pose goes on
    merged = [list(runs[0])] if len(runs) else []
    for a, b in runs[1:]:
        if a - merged[-1][1] < w:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    runs = np.array(merged, dtype=np.int64).reshape(-1, 2)
    keep = (runs[:, 1] - runs[:, 0] >= 2) & ((runs[:, 1] - runs[:, 0]) * dt >= min_pose_s)
    return Segmentation(runs[keep], w, (thresholds[0], thresholds[1]))


def pose_statistics(x: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (P, 3) of each pose and the σ of that mean per axis (P,): the pose's sample scatter,
    averaged over the axes, / √N (at least 1e-12 of |mean|: a noise-free or stuck channel)."""
    means = np.array([x[a:b].mean(axis=0) for a, b in poses])
    sig = np.array([np.sqrt(x[a:b].var(axis=0, ddof=1).mean() / (b - a)) for a, b in poses])
    sig = np.maximum(sig, 1e-12 * np.linalg.norm(means, axis=1) + 1e-300)
    return means, sig


# --------------------------------------------------------------------------------------------- fits

def _accel_calibration(theta: np.ndarray) -> Calibration:
    k2 = theta[9:12] if len(theta) > 9 else np.zeros(3)
    return Calibration(accel_scale=theta[0:3], accel_misalignment=theta[3:6], accel_bias=theta[6:9], accel_k2=k2)


def _gyro_calibration(theta: np.ndarray, bias: np.ndarray) -> Calibration:
    return Calibration(gyro_scale=theta[0:3], gyro_misalignment=theta[3:9], gyro_bias=bias)


def _finish(names, res, where: str, what: str, size: np.ndarray) -> Fit:
    """Covariance (JᵀJ)⁻¹ s² of a least-squares result; refuse a sequence with a null direction."""
    J, r = res.jac, res.fun
    dof = len(r) - len(res.x)
    s2 = float(r @ r / dof)
    problems = null_directions(J, s2, names, size)
    if problems:
        raise BadInputError(f"{where}: {what}: not observable from these poses: " + "; ".join(problems[:3])
                            + (f" (and {len(problems) - 3} more)" if len(problems) > 3 else "")
                            + " (poses and rotations about every axis are needed: docs/calibrate.md)")
    P = np.linalg.inv(J.T @ J) * s2
    return Fit(list(names), res.x, P, s2, dof, r, J)


def null_directions(jac: np.ndarray, s2: float, names: list[str], size: np.ndarray) -> list[str]:
    """The parameter directions a fit cannot determine (module docstring), each named as its
    combination of terms, e.g. ``"+0.71 gyro scale factor y −0.71 gyro misalignment zy"``."""
    A = (jac * size).T @ (jac * size)
    lam, V = np.linalg.eigh(A)
    top = max(float(lam[-1]), 1e-300)
    out = []
    for k in range(len(lam)):
        sigma = np.sqrt(s2 / lam[k]) if lam[k] > 0 else np.inf
        if lam[k] <= 1e-12 * top or sigma > NOT_OBSERVABLE:
            v = V[:, k] / np.abs(V[:, k]).max()
            parts = [f"{v[i]:+.2f} {names[i]}" for i in np.argsort(-np.abs(v)) if abs(v[i]) >= 0.2]
            how = f" (σ {sigma:.2g} of its size)" if np.isfinite(sigma) else " (no information)"
            out.append(" ".join(parts) + how)
    return out


def fit_accel(means: np.ndarray, sigma: np.ndarray, gravity_mps2: float, *, k2: bool = False,
              where: str = "log") -> Fit:
    """The accelerometer fit of the module docstring.

    Parameters
    ----------
    means : (P, 3) each pose's mean sensed specific force, body axes, m/s².
    sigma : (P,) σ of each mean per axis, m/s².
    gravity_mps2 : float
        |g| at the site, m/s².
    k2 : bool
        Fit k₂ too (12 parameters).
    where : str
        The log's name, for the messages.

    Returns
    -------
    Fit
        x = [scale (3), misalignment yx zx zy (3), bias m/s² (3) (, k₂ 1/(m/s²) (3))].
    """
    p = 12 if k2 else 9
    names = ACCEL_NAMES[:p]
    if len(means) <= p:
        raise BadInputError(f"{where}: {len(means)} static pose(s) found: the accelerometer fit has {p} unknowns and "
                            f"needs at least {p + 1} poses of different orientation (20–40 recommended)")

    def residual(theta):
        _, f = apply(_accel_calibration(theta), np.zeros_like(means), means)
        return (np.linalg.norm(f, axis=1) - gravity_mps2) / sigma

    res = optimize.least_squares(residual, np.zeros(p), method="lm", x_scale=ACCEL_SIZE[:p])
    return _finish(names, res, where, "the accelerometer fit", ACCEL_SIZE[:p])


def rotation_increments(rate: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sensed rates of each rotation (between consecutive poses), padded with zeros to a
    power of two: (R, L, 3) rad/s, and the number of samples of each (R,)."""
    spans = [(poses[k][1], poses[k + 1][0]) for k in range(len(poses) - 1)]
    n = np.array([b - a for a, b in spans])
    L = 1 << int(np.ceil(np.log2(max(2, n.max(initial=1)))))
    out = np.zeros((len(spans), L, 3))
    mask = np.zeros((len(spans), L), bool)
    for k, (a, b) in enumerate(spans):
        out[k, : b - a] = rate[a:b]
        mask[k, : b - a] = True
    return out, mask


def integrate(rate: np.ndarray, mask: np.ndarray, dt: float) -> np.ndarray:
    """C_{b_start ← b_end} (R, 3, 3) of each padded rotation: the product q₁ ⊗ q₂ ⊗ … of the
    samples' rotation-vector quaternions (ω dt, exact for a constant rate over a sample), as a
    pairwise tree (associative, so in order)."""
    q = quat_from_rotvec(np.where(mask[..., None], rate * dt, 0.0))
    while q.shape[1] > 1:
        q = quat_multiply(q[:, 0::2], q[:, 1::2])
    return C_from_quat(q[:, 0])


def _across(u: np.ndarray) -> np.ndarray:
    """Two unit vectors (R, 2, 3) across each unit vector u (R, 3)."""
    a = np.eye(3)[np.argmin(np.abs(u), axis=1)]
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return np.stack([e1, np.cross(u, e1)], axis=1)


def rotations(calibration: Calibration, spans: tuple[np.ndarray, np.ndarray], dt: float,
              earth: np.ndarray | None = None) -> np.ndarray:
    """C_{b_k ← b_k+1} (R, 3, 3) of each rotation, relative to the local level, from the compensated
    gyros. With ``earth`` (R, 3), the Earth rate in body axes at each rotation's start pose (rad/s),
    the Earth's turn over the rotation's T is taken out exactly: the gyros integrate C_{i←b}, and
    C_{b_k ← b_k+1} = exp(−[ω_e ×] T) ΔC_ib (the local level turns with the Earth)."""
    rate, mask = spans
    w, _ = apply(calibration, rate, np.zeros_like(rate))
    C = integrate(w, mask, dt)
    if earth is not None:
        C = C_from_rotvec(-earth * (mask.sum(axis=1) * dt)[:, None]) @ C
    return C


def gravity_prediction(calibration: Calibration, spans: tuple[np.ndarray, np.ndarray], dt: float,
                       up: np.ndarray, earth: np.ndarray | None = None) -> np.ndarray:
    """The calibrated gravity direction of each pose k > 0 predicted from pose k − 1's ``up`` (P, 3)
    by the compensated gyros' rotation between them (:func:`rotations`), (P − 1, 3) (body axes, unit)."""
    return np.einsum("kji,kj->ki", rotations(calibration, spans, dt, earth), up[:-1])


def fit_gyro(rate: np.ndarray, dt: float, poses: np.ndarray, up: np.ndarray, sigma_up: np.ndarray, *,
             up_jacobian: np.ndarray | None = None, accel_P: np.ndarray | None = None,
             bias: tuple[np.ndarray, np.ndarray] | None = None, earth: np.ndarray | None = None,
             where: str = "log") -> tuple[Fit, np.ndarray, np.ndarray]:
    """The gyro fit of the module docstring.

    Parameters
    ----------
    rate : (n, 3) sensed angular rate, body axes, rad/s.
    dt : float
        Sample period, s.
    poses : (P, 2) the poses (:class:`Segmentation`).
    up : (P, 3) calibrated unit specific-force direction of each pose, body axes.
    sigma_up : (P,) σ of each direction across itself, per component, rad.
    up_jacobian : (P, 3, p), optional
        d up / d θ_a, the directions' derivatives in the accelerometer terms; with ``accel_P``
        ((p, p), their covariance) the accelerometer fit's error, common to every rotation, is
        propagated into the gyro terms' covariance (first order).
    bias : (bias (3,) rad/s, covariance (3, 3)), optional
        The gyro bias to use (:func:`earth_rate_bias`); default: the mean rate of the static samples.
    earth : (R, 3), optional
        The Earth rate in body axes at each rotation's start pose, rad/s (:func:`rotations`).
    where : str
        The log's name, for the messages.

    Returns
    -------
    (Fit of [scale (3), misalignment xy xz yx yz zx zy (6)], bias (3,) rad/s, bias covariance (3, 3))
    """
    if len(poses) < 2:
        raise BadInputError(f"{where}: 1 static pose found: the gyro fit needs rotations between poses")
    if bias is None:
        means, _ = pose_statistics(rate, poses)
        n = (poses[:, 1] - poses[:, 0]).astype(float)
        b = (n[:, None] * means).sum(axis=0) / n.sum()
        scatter = (n[:, None] * (means - b) ** 2).sum(axis=0) / max(1, len(n) - 1)
        bias = b, np.diag(scatter / n.sum())
    bias, bias_cov = bias
    spans = rotation_increments(rate, poses)
    white = float(np.mean([rate[a:b].var(axis=0, ddof=1).mean() for a, b in poses]))
    noise = np.sqrt(sigma_up[:-1] ** 2 + sigma_up[1:] ** 2 + white * dt * dt * spans[1].sum(axis=1))
    across = _across(up[1:])
    if 2 * len(across) <= 9:
        raise BadInputError(f"{where}: {len(across)} rotation(s): the gyro fit has 9 unknowns and needs at least 5 "
                            "rotations about different axes (20–40 recommended)")

    def residual(theta):
        pred = gravity_prediction(_gyro_calibration(theta, bias), spans, dt, up, earth)
        return (np.einsum("kij,kj->ki", across, pred - up[1:]) / noise[:, None]).ravel()

    res = optimize.least_squares(residual, np.zeros(9), method="lm", x_scale=GYRO_SIZE)
    fit = _finish(GYRO_NAMES, res, where, "the gyro fit", GYRO_SIZE)
    if up_jacobian is not None and accel_P is not None:
        C = rotations(_gyro_calibration(fit.x, bias), spans, dt, earth)
        d_pred = np.einsum("kji,kjp->kip", C, up_jacobian[:-1]) - up_jacobian[1:]       # (R, 3, p)
        dr = (np.einsum("kij,kjp->kip", across, d_pred) / noise[:, None, None]).reshape(-1, up_jacobian.shape[2])
        G = -np.linalg.solve(fit.jac.T @ fit.jac, fit.jac.T @ dr)
        fit.P = fit.P + G @ accel_P @ G.T
    return fit, bias, bias_cov


def up_directions(theta: np.ndarray, means: np.ndarray) -> np.ndarray:
    """The calibrated unit specific-force direction (P, 3) of each pose's mean (P, 3) m/s² under the
    accelerometer terms θ (:func:`fit_accel`'s order)."""
    _, f = apply(_accel_calibration(theta), np.zeros_like(means), means)
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def up_jacobian(theta: np.ndarray, means: np.ndarray) -> np.ndarray:
    """d :func:`up_directions` / dθ (P, 3, p), central differences."""
    out = np.empty(means.shape + (len(theta),))
    for j in range(len(theta)):
        h = 1e-6 * ACCEL_SIZE[j]
        e = np.zeros(len(theta))
        e[j] = h
        out[..., j] = (up_directions(theta + e, means) - up_directions(theta - e, means)) / (2 * h)
    return out


# --------------------------------------------------------------------------------------------- together

def calibrate_log(rate: np.ndarray, force: np.ndarray, dt: float, *, gravity_mps2: float = units.STANDARD_GRAVITY,
                  min_pose_s: float = 1.0, k2: bool = False, latitude_rad: float | None = None,
                  where: str = "log") -> PoseCalibration:
    """Detect the poses, fit the accelerometers, then the gyros; check the result.

    Parameters
    ----------
    rate : (n, 3) sensed angular rate, body axes, rad/s.
    force : (n, 3) sensed specific force, body axes, m/s².
    dt : float
        Sample period, s.
    gravity_mps2 : float
        |g| at the site, m/s² (standard gravity when the site is not known: a common scale
        factor of the three accelerometers then holds the difference, ≤ 0.3 %).
    min_pose_s : float
        Shortest static pose kept, s.
    k2 : bool
        Fit the accelerometers' k₂ too.
    latitude_rad : float, optional
        The site's latitude, rad: the Earth rate is then taken out of the gyro bias (and of the
        rotations) when the log resolves its horizontal part (:func:`earth_rate_bias`).
    where : str
        The log's name, for the messages.

    Returns
    -------
    PoseCalibration
    """
    seg = detect_poses(rate, force, dt, min_pose_s)
    if len(seg.poses) < 2:
        raise BadInputError(f"{where}: {len(seg.poses)} static pose(s) of at least {min_pose_s:g} s found: a "
                            "calibration needs 20–40 poses of different orientation joined by rotations")
    f_mean, f_sig = pose_statistics(force, seg.poses)
    acc = fit_accel(f_mean, f_sig, gravity_mps2, k2=k2, where=where)
    cal = _accel_calibration(acc.x)
    _, f_cal = apply(cal, np.zeros_like(f_mean), f_mean)
    g_norm = np.linalg.norm(f_cal, axis=1)
    up = f_cal / g_norm[:, None]
    dup = up_jacobian(acc.x, f_mean)
    gyr, bias, bias_cov = fit_gyro(rate, dt, seg.poses, up, f_sig / gravity_mps2, where=where,
                                   up_jacobian=dup, accel_P=acc.P)
    spans = rotation_increments(rate, seg.poses)
    earth, notes, er = None, [], None
    if latitude_rad is not None:
        means, _ = pose_statistics(rate, seg.poses)
        cal_g = _gyro_calibration(gyr.x, bias)
        er = earth_rate_bias(means, seg.poses[:, 1] - seg.poses[:, 0], up,
                             pose_attitudes(rotations(cal_g, spans, dt)), np.eye(3) + cal_g.M_g, latitude_rad)
        seen = (f"|(u, v)| = {np.hypot(*er.uv):.3f}, σ {er.uv_sigma.max():.2g}; the site's is 1")
        if er.resolved and er.consistent:
            earth = er.body[:-1]
            gyr, bias, bias_cov = fit_gyro(rate, dt, seg.poses, up, f_sig / gravity_mps2, where=where,
                                           up_jacobian=dup, accel_P=acc.P, bias=(er.bias, er.cov), earth=earth)
            notes.append(f"Earth rate taken out of the gyro bias (its horizontal part seen: {seen}; first pose's "
                         f"heading {np.degrees(er.heading_rad) % 360:.4g}°)")
        elif er.resolved:
            notes.append(f"Earth rate not taken out: the poses' mean rates do not fit it ({seen}: a bias that "
                         "changes between poses, or another latitude); the gyro bias holds its mean projection")
        else:
            notes.append(f"Earth rate not taken out: this log does not resolve its horizontal part ({seen}); the "
                         "gyro bias holds its mean projection")
    cal.gyro_scale, cal.gyro_misalignment, cal.gyro_bias = gyr.x[0:3], gyr.x[3:9], bias
    p = len(acc.x)
    s_a = acc.sigma
    cal.sigma = {"accel_scale": s_a[0:3], "accel_misalignment": s_a[3:6], "accel_bias": s_a[6:9],
                 "accel_k2": s_a[9:12] if p > 9 else np.zeros(3), "gyro_scale": gyr.sigma[0:3],
                 "gyro_misalignment": gyr.sigma[3:9], "gyro_bias": np.sqrt(np.diag(bias_cov))}
    cal.covariance = {"accel": acc.P, "gyro": gyr.P, "gyro_bias": bias_cov}
    pred = gravity_prediction(cal, spans, dt, up, earth)
    angle = np.arctan2(np.linalg.norm(np.cross(pred, up[1:]), axis=1), np.einsum("ki,ki->k", pred, up[1:]))
    return PoseCalibration(cal, seg, acc, gyr, g_norm - gravity_mps2, f_sig, angle, notes, er)


def correlations(fit: Fit, limit: int = 3, at_least: float = 0.5) -> list[tuple[str, str, float]]:
    """The largest correlations of a fit's terms (|ρ| ≥ ``at_least``), at most ``limit``, largest first."""
    s = fit.sigma
    R = fit.P / np.outer(s, s)
    i, j = np.triu_indices(len(s), 1)
    order = np.argsort(-np.abs(R[i, j]))
    return [(fit.names[i[k]], fit.names[j[k]], float(R[i[k], j[k]])) for k in order[:limit]
            if abs(R[i[k], j[k]]) >= at_least]


# --------------------------------------------------------------------------------------------- applying

def read_calibration(path) -> Calibration:
    """Read and validate a calibration file (:func:`insalign.physics.calibration.from_yaml`); a file
    that cannot be read is one line ``<path>: <why>``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise BadInputError(f"{path}: cannot read the calibration file ({getattr(err, 'strerror', None) or err})"
                            ) from None
    return from_yaml(text, str(path))


def compensate_log(log: ImuLog, calibration: Calibration) -> None:
    """Compensate a log read by :func:`insalign.io.logs.read_log` in place with ``calibration``
    (:func:`insalign.physics.calibration.apply`), keeping its form (increments or rates, SI): an
    increment is the rate over the log's median sample interval times that interval. No data
    checks here: a log's defects are left to the command's own checks (a NaN stays a NaN)."""
    dt = float(np.median(np.diff(log.time_s))) if log.n > 1 else 1.0
    rate_g = log.rates_pending and log.gyro_kind == "gyro"
    rate_a = log.rates_pending and log.accel_kind == "accel"
    w, f = apply(calibration, log.dtheta_rad if rate_g else log.dtheta_rad / dt,
                 log.dv_mps if rate_a else log.dv_mps / dt)
    log.dtheta_rad = w if rate_g else w * dt
    log.dv_mps = f if rate_a else f * dt
