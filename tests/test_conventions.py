"""The sign conventions of docs/conventions.md, derived with the repository's own rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from insalign.core.rotations import C_from_rotvec, C_ned_from_body_euler, euler_from_C_ned_from_body, quat_from_C
from insalign.physics.error_model import misalignment


@pytest.mark.parametrize("yaw_deg", [0.0, 60.0, -135.0])
@pytest.mark.parametrize("psi_d_arcmin", [3.0, -2.0])
def test_positive_psi_d_makes_the_heading_read_smaller(yaw_deg, psi_d_arcmin):
    """D_p^t = D_p^b D_b^t = exp(−[ψ×]): with ψ = (0, 0, ψ_D) the computed body→NED attitude is
    D_p^b = exp(−[ψ×]) D_t^b, and its yaw is the true yaw minus ψ_D (roll and pitch unchanged)."""
    psi = np.array([0.0, 0.0, math.radians(psi_d_arcmin / 60.0)])
    roll, pitch, yaw = math.radians(2.0), math.radians(-3.0), math.radians(yaw_deg)
    C_true = C_ned_from_body_euler(roll, pitch, yaw)                 # D_t^b
    C_ins = C_from_rotvec(-psi) @ C_true                              # D_p^b
    # the library's own definition of ψ gives back the ψ we built the attitude from
    np.testing.assert_allclose(misalignment(C_ins, quat_from_C(C_true)), psi, atol=1e-13)
    r, p, y = euler_from_C_ned_from_body(C_ins)
    d_yaw = (y - yaw + math.pi) % (2 * math.pi) - math.pi
    # the heading error of a rotation about Down is exactly −ψ_D; the tilts only enter at second order
    assert d_yaw == pytest.approx(-psi[2], rel=1e-9, abs=1e-15)
    assert r == pytest.approx(roll, abs=1e-6 * abs(psi[2])) and p == pytest.approx(pitch, abs=1e-6 * abs(psi[2]))


def test_positive_psi_n_tilts_the_computed_frame_about_north():
    """For a level INS a positive ψ_N reads as a roll smaller by ψ_N (the same rule about North)."""
    psi = np.array([math.radians(0.1), 0.0, 0.0])
    C_true = C_ned_from_body_euler(0.0, 0.0, 0.0)
    r, p, y = euler_from_C_ned_from_body(C_from_rotvec(-psi) @ C_true)
    assert r == pytest.approx(-psi[0], rel=1e-9)
    assert abs(p) < 1e-12 and abs(y) < 1e-12
