"""The state layout owns sizes and slices for groups of any size: a scalar state (one component),
a vector (three) and a six-term block sit in one layout, and every derived index agrees."""

from __future__ import annotations

import numpy as np
import pytest

from insalign.core import states
from insalign.core.states import LAYOUT, StateGroup, StateLayout, layout_for, layout_from_names

SCALAR = StateGroup("test_scalar", "a scalar error", "δ", r"\delta", "delta", ("",), "NED", "rad", "deg",
                    180.0 / np.pi)
SIX = StateGroup("test_six", "six off-diagonal terms", "m", "m", "m", ("xy", "xz", "yx", "yz", "zx", "zy"),
                 "body", "1", "arcsec", 206264.8)


@pytest.fixture
def known(monkeypatch):
    """The two test groups registered as known groups (as a new group in states.py would be)."""
    monkeypatch.setitem(states.GROUPS, SCALAR.name, SCALAR)
    monkeypatch.setitem(states.GROUPS, SIX.name, SIX)


def test_groups_of_one_three_and_six_states_share_one_layout(known):
    lay = LAYOUT.extended(SCALAR, states.ACCEL_SCALE, SIX)
    assert lay.n == 12 + 1 + 3 + 6 == len(lay.names) == len(lay.labels) == len(lay.tex_labels)
    assert lay.slice(SCALAR) == slice(12, 13) and lay.slice("accel_scale") == slice(13, 16)
    assert lay.slice(SIX) == slice(16, 22)
    assert lay.names[12] == "delta" and lay.labels[12] == "δ" and lay.tex_labels[12] == r"$\delta$"
    assert lay.names[16:18] == ("m_xy", "m_xz")
    # every state's group is the one whose slice holds it
    for i, name in enumerate(lay.names):
        g = lay.group_of(i)
        assert lay.slice(g).start <= i < lay.slice(g).stop and lay.group_of(name) is g
    f = lay.display_factors()
    assert f.shape == (lay.n,) and f[12] == SCALAR.display_factor and np.all(f[16:22] == SIX.display_factor)
    assert layout_from_names(lay.names) == lay          # a file's state names give the layout back
    with pytest.raises(KeyError):
        layout_from_names(lay.names[:-1])               # a group cut short is no layout


def test_three_state_layouts_are_unchanged():
    lay = layout_for(second_order=True, scale_factors=True, instability=True)
    assert lay.n == 3 * len(lay.groups)
    assert [lay.slice(g) for g in lay.groups] == [slice(3 * i, 3 * i + 3) for i in range(len(lay.groups))]
    assert lay.n_calibration == 12 and lay.calibration_states == tuple(range(6, 12)) + tuple(range(15, 21))
    assert StateLayout(LAYOUT.groups) == LAYOUT and layout_from_names(lay.names) == lay


def test_an_unknown_group_is_refused():
    with pytest.raises(KeyError, match="no state group"):
        LAYOUT.slice("test_scalar")
    with pytest.raises(KeyError, match="no state group"):
        LAYOUT.group("test_scalar")
