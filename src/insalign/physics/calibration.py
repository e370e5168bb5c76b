"""The deterministic sensor error model of a calibrated IMU, its inverse, and the calibration file.

Model (SI, body axes)::

    ω̃ = (I + M_g) ω + b_g
    f̃ = (I + M_a) f + b_a + k₂ ⊙ f²          (f² element by element; k₂ optional)

ω the true angular rate (rad/s), f the true specific force (m/s²), ω̃, f̃ what the triads
output (white noise aside). **Convention**: the body frame is the accelerometer triad's own — x
along the x accelerometer's sensitive axis, y in the plane of the x and y accelerometers, z
completing a right-handed frame. So M_a is lower-triangular: its diagonal the three scale-factor
errors, below it the misalignments ``yx`` (M_a[1, 0]: the y accelerometer's sensitivity to f_x),
``zx`` (M_a[2, 0]) and ``zy`` (M_a[2, 1]) — 6 terms. The gyro triad is referred to that frame, so
M_g is full: 3 scale factors and 6 misalignments ``xy, xz, yx, yz, zx, zy`` (M_g[i, j]: gyro i's
sensitivity to the rate about axis j). An off-diagonal coefficient is dimensionless; it is given
in arcsec as the small angle it is (the coefficient in rad).

:func:`apply` inverts the model: exact for the linear part, k₂ by a fixed-point iteration (a
contraction while |2 k₂ f| ≪ 1, i.e. any real accelerometer). The calibration file
(:func:`to_yaml`, :func:`from_yaml`) has units in every key name and a ``_sigma`` twin of each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from insalign.core import units
from insalign.core.errors import BadInputError

FORMAT = "insalign-calibration"
FORMAT_VERSION = 1
#: the accelerometer misalignments, in file order, and their place in M_a
ACCEL_MISALIGNMENT = (("yx", (1, 0)), ("zx", (2, 0)), ("zy", (2, 1)))
#: the gyro misalignments, in file order, and their place in M_g
GYRO_MISALIGNMENT = (("xy", (0, 1)), ("xz", (0, 2)), ("yx", (1, 0)), ("yz", (1, 2)), ("zx", (2, 0)),
                     ("zy", (2, 1)))
#: µg/g² → SI k₂ (1/(m/s²)): k₂ f² in m/s² with f in m/s²
UG_PER_G2 = 1e-6 / units.STANDARD_GRAVITY
#: fixed-point iterations of :func:`apply` for k₂ (each gains a factor |2 k₂ f| ≲ 1e-2)
K2_ITERATIONS = 6
#: the file's terms: key → (Calibration attribute, SI per file unit, length)
TERMS = {
    "accel_scale_factor_ppm": ("accel_scale", 1e-6, 3),
    "accel_misalignment_arcsec": ("accel_misalignment", units.ARCSEC, 3),
    "accel_bias_mg": ("accel_bias", units.MILLI_G, 3),
    "accel_k2_ug_per_g2": ("accel_k2", UG_PER_G2, 3),
    "gyro_scale_factor_ppm": ("gyro_scale", 1e-6, 3),
    "gyro_misalignment_arcsec": ("gyro_misalignment", units.ARCSEC, 6),
    "gyro_bias_dph": ("gyro_bias", units.DEG_PER_HOUR, 3),
}
CONVENTION = ("f_sensed = (I + M_a) f + b_a + k2 * f^2, w_sensed = (I + M_g) w + b_g; body frame = the "
              "accelerometer triad's (x along accel x, y in the accel x-y plane): M_a lower-triangular "
              "[yx, zx, zy], M_g full; M[i][j] = sensitivity of sensor i to axis j (arcsec = the coefficient in rad)")


@dataclass
class Calibration:
    """The calibration terms, SI and body axes (module docstring).

    Attributes
    ----------
    accel_scale : (3,) scale-factor errors, diagonal of M_a (1).
    accel_misalignment : (3,) M_a[1, 0], M_a[2, 0], M_a[2, 1] (``yx, zx, zy``) (1, i.e. rad).
    accel_bias : (3,) b_a, m/s².
    accel_k2 : (3,) k₂, 1/(m/s²) (k₂ f² in m/s²).
    gyro_scale : (3,) diagonal of M_g (1).
    gyro_misalignment : (6,) ``xy, xz, yx, yz, zx, zy`` of M_g (1, i.e. rad).
    gyro_bias : (3,) b_g, rad/s.
    sigma : dict
        attribute name → (n,) 1-σ of the same term, SI.
    covariance : dict
        ``"accel"`` ((9, 9) or (12, 12): :attr:`accel_vector` order), ``"gyro"`` ((9, 9):
        :attr:`gyro_vector`), ``"gyro_bias"`` ((3, 3)); empty for a calibration read from a file.
    provenance : dict
        log, log_sha256, site, date, insalign_version, n_poses (what the file records).
    """

    accel_scale: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_misalignment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_k2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_scale: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_misalignment: np.ndarray = field(default_factory=lambda: np.zeros(6))
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sigma: dict = field(default_factory=dict)
    covariance: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    @property
    def M_a(self) -> np.ndarray:
        """(3, 3) lower-triangular M_a (1)."""
        return accel_matrix(self.accel_scale, self.accel_misalignment)

    @property
    def M_g(self) -> np.ndarray:
        """(3, 3) full M_g (1)."""
        return gyro_matrix(self.gyro_scale, self.gyro_misalignment)

    @property
    def accel_vector(self) -> np.ndarray:
        """(12,) [scale (3), misalignment yx zx zy (3), bias m/s² (3), k₂ (3)]: the fit's order."""
        return np.concatenate([self.accel_scale, self.accel_misalignment, self.accel_bias, self.accel_k2])

    @property
    def gyro_vector(self) -> np.ndarray:
        """(9,) [scale (3), misalignment xy xz yx yz zx zy (6)]: the fit's order."""
        return np.concatenate([self.gyro_scale, self.gyro_misalignment])


def accel_matrix(scale: np.ndarray, misalignment: np.ndarray) -> np.ndarray:
    """M_a (3, 3) from the scale-factor errors (3,) and the misalignments ``yx, zx, zy`` (3,) (1)."""
    M = np.diag(np.asarray(scale, float))
    for value, (_name, ij) in zip(misalignment, ACCEL_MISALIGNMENT, strict=True):
        M[ij] = value
    return M


def gyro_matrix(scale: np.ndarray, misalignment: np.ndarray) -> np.ndarray:
    """M_g (3, 3) from the scale-factor errors (3,) and the misalignments ``xy … zy`` (6,) (1)."""
    M = np.diag(np.asarray(scale, float))
    for value, (_name, ij) in zip(misalignment, GYRO_MISALIGNMENT, strict=True):
        M[ij] = value
    return M


def sense(calibration: Calibration, rate: np.ndarray, specific_force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The forward model: what the triads output for the true values (no noise).

    Parameters
    ----------
    calibration : Calibration
    rate : (..., 3) true angular rate, body axes, rad/s.
    specific_force : (..., 3) true specific force, body axes, m/s².

    Returns
    -------
    (sensed rate (..., 3) rad/s, sensed specific force (..., 3) m/s²)
    """
    c = calibration
    w = np.asarray(rate, float) @ (np.eye(3) + c.M_g).T + c.gyro_bias
    f = np.asarray(specific_force, float)
    return w, f @ (np.eye(3) + c.M_a).T + c.accel_bias + c.accel_k2 * f * f


def apply(calibration: Calibration, rate: np.ndarray, specific_force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compensate sensed values: the inverse of :func:`sense`.

    Parameters
    ----------
    calibration : Calibration
    rate : (..., 3) sensed angular rate, body (gyro) axes, rad/s.
    specific_force : (..., 3) sensed specific force, body (accelerometer) axes, m/s².

    Returns
    -------
    (rate (..., 3) rad/s, specific force (..., 3) m/s²), in the body frame of the convention.
    ``ω = (I + M_g)⁻¹ (ω̃ − b_g)`` exactly; ``f = (I + M_a)⁻¹ (f̃ − b_a − k₂ ⊙ f²)`` by
    :data:`K2_ITERATIONS` fixed-point steps from the linear inverse (exact when k₂ = 0).
    """
    c = calibration
    Ag = np.linalg.inv(np.eye(3) + c.M_g)
    Aa = np.linalg.inv(np.eye(3) + c.M_a)
    w = (np.asarray(rate, float) - c.gyro_bias) @ Ag.T
    y = np.asarray(specific_force, float) - c.accel_bias
    f = y @ Aa.T
    if np.any(c.accel_k2 != 0):
        for _ in range(K2_ITERATIONS):
            f = (y - c.accel_k2 * f * f) @ Aa.T
    return w, f


# --------------------------------------------------------------------------------------------- file

def residual(truth: Calibration, estimate: Calibration) -> Calibration:
    """The errors a log of the sensor ``truth`` keeps after :func:`apply` with ``estimate``:
    ``K̂⁻¹ (K x + b − b̂) = (I + M_r) x + b_r`` with K = I + M, so ``I + M_r = K̂⁻¹ K`` and
    ``b_r = K̂⁻¹ (b − b̂)`` exactly (K̂⁻¹ K stays lower-triangular for the accelerometers); k₂ to
    first order, ``k₂ − k̂₂`` (its products with the other errors are below 10⁻⁴ of it). No σ."""
    Ka, Kg = np.eye(3) + estimate.M_a, np.eye(3) + estimate.M_g
    Ma = np.linalg.solve(Ka, np.eye(3) + truth.M_a) - np.eye(3)
    Mg = np.linalg.solve(Kg, np.eye(3) + truth.M_g) - np.eye(3)
    return Calibration(accel_scale=np.diag(Ma).copy(),
                       accel_misalignment=np.array([Ma[ij] for _, ij in ACCEL_MISALIGNMENT]),
                       accel_bias=np.linalg.solve(Ka, truth.accel_bias - estimate.accel_bias),
                       accel_k2=truth.accel_k2 - estimate.accel_k2, gyro_scale=np.diag(Mg).copy(),
                       gyro_misalignment=np.array([Mg[ij] for _, ij in GYRO_MISALIGNMENT]),
                       gyro_bias=np.linalg.solve(Kg, truth.gyro_bias - estimate.gyro_bias))


def compose(first: Calibration, second: Calibration) -> Calibration:
    """The calibration that :func:`apply` of ``first`` then of ``second`` amounts to: with
    K = I + M, ``K₂⁻¹ (K₁⁻¹ (x̃ − b₁) − b₂) = (K₁ K₂)⁻¹ (x̃ − b₁ − K₁ b₂)``, so K = K₁ K₂ and
    b = b₁ + K₁ b₂ exactly (K₁ K₂ stays lower-triangular for the accelerometers); k₂ to first order,
    k₂₁ + k₂₂. σ, covariance and provenance are ``second``'s: the error of ``first`` is what the
    second calibration estimated, and what is left is the second's error."""
    Ka, Kg = np.eye(3) + first.M_a, np.eye(3) + first.M_g
    Ma = Ka @ (np.eye(3) + second.M_a) - np.eye(3)
    Mg = Kg @ (np.eye(3) + second.M_g) - np.eye(3)
    return Calibration(accel_scale=np.diag(Ma).copy(),
                       accel_misalignment=np.array([Ma[ij] for _, ij in ACCEL_MISALIGNMENT]),
                       accel_bias=first.accel_bias + Ka @ second.accel_bias,
                       accel_k2=first.accel_k2 + second.accel_k2, gyro_scale=np.diag(Mg).copy(),
                       gyro_misalignment=np.array([Mg[ij] for _, ij in GYRO_MISALIGNMENT]),
                       gyro_bias=first.gyro_bias + Kg @ second.gyro_bias,
                       sigma=dict(second.sigma), covariance=dict(second.covariance),
                       provenance=dict(second.provenance))


def _file_values(c: Calibration, attr: str, scale: float, sigma: bool) -> np.ndarray:
    v = c.sigma.get(attr) if sigma else getattr(c, attr)
    if v is None:
        v = np.zeros_like(getattr(c, attr))
    return np.asarray(v, float) / scale


def to_yaml(calibration: Calibration) -> str:
    """The calibration file's text (YAML): every term in engineers' units, the unit in its key,
    each with its ``_sigma`` twin; the gyro misalignments as a mapping ``xy … zy``; provenance."""
    import yaml

    c = calibration
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "convention": CONVENTION}
    for key, (attr, scale, _n) in TERMS.items():
        for twin in (False, True):
            vals = [float(f"{v:.8g}") for v in _file_values(c, attr, scale, twin)]
            name = key + ("_sigma" if twin else "")
            doc[name] = dict(zip([n for n, _ in GYRO_MISALIGNMENT], vals, strict=True)) \
                if attr == "gyro_misalignment" else vals
    doc["provenance"] = {k: (v if not isinstance(v, (np.floating, np.integer)) else v.item())
                         for k, v in c.provenance.items()}
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, default_flow_style=None, width=110)


def from_yaml(text: str, where: str = "calibration file") -> Calibration:
    """Read and validate a calibration file's text (:func:`to_yaml`).

    Parameters
    ----------
    text : str
        The YAML text.
    where : str
        Its name, for the messages.

    Returns
    -------
    Calibration
        SI; ``covariance`` empty, ``sigma`` from the ``_sigma`` keys.

    Raises
    ------
    BadInputError
        One line ``<where>: <key>: <why>``: not YAML, another format, a missing term, a wrong
        length or name, a value that is not a finite number, a negative σ.
    """
    import yaml

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise BadInputError(f"{where}: not YAML ({' '.join(str(err).split())[:120]})") from None
    if not isinstance(doc, dict):
        raise BadInputError(f"{where}: expected a mapping of calibration terms (an align calibrate output)")
    fmt = doc.get("format")
    if fmt != FORMAT:
        raise BadInputError(f"{where}: format: {fmt!r}, expected {FORMAT!r} (a file written by align calibrate)")
    c = Calibration(provenance=dict(doc.get("provenance") or {}))
    for key, (attr, scale, n) in TERMS.items():
        for twin in (False, True):
            name = key + ("_sigma" if twin else "")
            values = _term(doc, name, n, attr == "gyro_misalignment", where)
            if twin and np.any(values < 0):
                raise BadInputError(f"{where}: {name}: a σ below 0")
            if twin:
                c.sigma[attr] = values * scale
            else:
                setattr(c, attr, values * scale)
    return c


def _term(doc: dict, name: str, n: int, named: bool, where: str) -> np.ndarray:
    """One term of the file: a list of ``n`` finite numbers (or the mapping ``xy … zy``)."""
    if name not in doc:
        raise BadInputError(f"{where}: {name}: missing (every term and its _sigma twin are required)")
    raw = doc[name]
    if named:
        names = [k for k, _ in GYRO_MISALIGNMENT]
        if not isinstance(raw, dict) or sorted(map(str, raw)) != sorted(names):
            raise BadInputError(f"{where}: {name}: expected a mapping with the keys {', '.join(names)}")
        raw = [raw[k] for k in names]
    if not isinstance(raw, list) or len(raw) != n:
        got = f"{len(raw)} values" if isinstance(raw, list) else type(raw).__name__
        raise BadInputError(f"{where}: {name}: {got}, expected a list of {n} numbers (x, y, z)"
                            if n == 3 else f"{where}: {name}: {got}, expected {n} numbers")
    out = []
    for v in raw:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise BadInputError(f"{where}: {name}: {v!r} is not a finite number")
        out.append(float(v))
    return np.array(out)
