"""True geomagnetic field vector in local-level NED, in nanotesla, from the World Magnetic Model.

The model is evaluated with ``pygeomag`` (a pure-Python port of NOAA's legacy WMM C code), which
ships the WMM coefficient sets with the package, so no network access is needed at run time.

Conventions
-----------
* Position: geodetic (WGS-84) latitude and longitude in degrees, height above the WGS-84
  ellipsoid in metres. ``pygeomag`` takes the height in km and treats it as height above the
  ellipsoid (its geodetic-to-spherical conversion uses the WGS-84 ``a``, ``b``; it applies no
  geoid model), so the only conversion here is m -> km.
* Frame: local-level NED. ``ned_nT = (X, Y, Z)`` in WMM notation: X north, Y east, Z down,
  each in nT. In the southern hemisphere Z is usually negative (field points up).
* Time: decimal year (see :func:`decimal_year`). A model is valid on the half-open interval
  ``[epoch, epoch + 5)``; NOAA states WMM2025 is valid 2025.0 to 2030.0 and expires after
  2029-12-31. Dates outside that window raise :class:`GeomagError`; nothing is extrapolated.

See ``docs/geomagnetic-model.md``.
"""

from __future__ import annotations

import calendar
import datetime
import math
import threading
from dataclasses import dataclass
from functools import cache

import numpy as np
from pygeomag import GeoMag
from pygeomag.wmm.wmm_2010 import WMM_2010
from pygeomag.wmm.wmm_2015 import WMM_2015
from pygeomag.wmm.wmm_2015v2 import WMM_2015v2
from pygeomag.wmm.wmm_2020 import WMM_2020
from pygeomag.wmm.wmm_2025 import WMM_2025

from insalign.core.errors import BadInputError

__all__ = [
    "GeomagError",
    "GeomagneticField",
    "MODEL_LIFESPAN_YEARS",
    "SUPPORTED_MODELS",
    "decimal_year",
    "declination_sigma_deg",
    "geomagnetic_field",
]

#: Length of the validity window of every WMM release, years.
MODEL_LIFESPAN_YEARS = 5.0
#: Height range over which the WMM is specified (WMM technical report): -1 km to 850 km, in m.
MIN_HEIGHT_M = -1_000.0
MAX_HEIGHT_M = 850_000.0

# Coefficient sets shipped by pygeomag, keyed by our model name.
_COEFFICIENTS = {
    "wmm2025": WMM_2025,
    "wmm2020": WMM_2020,
    "wmm2015v2": WMM_2015v2,
    "wmm2015": WMM_2015,
    "wmm2010": WMM_2010,
}
# Releases that the generic name "wmm" may resolve to, newest first. WMM2015 is left out because
# WMM2015v2 (2018 out-of-cycle release) supersedes it over the same window.
_WMM_SEQUENCE = ("wmm2025", "wmm2020", "wmm2015v2", "wmm2010")

#: The WMM error model of the declination, per release: ``σ_D = sqrt(offset² + (coef / H)²)`` deg with
#: H the horizontal intensity in nT (``offset`` deg, ``coef`` nT·deg) — the "uncertainty estimates"
#: of each release's technical report (WMM2025: Chulliat et al. 2025, NOAA NCEI / BGS, Table of
#: uncertainties; WMM2020: doi:10.25923/ytk1-yx35; WMM2015: doi:10.7289/V5TB14V7), as NOAA's own
#: geomagnetism library evaluates them (``MAG_WMMErrorCalc``: ``WMM_UNCERTAINTY_D_OFFSET``,
#: ``WMM_UNCERTAINTY_D_COEF``). The reports publish no such formula for WMM2010.
DECLINATION_ERROR_MODEL = {
    "WMM2025": (0.26, 5417.0),
    "WMM2020": (0.26, 5625.0),
    "WMM2015v2": (0.24, 5432.0),
    "WMM2015": (0.24, 5432.0),
}

#: Model names accepted by :func:`geomagnetic_field`.
SUPPORTED_MODELS = ("wmm", *_COEFFICIENTS)


class GeomagError(BadInputError):
    """Invalid request to the geomagnetic model (date outside validity, unknown model, bad input).

    The message is always a single line.
    """


@dataclass(frozen=True, eq=False)
class GeomagneticField:
    """Geomagnetic main-field vector at one site and date.

    Attributes
    ----------
    model : str
        Model release that was evaluated, e.g. ``"WMM2025"``.
    epoch : float
        Model epoch, decimal year, e.g. ``2025.0``. The model is valid on ``[epoch, epoch + 5)``.
    decimal_year : float
        Date at which the model was evaluated, decimal year.
    ned_nT : numpy.ndarray
        Shape ``(3,)``, read-only: ``[north, east, down]`` components in the local-level NED
        frame, nT.
    """

    model: str
    epoch: float
    decimal_year: float
    ned_nT: np.ndarray

    def __post_init__(self) -> None:
        vec = np.array(self.ned_nT, dtype=float).reshape(-1)
        if vec.shape != (3,):
            raise ValueError(f"ned_nT must have 3 components, got shape {vec.shape}")
        vec.flags.writeable = False
        object.__setattr__(self, "ned_nT", vec)

    @property
    def horizontal_nT(self) -> float:
        """Horizontal intensity ``H = sqrt(N^2 + E^2)``, nT."""
        return float(math.hypot(self.ned_nT[0], self.ned_nT[1]))

    @property
    def total_nT(self) -> float:
        """Total intensity ``F = |B|``, nT."""
        return float(np.linalg.norm(self.ned_nT))

    @property
    def declination_deg(self) -> float:
        """Declination ``D = atan2(E, N)``, degrees, positive east of true north."""
        return math.degrees(math.atan2(self.ned_nT[1], self.ned_nT[0]))

    @property
    def inclination_deg(self) -> float:
        """Inclination (dip) ``I = atan2(D, H)``, degrees, positive when the field points down."""
        return math.degrees(math.atan2(self.ned_nT[2], self.horizontal_nT))


def decimal_year(d: datetime.date) -> float:
    """Convert a calendar date to a decimal year.

    Parameters
    ----------
    d : datetime.date or datetime.datetime
        A ``date`` means 00:00 UTC of that day. A naive ``datetime`` is taken as UTC; an aware
        one is converted to UTC first. The time of day is included for ``datetime``.

    Returns
    -------
    float
        ``year + elapsed / length_of_year``, where both are measured in days (366 in leap
        years), so 1 January 00:00 maps to ``year + 0.0``.
        E.g. 2024-07-02 -> 2024.5 (leap year), 2027-07-02T12:00 -> 2027.5.
    """
    if isinstance(d, datetime.datetime):
        if d.tzinfo is not None:
            d = d.astimezone(datetime.timezone.utc).replace(tzinfo=None)
        start = datetime.datetime(d.year, 1, 1)
        elapsed_days = (d - start).total_seconds() / 86_400.0
    elif isinstance(d, datetime.date):
        elapsed_days = float((d - datetime.date(d.year, 1, 1)).days)
    else:
        raise TypeError(f"expected datetime.date or datetime.datetime, got {type(d).__name__}")
    # not date(year + 1, 1, 1) - date(year, 1, 1): for 9999 that date does not exist
    year_days = 366 if calendar.isleap(d.year) else 365
    return d.year + elapsed_days / year_days


@cache
def _engine(name: str) -> tuple[GeoMag, threading.Lock, str, float]:
    """pygeomag evaluator for one shipped release, with a lock (``GeoMag.calculate`` mutates
    instance state), our display name, and the model epoch."""
    geo = GeoMag(coefficients_data=_COEFFICIENTS[name])
    epoch, _ = geo.life_span
    display = geo.model.replace("-", "")  # "WMM-2025" -> "WMM2025"
    return geo, threading.Lock(), display, float(epoch)


def _covers(name: str, t: float) -> bool:
    _, _, _, epoch = _engine(name)
    return epoch <= t < epoch + MODEL_LIFESPAN_YEARS


def _select(model: str, t: float, when: datetime.date) -> str:
    """Resolve a model name to a shipped release whose validity window contains ``t``."""
    key = model.lower() if isinstance(model, str) else model
    if key not in SUPPORTED_MODELS:
        raise GeomagError(
            f"unknown geomagnetic model {model!r}; supported: {', '.join(SUPPORTED_MODELS)}"
        )
    candidates = _WMM_SEQUENCE if key == "wmm" else (key,)
    for name in candidates:
        if _covers(name, t):
            return name
    if key == "wmm":
        newest = _engine(_WMM_SEQUENCE[0])
        oldest = _engine(_WMM_SEQUENCE[-1])
        raise GeomagError(
            f"date {when.isoformat()} (decimal year {t:.4f}) is outside every shipped World "
            f"Magnetic Model: newest {newest[2]} is valid {newest[3]:.1f} to "
            f"{newest[3] + MODEL_LIFESPAN_YEARS:.1f} (exclusive); shipped releases cover "
            f"{oldest[3]:.1f} to {newest[3] + MODEL_LIFESPAN_YEARS:.1f}"
        )
    _, _, display, epoch = _engine(key)
    raise GeomagError(
        f"date {when.isoformat()} (decimal year {t:.4f}) is outside the validity of {display}: "
        f"valid {epoch:.1f} to {epoch + MODEL_LIFESPAN_YEARS:.1f} (exclusive)"
    )


def geomagnetic_field(
    latitude_deg: float,
    longitude_deg: float,
    height_m: float,
    date: datetime.date,
    model: str = "wmm",
) -> GeomagneticField:
    """Main geomagnetic field vector in the local NED frame, nT, from the World Magnetic Model.

    Parameters
    ----------
    latitude_deg : float
        Geodetic (WGS-84) latitude, degrees, in ``[-90, 90]``, north positive.
    longitude_deg : float
        Longitude, degrees, east positive; any finite value (wrapped to ``[-180, 180)``).
    height_m : float
        Height above the WGS-84 ellipsoid, m, in ``[-1000, 850000]`` (the WMM's specified
        range). Not height above mean sea level; the difference (geoid undulation, ≲ 106 m)
        changes the field by ≲ 1 nT (gradient ≈ 3F/r ≈ 0.01 nT/m).
    date : datetime.date or datetime.datetime
        Evaluation date (UTC); converted with :func:`decimal_year`.
    model : str, optional
        ``"wmm"`` (default): the newest shipped WMM release whose validity window contains the
        date. Or an explicit release: ``"wmm2025"``, ``"wmm2020"``, ``"wmm2015v2"``,
        ``"wmm2015"``, ``"wmm2010"``.

    Returns
    -------
    GeomagneticField
        ``ned_nT = [north, east, down]`` in nT, with the model name, epoch and decimal year.

    Raises
    ------
    GeomagError
        If the date is outside the selected model's validity window ``[epoch, epoch + 5)``
        (never extrapolated), the model name is unknown, or the position is out of range.
    """
    lat = float(latitude_deg)
    lon = float(longitude_deg)
    h_m = float(height_m)
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise GeomagError(f"latitude_deg must be within [-90, 90], got {latitude_deg!r}")
    if not math.isfinite(lon):
        raise GeomagError(f"longitude_deg must be finite, got {longitude_deg!r}")
    if not (math.isfinite(h_m) and MIN_HEIGHT_M <= h_m <= MAX_HEIGHT_M):
        raise GeomagError(
            f"height_m must be within [{MIN_HEIGHT_M:.0f}, {MAX_HEIGHT_M:.0f}] m above the "
            f"WGS-84 ellipsoid (WMM specified range), got {height_m!r}"
        )
    lon = (lon + 180.0) % 360.0 - 180.0

    t = decimal_year(date)
    name = _select(model, t, date)
    geo, lock, display, epoch = _engine(name)
    with lock:
        # pygeomag: geodetic lat/lon in degrees, altitude in km above the WGS-84 ellipsoid.
        res = geo.calculate(glat=lat, glon=lon, alt=h_m / 1000.0, time=t)
    return GeomagneticField(
        model=display, epoch=epoch, decimal_year=t, ned_nT=np.array([res.x, res.y, res.z])
    )


def declination_sigma_deg(horizontal_nT: float, model: str = "WMM2025") -> float:
    """σ of the model's declination at a site from the WMM error model, degrees.

    The WMM's published uncertainty of D grows as the horizontal intensity H falls (towards the
    magnetic poles): ``σ_D = sqrt(offset² + (coef / H)²)`` (:data:`DECLINATION_ERROR_MODEL`; the
    commission error of the main field, crustal and disturbance fields included, at 1 σ as the
    reports state them). At the default site (H = 17 177 nT, WMM2025) σ_D = 0.41°.

    Parameters
    ----------
    horizontal_nT : float
        Horizontal intensity H of the field at the site, nT (> 0).
    model : str, optional
        The release that gave the field (:attr:`GeomagneticField.model`, e.g. ``"WMM2025"``).

    Returns
    -------
    float
        σ_D, degrees, capped at 180° (NOAA's cap near the poles).

    Raises
    ------
    GeomagError
        For a release without a published declination error model (WMM2010) or H ≤ 0.
    """
    key = str(model).replace("-", "").upper().replace("V2", "v2")
    if key not in DECLINATION_ERROR_MODEL:
        raise GeomagError(f"no published declination error model for {model} (known: "
                          f"{', '.join(DECLINATION_ERROR_MODEL)}); give magnetometer.declination_sigma_deg")
    h = float(horizontal_nT)
    if not (math.isfinite(h) and h > 0.0):
        raise GeomagError(f"horizontal intensity must be > 0 nT for a declination error, got {horizontal_nT!r}")
    offset, coef = DECLINATION_ERROR_MODEL[key]
    return min(math.hypot(offset, coef / h), 180.0)
