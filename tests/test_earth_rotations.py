"""Earth model reference numbers and rotation conventions."""

import numpy as np
import pytest

from insalign.core import earth, rotations, units


def test_somigliana_gravity_matches_reference_numbers():
    lat = -23.2 * units.DEG
    assert earth.normal_gravity(lat, 0.0) == pytest.approx(9.788343, abs=2e-6)
    assert earth.normal_gravity(lat, 600.0) == pytest.approx(9.786491, abs=2e-6)
    # equator and pole of the ellipsoid: γe and γp of WGS-84
    assert earth.normal_gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert earth.normal_gravity(np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-8)


def test_earth_rate_points_up_in_the_southern_hemisphere():
    w = earth.earth_rate_ned(-23.2 * units.DEG)
    assert w[2] > 0 and w[1] == 0 and w[0] > 0
    assert np.linalg.norm(w) == pytest.approx(earth.OMEGA_IE)


def test_euler_dcm_is_body_to_ned_and_round_trips():
    C = rotations.C_ned_from_body_euler(0.0, 0.0, np.pi / 2)   # yaw 90°: body x points east
    assert C @ np.array([1.0, 0, 0]) == pytest.approx([0, 1, 0], abs=1e-15)
    angles = np.array([0.3, -0.2, 2.5])
    C = rotations.C_ned_from_body_euler(*angles)
    assert C @ C.T == pytest.approx(np.eye(3), abs=1e-15)
    assert np.linalg.det(C) == pytest.approx(1.0)
    assert rotations.euler_from_C_ned_from_body(C) == pytest.approx(angles, abs=1e-14)


def test_quaternion_dcm_rotvec_agree(rng):
    phi = rng.normal(size=(20, 3))
    q = rotations.quat_from_rotvec(phi)
    C = rotations.C_from_quat(q)
    # C = exp([φ×]) via the series-free Rodrigues formula
    for p, Ci in zip(phi, C, strict=True):
        a = np.linalg.norm(p)
        K = rotations.skew(p / a)
        assert Ci == pytest.approx(np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K, abs=1e-13)
    assert rotations.quat_from_C(C) == pytest.approx(np.where(q[:, :1] < 0, -q, q), abs=1e-13)
    back = rotations.rotvec_from_quat(q)
    # rotation vectors agree modulo 2π wraps: compare the DCMs
    assert rotations.C_from_rotvec(back) == pytest.approx(C, abs=1e-13)
    # composition follows the DCMs
    C12 = rotations.C_from_quat(rotations.quat_multiply(q[:10], q[10:]))
    assert C12 == pytest.approx(C[:10] @ C[10:], abs=1e-13)


def test_tiny_rotation_vectors_keep_full_precision():
    phi = np.array([3e-9, -1e-9, 2e-9])
    q = rotations.quat_from_rotvec(phi)
    assert rotations.rotvec_from_quat(q) == pytest.approx(phi, rel=1e-12)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-16)


def test_skew_is_the_cross_product(rng):
    a, b = rng.normal(size=(2, 3))
    assert rotations.skew(a) @ b == pytest.approx(np.cross(a, b))
