"""Tests for insalign.physics.geomag (WMM via pygeomag): official test values, default site, validity."""

import datetime
import math

import numpy as np
import pytest

from insalign.physics.geomag import (
    GeomagError,
    GeomagneticField,
    decimal_year,
    geomagnetic_field,
)

# NOAA NCEI, "WMM2025_TEST_VALUES.txt", released with the model (Dec 2024),
# https://www.ncei.noaa.gov/sites/default/files/2025-02/WMM2025_TEST_VALUES.txt
# (also in WMM2025testvalues.pdf). pygeomag 1.1.0 does not ship this table; the rows below were
# taken from the copy of that file in github.com/Mayitzin/ahrs
# (ahrs/utils/WMM2025/WMM2025_TEST_VALUES.txt), and its declinations agree with an independent
# transcription of the same file. Columns: decimal year, height above the WGS-84 ellipsoid (km),
# geodetic lat (deg), lon (deg), X, Y, Z, H, F (nT), inclination, declination (deg).
# Field components are rounded to 0.1 nT and angles to 0.01 deg.
WMM2025_TEST_VALUES = [
    (2025.0, 0.0, 80.0, 0.0, 6521.6, 145.9, 54791.5, 6523.2, 55178.5, 83.21, 1.28),
    (2025.0, 0.0, 0.0, 120.0, 39677.8, -109.6, -10580.2, 39677.9, 41064.3, -14.93, -0.16),
    (2025.0, 0.0, -80.0, 240.0, 6117.5, 15751.9, -52022.5, 16898.1, 54698.2, -72.00, 68.78),
    (2025.0, 100.0, 80.0, 0.0, 6216.0, 92.4, 52598.8, 6216.7, 52964.9, 83.26, 0.85),
    (2025.0, 100.0, 0.0, 120.0, 37688.6, -96.2, -10152.1, 37688.7, 39032.1, -15.08, -0.15),
    (2025.0, 100.0, -80.0, 240.0, 5907.6, 14780.3, -49540.7, 15917.1, 52035.0, -72.19, 68.21),
    (2027.5, 0.0, 80.0, 0.0, 6500.8, 294.5, 54869.4, 6507.5, 55253.9, 83.24, 2.59),
    (2027.5, 0.0, 0.0, 120.0, 39701.6, -167.4, -10381.8, 39702.0, 41036.9, -14.65, -0.24),
    (2027.5, 0.0, -80.0, 240.0, 6200.7, 15730.3, -51783.7, 16908.3, 54474.2, -71.92, 68.49),
    (2027.5, 100.0, 80.0, 0.0, 6196.7, 233.8, 52670.5, 6201.1, 53034.3, 83.29, 2.16),
    (2027.5, 100.0, 0.0, 120.0, 37711.5, -148.7, -9969.8, 37711.8, 39007.4, -14.81, -0.23),
    (2027.5, 100.0, -80.0, 240.0, 5984.0, 14760.1, -49317.7, 15927.0, 51825.7, -72.10, 67.93),
]
# Half of the last printed digit, plus a hair for floating-point noise.
NT_TOL = 0.05 + 1e-6
DEG_TOL = 0.005 + 1e-6

# The two dates the table uses, as calendar instants: 2025.0 = 2025-01-01T00:00 and
# 2027.5 = 2027-07-02T12:00 (182.5 of 365 days).
TABLE_DATES = {
    2025.0: datetime.datetime(2025, 1, 1),
    2027.5: datetime.datetime(2027, 7, 2, 12, 0),
}

DEFAULT_SITE = dict(latitude_deg=-23.2, longitude_deg=-45.86, height_m=600.0)
DEFAULT_DATE = datetime.date(2026, 12, 1)


@pytest.mark.parametrize("year", sorted(TABLE_DATES))
def test_table_dates_map_to_table_decimal_years(year):
    assert decimal_year(TABLE_DATES[year]) == pytest.approx(year, abs=1e-12)


@pytest.mark.parametrize("row", WMM2025_TEST_VALUES, ids=lambda r: f"{r[0]}-{r[1]}km-{r[2]}-{r[3]}")
def test_official_wmm2025_test_values(row):
    year, h_km, lat, lon, x, y, z, h, f, inc, dec = row
    # Height in the table is km above the ellipsoid; our API takes metres. Longitude 240 is passed
    # as-is to exercise wrapping to -120.
    b = geomagnetic_field(lat, lon, h_km * 1000.0, TABLE_DATES[year])
    assert b.model == "WMM2025"
    assert b.epoch == 2025.0
    n, e, d = b.ned_nT
    assert abs(n - x) <= NT_TOL
    assert abs(e - y) <= NT_TOL
    assert abs(d - z) <= NT_TOL
    assert abs(b.horizontal_nT - h) <= NT_TOL
    assert abs(b.total_nT - f) <= NT_TOL
    assert abs(b.inclination_deg - inc) <= DEG_TOL
    assert abs(b.declination_deg - dec) <= DEG_TOL


def test_default_site_field():
    b = geomagnetic_field(**DEFAULT_SITE, date=DEFAULT_DATE)
    assert b.model == "WMM2025"
    assert b.decimal_year == pytest.approx(2026 + 334 / 365, abs=1e-12)
    n, e, d = b.ned_nT
    assert b.ned_nT.shape == (3,)
    # Expected roughly N 15 900, E -6 500, D -15 100 nT (vertical points up in the south).
    assert n == pytest.approx(15_900.0, abs=300.0)
    assert e == pytest.approx(-6_500.0, abs=300.0)
    assert d == pytest.approx(-15_100.0, abs=300.0)
    assert d < 0.0
    assert b.horizontal_nT == pytest.approx(math.hypot(n, e), rel=1e-12)
    assert b.horizontal_nT == pytest.approx(17_200.0, abs=300.0)
    assert b.total_nT == pytest.approx(math.sqrt(n * n + e * e + d * d), rel=1e-12)
    assert b.declination_deg == pytest.approx(math.degrees(math.atan2(e, n)), abs=1e-12)
    assert b.inclination_deg < 0.0
    # Downstream conversion: 0.1 deg of heading noise corresponds to about 30 nT per axis.
    assert b.horizontal_nT * math.radians(0.1) == pytest.approx(30.0, abs=1.0)


def test_height_is_metres_above_ellipsoid():
    # 600 m vs 0 m must differ by a few nT (gradient ~ 3F/r ~ 0.01 nT/m), not by km-scale amounts.
    b600 = geomagnetic_field(**DEFAULT_SITE, date=DEFAULT_DATE)
    b0 = geomagnetic_field(DEFAULT_SITE["latitude_deg"], DEFAULT_SITE["longitude_deg"], 0.0,
                           DEFAULT_DATE)
    diff = b0.total_nT - b600.total_nT
    assert 1.0 < diff < 20.0


def test_result_vector_is_read_only():
    b = geomagnetic_field(**DEFAULT_SITE, date=DEFAULT_DATE)
    with pytest.raises(ValueError):
        b.ned_nT[0] = 0.0
    assert isinstance(b, GeomagneticField)


@pytest.mark.parametrize(
    "when",
    [datetime.date(2035, 1, 1), datetime.date(2030, 1, 1), datetime.date(2009, 12, 31)],
)
def test_date_outside_every_shipped_model_raises(when):
    with pytest.raises(GeomagError) as info:
        geomagnetic_field(**DEFAULT_SITE, date=when)
    msg = str(info.value)
    assert "\n" not in msg
    assert "WMM2025" in msg
    assert "2025.0 to 2030.0" in msg
    assert when.isoformat() in msg


@pytest.mark.parametrize("when", [datetime.date(2019, 1, 1), datetime.date(2024, 12, 31)])
def test_explicit_wmm2025_outside_validity_raises(when):
    # WMM2025 itself must never be extrapolated backwards or forwards.
    with pytest.raises(GeomagError) as info:
        geomagnetic_field(**DEFAULT_SITE, date=when, model="wmm2025")
    msg = str(info.value)
    assert "\n" not in msg
    assert "WMM2025" in msg and "2025.0 to 2030.0" in msg


def test_explicit_wmm2025_late_date_raises():
    with pytest.raises(GeomagError, match="2025.0 to 2030.0"):
        geomagnetic_field(**DEFAULT_SITE, date=datetime.date(2035, 1, 1), model="wmm2025")


@pytest.mark.parametrize(
    ("when", "model", "epoch"),
    [
        (datetime.date(2025, 1, 1), "WMM2025", 2025.0),
        (datetime.date(2029, 12, 31), "WMM2025", 2025.0),
        (datetime.date(2024, 12, 31), "WMM2020", 2020.0),
        (datetime.date(2019, 1, 1), "WMM2015v2", 2015.0),
    ],
)
def test_wmm_selects_release_whose_window_contains_date(when, model, epoch):
    b = geomagnetic_field(**DEFAULT_SITE, date=when)
    assert b.model == model
    assert b.epoch == epoch
    assert epoch <= b.decimal_year < epoch + 5.0


def test_unknown_model_raises_and_lists_supported_names():
    with pytest.raises(GeomagError) as info:
        geomagnetic_field(**DEFAULT_SITE, date=DEFAULT_DATE, model="igrf14")
    msg = str(info.value)
    assert "\n" not in msg
    assert "igrf14" in msg
    assert "wmm" in msg and "wmm2025" in msg


def test_geomag_error_is_value_error():
    assert issubclass(GeomagError, ValueError)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(latitude_deg=91.0, longitude_deg=0.0, height_m=0.0),
        dict(latitude_deg=float("nan"), longitude_deg=0.0, height_m=0.0),
        dict(latitude_deg=0.0, longitude_deg=float("inf"), height_m=0.0),
        dict(latitude_deg=0.0, longitude_deg=0.0, height_m=900_000.0),
        dict(latitude_deg=0.0, longitude_deg=0.0, height_m=-2_000.0),
    ],
)
def test_out_of_range_position_raises(kwargs):
    with pytest.raises(GeomagError):
        geomagnetic_field(**kwargs, date=DEFAULT_DATE)


def test_longitude_wrapping_is_equivalent():
    a = geomagnetic_field(-23.2, -45.86, 600.0, DEFAULT_DATE)
    b = geomagnetic_field(-23.2, 360.0 - 45.86, 600.0, DEFAULT_DATE)
    np.testing.assert_allclose(a.ned_nT, b.ned_nT, rtol=0, atol=1e-6)


def test_decimal_year_leap_year():
    # 2024 has 366 days: 2 July is day-of-year 184, i.e. 183 days elapsed -> exactly mid-year.
    assert decimal_year(datetime.date(2024, 7, 2)) == pytest.approx(2024.5, abs=1e-12)
    assert decimal_year(datetime.date(2024, 3, 1)) == pytest.approx(2024 + 60 / 366, abs=1e-12)
    assert decimal_year(datetime.date(2024, 12, 31)) == pytest.approx(2024 + 365 / 366, abs=1e-12)


def test_decimal_year_non_leap_year():
    assert decimal_year(datetime.date(2026, 1, 1)) == 2026.0
    assert decimal_year(datetime.date(2026, 3, 1)) == pytest.approx(2026 + 59 / 365, abs=1e-12)
    assert decimal_year(datetime.date(2026, 12, 1)) == pytest.approx(2026 + 334 / 365, abs=1e-12)
    # 2 July in a non-leap year is 182/365, not 0.5.
    assert decimal_year(datetime.date(2027, 7, 2)) == pytest.approx(2027 + 182 / 365, abs=1e-12)


def test_decimal_year_datetime_time_of_day_and_timezone():
    naive = datetime.datetime(2026, 1, 1, 12, 0)
    assert decimal_year(naive) == pytest.approx(2026 + 0.5 / 365, abs=1e-12)
    # 2027-01-01T01:00+02:00 is still 2026-12-31T23:00 UTC.
    plus_two = datetime.timezone(datetime.timedelta(hours=2))
    aware = datetime.datetime(2027, 1, 1, 1, 0, tzinfo=plus_two)
    assert decimal_year(aware) == pytest.approx(2026 + (364 + 23 / 24) / 365, abs=1e-12)
