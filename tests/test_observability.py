"""Observability analysis: ranks, the unobservable subspace against its analytic form, multi-position."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from scipy.linalg import subspace_angles

from insalign import cli
from insalign.core.rotations import C_ned_from_body_euler
from insalign.core.states import N_STATES, SECOND_ORDER
from insalign.engine import observability as obs
from insalign.physics.error_model import system_matrix
from insalign.physics.measurements import Aiding
from insalign.scenario.config import scenario_from_dict
from insalign.scenario.plan import make_plan

FIELD_NT = [15900.0, -6500.0, -15100.0]          # São José dos Campos, 2026 (physics notes), NED nT
TILTED = {"roll_deg": 2.0, "pitch_deg": -3.0, "yaw_deg": 60.0}
LEVEL = {"roll_deg": 0.0, "pitch_deg": 0.0, "yaw_deg": 0.0}


def scenario(attitude, mag=False, positions=None, horizon_s=40.0, **extra):
    d = {"attitude": attitude, "duration_s": 40.0, "observability": {"horizon_s": horizon_s}}
    if mag:
        d["magnetometer"] = {"enabled": True, "field_ned_nT": FIELD_NT}
    if positions is not None:
        d["observability"]["positions"] = positions
    d.update(extra)
    return scenario_from_dict(d)


def analytic_null(plan) -> np.ndarray:
    """The three velocity-only unobservable directions (SI, columns ψ_N, ψ_E, ψ_D = 1), derived by hand:
    ΔV ≡ 0 needs f×ψ + ∇_n = 0 (∇_N = −g ψ_E, ∇_E = g ψ_N, ∇_D = 0) and ψ̇ = −Ω×ψ − ε_n = 0."""
    g = plan.gravity_mps2
    Wn, _, Wd = plan.earth_rate_ned_rps
    C = plan.C_body_from_ned.T                   # body → NED
    cols = []
    for psi in np.eye(3):
        pn, pe, pd = psi
        bias_n = np.array([-g * pe, g * pn, 0.0])
        drift_n = np.array([Wd * pe, Wn * pd - Wd * pn, -Wn * pe])
        cols.append(np.concatenate([np.zeros(3), psi, C.T @ bias_n, C.T @ drift_n]))
    return np.array(cols).T


def scaled(u, plan):
    return u / plan.p0_sigma[:, None]


@pytest.mark.parametrize("attitude", [TILTED, LEVEL], ids=["tilted", "level"])
def test_analytic_directions_are_unobservable(attitude):
    """Self-check of the hand derivation: F u = 0 and H u = 0 for the three analytic vectors."""
    plan = make_plan(scenario(attitude))
    F = system_matrix(plan.earth_rate_ned_rps, plan.gravity_ned, plan.C_body_from_ned.T)
    U = analytic_null(plan)
    assert np.abs(Aiding.of(plan.aiding_spec).H @ U).max() == 0.0
    assert np.abs(F @ U).max() < 1e-15 * np.abs(F).max() * np.abs(U).max()


@pytest.mark.parametrize("attitude", [TILTED, LEVEL], ids=["tilted", "level"])
def test_velocity_only_rank_9_and_basis_matches_analytic(attitude):
    sc = scenario(attitude)
    plan = make_plan(sc)
    case = obs.analyse(sc).cases[0]
    assert case.label == "velocity"
    assert case.rank.rank == 9
    assert case.rank.gap_ratio > 1e8
    assert len(case.null) == 3
    U_rep = np.array([v.si for v in case.null]).T
    U_an = analytic_null(plan)
    # the reported subspace is the analytic one (principal angles in P(0)-scaled coordinates) …
    assert np.max(subspace_angles(scaled(U_rep, plan), scaled(U_an, plan))) < 1e-8
    # … and each canonical vector is the analytic one with the same pivot, number for number
    for v, u in zip(case.null, U_an.T, strict=True):
        assert np.linalg.norm(scaled((v.si - u)[:, None], plan)) < 1e-8 * np.linalg.norm(scaled(u[:, None], plan))
    # O u ≈ 0 relative to the largest singular value, with the plain (unscaled, τ = 1) O
    F = system_matrix(plan.earth_rate_ned_rps, plan.gravity_ned, plan.C_body_from_ned.T)
    O = obs.observability_matrix(F, Aiding.of(plan.aiding_spec).H)
    smax = np.linalg.svd(O, compute_uv=False)[0]
    for v in case.null:
        assert np.linalg.norm(O @ v.si) < 1e-12 * smax * np.linalg.norm(v.si)
        assert v.residual < 1e-12
    # the words name the analytic combinations
    piv = [v.pivot for v in case.null]
    assert piv == ["ψ_N", "ψ_E", "ψ_D"]
    rel = [v.relation for v in case.null]
    assert rel[0] == "ψ_N = ∇_E/g"
    assert rel[1] == "ψ_E = −∇_N/g"
    assert rel[2] == "ψ_D = ε_E/Ω_N = ε_E/(Ω cos λ)"
    assert "∇_E = +g·ψ_N" in case.null[0].words and "ε_E = −Ω_D·ψ_N" in case.null[0].words
    assert "∇_N = −g·ψ_E" in case.null[1].words and "ε_D = −Ω_N·ψ_E" in case.null[1].words
    assert "ε_E = +Ω_N·ψ_D" in case.null[2].words and "∇" not in case.null[2].words


def test_individual_observability_level_vs_tilted():
    """Level: ΔV and the vertical accelerometer ∇_z are observable; tilted: only ΔV."""
    level = obs.analyse(scenario(LEVEL)).cases[0]
    tilted = obs.analyse(scenario(TILTED)).cases[0]
    assert [s.name for s in level.states if s.observable] == ["dV_N", "dV_E", "dV_D", "bias_z"]
    assert [s.name for s in tilted.states if s.observable] == ["dV_N", "dV_E", "dV_D"]
    # degree of observability: the observable ∇_z drops far below the unobservable horizontal biases
    by = {s.name: s for s in level.states}
    assert by["bias_z"].ratio < 0.2 < min(by["bias_x"].ratio, by["bias_y"].ratio)


@pytest.mark.parametrize("attitude", [TILTED, LEVEL], ids=["tilted", "level"])
def test_magnetometer_rank_11_rotation_about_field(attitude):
    sc = scenario(attitude, mag=True)
    plan = make_plan(sc)
    rep = obs.analyse(sc)
    assert [c.label for c in rep.cases] == ["velocity", "velocity + magnetometer"]
    assert rep.cases[0].rank.rank == 9
    case = rep.cases[1]
    assert case.rank.rank == 11
    (v,) = case.null
    m = np.asarray(FIELD_NT) / np.linalg.norm(FIELD_NT)
    assert abs(abs(v.axis @ m) - 1.0) < 1e-9                     # rotation about the field direction
    psi = v.si[3:6] / np.linalg.norm(v.si[3:6])
    assert abs(abs(psi @ m) - 1.0) < 1e-9
    # the vector is the field-direction combination of the analytic velocity-only directions
    u_an = analytic_null(plan) @ m
    assert np.max(subspace_angles(scaled(v.si[:, None], plan), scaled(u_an[:, None], plan))) < 1e-8
    assert "geomagnetic field" in v.relation
    H = Aiding.of(plan.aiding_spec).H
    assert np.linalg.norm(H @ v.si) < 1e-12 * np.linalg.norm(H, 2) * np.linalg.norm(v.si)


@pytest.mark.parametrize("mag", [False, True], ids=["velocity", "velocity+mag"])
def test_two_positions_90_deg_yaw_make_all_observable(mag):
    second = dict(TILTED, yaw_deg=TILTED["yaw_deg"] + 90.0)
    sc = scenario(TILTED, mag=mag, positions=[TILTED, second], horizon_s=200.0)
    rep = obs.analyse(sc)
    multi = rep.multi
    assert not rep.positions_default
    assert multi.rank.rank == N_STATES and multi.null == []
    assert all(s.observable for s in multi.states)
    assert multi.som_condition < 1e-12          # null(O_j) ⊂ null(F_j): SOM rank = TOM rank
    assert multi.tom_rank == N_STATES
    single = rep.cases[-1]
    assert single.rank.rank == (11 if mag else 9)
    # after 100 s at each attitude the filter has separated tilt from bias and heading from drift
    ratio = {s.name: s.ratio for s in multi.states}
    ratio1 = {s.name: s.ratio for s in single.states}
    for name in ("psi_N", "psi_E", "bias_x", "bias_y"):
        assert ratio[name] < 0.01 < ratio1[name]
    assert ratio["psi_D"] < 0.5 * ratio1["psi_D"]


def test_repeated_position_adds_nothing_and_default_positions():
    rep = obs.analyse(scenario(TILTED, positions=[TILTED, TILTED]))
    assert rep.multi.rank.rank == 9 and len(rep.multi.null) == 3
    rep = obs.analyse(scenario(TILTED))
    assert rep.positions_default
    assert [a[2] for a in rep.multi.attitudes] == [60.0, 150.0]
    assert rep.multi.rank.rank == N_STATES


def test_gap_rank_rules():
    s = np.array([10.0, 1.0, 1e-3, 1e-5, 1e-17, 1e-19])
    t = obs.gap_rank(s)
    assert t.rank == 4 and t.gap_ratio == pytest.approx(1e12)
    # a large gap between well-conditioned values is not a rank deficiency
    assert obs.gap_rank(np.array([1.0, 1e-7, 1e-8])).rank == 3
    # among numerically zero values the largest gap wins
    assert obs.gap_rank(np.array([1.0, 1e-6, 1e-13, 1e-30])).rank == 3
    assert obs.gap_rank(np.array([1.0, 0.0])).rank == 1


def test_cli_json(tmp_path, capsys):
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump({"attitude": TILTED, "duration_s": 40.0,
                                   "observability": {"horizon_s": 20.0}}))
    assert cli.main(["observability", str(cfg), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["cases"][0]["rank"] == 9
    assert [b["relation"] for b in d["cases"][0]["unobservable_basis"]][0] == "ψ_N = ∇_E/g"
    assert d["multi_position"]["rank"] == N_STATES
    assert len(d["cases"][0]["states"]) == N_STATES


def test_cli_bad_position(tmp_path, capsys):
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump({"observability": {"positions": [{"pitch_deg": 95.0}]}}))
    assert cli.main(["observability", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "observability.positions" in err and "\n" not in err


# ------------------------------------------------------------------ filter.second_order: 15 states
#
# Rank with the states c = ½[Ψ×]²(−g_NED) (NED, random constants, F[ΔV, c] = I), velocity H = [I 0 …].
# A direction u = (ΔV, ψ, ∇_b, ε_b, c) is unobservable iff H F^k u = 0 for all k. With ∇_n = D∇_b,
# ε_n = Dε_b, f = −g_NED = (0, 0, −g), f×ψ = (gψ_E, −gψ_N, 0), Ω = (Ω_N, 0, Ω_D):
#   k = 0: ΔV = 0;   k = 1: f×ψ + ∇_n + c = 0 (3 equations);
#   k ≥ 2: c is constant and enters nothing else, so these are the 12-state conditions
#          f×ψ̇ = 0, f×(Ω×ψ̇) = 0 …, i.e. ψ̇ = −Ω×ψ − ε_n = 0 (3 equations, λ ≠ ±90°).
# ONE ATTITUDE: unknowns ψ, ∇_n, ε_n, c (12) with 6 independent equations → null dimension 6 →
#   rank 15 − 6 = 9 (= the 12-state rank 9: c separates from nothing). The null space is the three
#   12-state vectors (c = 0) plus three new ones: ψ = ε = 0, c_i = 1, ∇_n = −e_i (a constant in ΔV̇ is
#   indistinguishable from another constant in ΔV̇). Every vector has F u = 0 (ΔV̇ = 0, ψ̇ = 0).
#   So ∇_z is no longer observable at a level attitude (c_D = −∇_D), and no c is.
# + MAGNETOMETER (H_mag = [0, [m×], 0, 0, 0]): ψ ∥ m adds 2 equations → null 4 → rank 11 (12-state 11):
#   the rotation about m (c = 0) and the same three c_i = −∇_i vectors.
# TWO ATTITUDES D_1, D_2 (SOM; valid since F_j u = 0 on every null vector, checked): the same u must be
#   unobservable at both, so with R = D_2 D_1ᵀ (rotation by an angle ≠ 0 about the NED axis a):
#   R∇_n = ∇_n ⇒ ∇_n = b a;  Rε_n = ε_n ⇒ ε_n = e a;  Ω×ψ = −e a;  c = −f×ψ − b a.
#   If a is not ⟂ Ω then e = 0 (Ω×ψ ⟂ Ω) and ψ = α Ω̂: the free parameters are α and b →
#   null dimension 2 → RANK 13 (12-state: c = 0 forces f×ψ = 0, b = 0 and ψ_N = α cos λ = 0 → 12).
#     u_α: ψ = Ω̂ (a rotation about Earth's axis, stationary: ψ̇ = −Ω×ψ = 0, no drift needed),
#          c = −f×ψ, i.e. c_E = g Ω̂_N = g cos λ: c is NED, does not turn with the body, and cancels
#          the tilt at every attitude — no number of attitudes separates it (≥ 2 non-coaxial turns → 14).
#     u_b: ∇_n = a, c = −a: for a yaw turn a = down, the body's vertical bias against c_D.
#   Yaw turn at the equator (a = down ⟂ Ω): e is free as well (ψ_E = −e/Ω_N, ψ_D = 0) → rank 12.
#   + magnetometer: ψ = αΩ̂ ∥ m only for α = 0 → null {u_b} → rank 14.
# THREE ATTITUDES with turns about two different axes: ∇_n = ε_n = 0 → ψ = αΩ̂ → null {u_α} → rank 14;
#   + magnetometer → 15.

SO = {"filter": {"second_order": True}}


def analytic_null_so(plan) -> tuple[np.ndarray, np.ndarray]:
    """One attitude, 15 states: the 12-state vectors (c = 0) and the c_i = 1, ∇_n = −e_i vectors."""
    layout = plan.layout
    C = plan.C_body_from_ned.T
    U12 = np.zeros((layout.n, 3))
    U12[:12] = analytic_null(plan)
    Uc = np.zeros((layout.n, 3))
    Uc[layout.slice("accel_bias")] = -C.T
    Uc[layout.slice(SECOND_ORDER)] = np.eye(3)
    return U12, Uc


def earth_axis_vector(plan) -> np.ndarray:
    """u_α: ψ = Ω̂ (unit), c = −f×ψ with f = −g_NED, every other state 0."""
    layout = plan.layout
    w = plan.earth_rate_ned_rps / np.linalg.norm(plan.earth_rate_ned_rps)
    u = np.zeros(layout.n)
    u[layout.slice("misalignment")] = w
    u[layout.slice(SECOND_ORDER)] = -np.cross(-plan.gravity_ned, w)
    return u


def vertical_bias_vector(plan, C_ned_from_body) -> np.ndarray:
    """u_b for a turn about the vertical: ∇_n = e_D (fixed by the turn), c_D = −1."""
    layout = plan.layout
    u = np.zeros(layout.n)
    u[layout.slice("accel_bias")] = C_ned_from_body.T @ np.array([0.0, 0.0, 1.0])
    u[layout.slice(SECOND_ORDER)] = [0.0, 0.0, -1.0]
    return u


def _F(plan, att):
    C = C_ned_from_body_euler(*(np.radians([att["roll_deg"], att["pitch_deg"], att["yaw_deg"]])))
    return system_matrix(plan.earth_rate_ned_rps, plan.gravity_ned, C, plan.layout), C


def _angle(A, B, plan):
    return np.max(subspace_angles(scaled(A, plan), scaled(B, plan)))


@pytest.mark.parametrize("attitude", [TILTED, LEVEL], ids=["tilted", "level"])
def test_second_order_analytic_directions_satisfy_F_and_H(attitude):
    """Self-check of the derivation above: H u = 0 and F u = 0 (15 × 15) for the six one-attitude
    vectors, and for u_α at two different attitudes; F[ΔV, c] = I is what makes c_i = −∇_i work."""
    plan = make_plan(scenario(attitude, **SO))
    assert plan.layout.n == 15
    F, C = _F(plan, attitude)
    H = Aiding.of(plan.aiding_spec).H
    assert H.shape[1] == 15
    U = np.hstack(analytic_null_so(plan))
    assert np.abs(H @ U).max() == 0.0
    assert np.abs(F @ U).max() < 1e-15 * np.abs(F).max() * np.abs(U).max()
    assert np.linalg.matrix_rank(scaled(U, plan)) == 6
    u_a = earth_axis_vector(plan)
    for att in (attitude, dict(attitude, yaw_deg=attitude["yaw_deg"] + 90.0), dict(attitude, pitch_deg=40.0)):
        F2, C2 = _F(plan, att)
        assert np.abs(F2 @ u_a).max() < 1e-15 * np.abs(F2).max()
        u_b = vertical_bias_vector(plan, C)
        if att["pitch_deg"] == attitude["pitch_deg"]:          # a turn about the vertical keeps u_b
            assert np.abs(F2 @ u_b).max() < 1e-15 * np.abs(F2).max()
        else:                                                   # a turn about another axis breaks it
            assert np.abs((F2 @ u_b)[plan.layout.slice("velocity")]).max() > 0.1


@pytest.mark.parametrize("attitude", [TILTED, LEVEL], ids=["tilted", "level"])
def test_second_order_one_attitude_rank_9_of_15(attitude):
    sc = scenario(attitude, **SO)
    plan = make_plan(sc)
    case = obs.analyse(sc).cases[0]
    assert case.layout.n == 15 and len(case.states) == 15
    assert case.rank.rank == 9 and case.rank.gap_ratio > 1e8
    assert len(case.null) == 6
    U12, Uc = analytic_null_so(plan)
    U_rep = np.array([v.si for v in case.null]).T
    assert _angle(U_rep, np.hstack([U12, Uc]), plan) < 1e-8
    assert [v.pivot for v in case.null] == ["ψ_N", "ψ_E", "ψ_D", "c_N", "c_E", "c_D"]
    for v, u in zip(case.null, np.hstack([U12, Uc]).T, strict=True):   # vector by vector, same pivots
        assert np.linalg.norm(scaled((v.si - u)[:, None], plan)) < 1e-8 * np.linalg.norm(scaled(u[:, None], plan))
        assert v.residual < 1e-12
    assert [v.relation for v in case.null][:3] == ["ψ_N = ∇_E/g", "ψ_E = −∇_N/g", "ψ_D = ε_E/Ω_N = ε_E/(Ω cos λ)"]
    assert [v.relation for v in case.null][3:] == ["c_N = −∇_N", "c_E = −∇_E", "c_D = −∇_D"]
    # only ΔV stays individually observable; the level ∇_z of the 12-state model is lost to c_D
    assert [s.name for s in case.states if s.observable] == ["dV_N", "dV_E", "dV_D"]
    # null weights = row norms of an orthonormal basis of the analytic (P(0)-scaled) null space
    Q, _ = np.linalg.qr(scaled(np.hstack([U12, Uc]), plan))
    expected = np.linalg.norm(Q, axis=1)
    assert np.allclose([s.null_weight for s in case.states], expected, rtol=1e-6, atol=1e-9)
    assert expected[plan.layout.index("bias_z")] > 1e3 * obs.NULL_WEIGHT_TOL          # σ_c/σ_∇ ≈ 4e-3


def test_second_order_magnetometer_rank_11_of_15():
    sc = scenario(TILTED, mag=True, **SO)
    plan = make_plan(sc)
    rep = obs.analyse(sc)
    assert [c.rank.rank for c in rep.cases] == [9, 11]
    case = rep.cases[1]
    assert [v.pivot for v in case.null] == ["ψ_rot", "c_N", "c_E", "c_D"]
    m = np.asarray(FIELD_NT) / np.linalg.norm(FIELD_NT)
    rot = case.null[0]
    assert abs(abs(rot.axis @ m) - 1.0) < 1e-9
    assert np.abs(rot.si[plan.layout.slice(SECOND_ORDER)]).max() < 1e-12          # c = 0 in the rotation
    U12, Uc = analytic_null_so(plan)
    assert _angle(np.array([v.si for v in case.null]).T, np.column_stack([U12 @ m, Uc]), plan) < 1e-8
    H = Aiding.of(plan.aiding_spec).H
    for v in case.null:
        assert np.linalg.norm(H @ v.si) < 1e-12 * np.linalg.norm(H, 2) * np.linalg.norm(v.si)


@pytest.mark.parametrize("mag", [False, True], ids=["velocity", "velocity+mag"])
def test_second_order_two_positions_rank_13_earth_axis_and_vertical_bias(mag):
    second = dict(TILTED, yaw_deg=TILTED["yaw_deg"] + 90.0)
    sc = scenario(TILTED, mag=mag, positions=[TILTED, second], horizon_s=200.0, **SO)
    plan = make_plan(sc)
    multi = obs.analyse(sc).multi
    assert multi.rank.rank == (14 if mag else 13)
    assert multi.som_condition < 1e-12 and multi.tom_rank == multi.rank.rank
    _, C1 = _F(plan, TILTED)
    u_a, u_b = earth_axis_vector(plan), vertical_bias_vector(plan, C1)
    expected = np.column_stack([u_b] if mag else [u_a, u_b])
    U_rep = np.array([v.si for v in multi.null]).T
    assert _angle(U_rep, expected, plan) < 1e-8
    if not mag:
        rot = multi.null[0]
        w = plan.earth_rate_ned_rps / np.linalg.norm(plan.earth_rate_ned_rps)
        assert rot.pivot == "ψ_rot" and abs(rot.axis @ w - 1.0) < 1e-9 and "Ω_ie = 0°" in rot.relation
    assert multi.null[-1].relation == "c_D = −∇_D"
    # individually observable: every state with a zero component in the analytic null vectors
    zero = np.all(np.abs(scaled(expected, plan)) < 1e-12, axis=1)
    assert [s.observable for s in multi.states] == zero.tolist()
    observable = {s.name for s in multi.states if s.observable}
    assert {"psi_E", "drift_x", "drift_y", "drift_z", "c_N"} <= observable
    assert not {"bias_x", "bias_y", "bias_z", "c_D"} & observable
    assert ("psi_N" in observable) == mag and ("c_E" in observable) == mag


def test_second_order_equator_yaw_turn_rank_12():
    """At the equator Ω_D = 0, a turn about the vertical fixes ε_n ∥ down ⟂ Ω: one more direction."""
    second = dict(TILTED, yaw_deg=TILTED["yaw_deg"] + 90.0)
    site = {"latitude_deg": 0.0, "longitude_deg": -45.86, "height_m": 600.0}
    rep = obs.analyse(scenario(TILTED, positions=[TILTED, second], horizon_s=100.0, site=site, **SO))
    assert rep.multi.rank.rank == 12
    rep12 = obs.analyse(scenario(TILTED, positions=[TILTED, second], horizon_s=100.0, site=site))
    assert rep12.multi.rank.rank == 12 == rep12.multi.layout.n


@pytest.mark.parametrize("mag", [False, True], ids=["velocity", "velocity+mag"])
def test_second_order_three_positions_leave_only_the_earth_axis_rotation(mag):
    positions = [TILTED, dict(TILTED, yaw_deg=150.0), dict(TILTED, pitch_deg=40.0)]
    sc = scenario(TILTED, mag=mag, positions=positions, horizon_s=120.0, **SO)
    plan = make_plan(sc)
    multi = obs.analyse(sc).multi
    assert multi.rank.rank == (15 if mag else 14) and multi.tom_rank == multi.rank.rank
    if not mag:
        (v,) = multi.null
        assert _angle(v.si[:, None], earth_axis_vector(plan)[:, None], plan) < 1e-8


def test_cli_json_second_order(tmp_path, capsys):
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump({"attitude": TILTED, "duration_s": 40.0,
                                   "observability": {"horizon_s": 20.0}}))
    assert cli.main(["observability", str(cfg), "--json", "--set", "filter.second_order=true"]) == 0
    d = json.loads(capsys.readouterr().out)
    one, multi = d["cases"][0], d["multi_position"]
    assert one["n_states"] == 15 and [s["name"] for s in one["states"]][12:] == ["c_N", "c_E", "c_D"]
    assert (one["rank"], multi["rank"]) == (9, 13)
    layout = make_plan(scenario(TILTED, **SO)).layout
    for b in one["unobservable_basis"]:
        assert len(b["vector_si"]) == 15
        name = layout.names[layout.labels.index(b["pivot"])]
        if name.startswith("c_"):
            # per 1 µg of c_i: ∇ = −e_i µg resolved in body, |∇_b| = 1 µg = 1e-3 mg
            per = b["vector_per_pivot_unit_engineer_units"]
            assert b["pivot_unit"] == "µg" and per[name] == pytest.approx(1.0)
            assert np.linalg.norm([per[f"bias_{a}"] for a in "xyz"]) == pytest.approx(1e-3, rel=1e-9)
        else:
            assert b["vector_per_arcmin_engineer_units"][name] == pytest.approx(1.0)
            assert "pivot_unit" not in b


def test_the_sways_centre_oscillators_are_observable():
    """Issue 34: the centre oscillators' quadrature states are seen through ``H F`` (``v̇_c =
    −2ζω v_c − ω v_q``, v_c measured), so on the shipped sway the pair has the still base's three
    unobservable directions and no more (15 of 18), every oscillator state individually observable
    and absent from the null vectors. Independent check: the PBH test of the oscillator block
    alone, ``rank [λI − F; H] = 6`` at each of its eigenvalues. Before, F lacked the oscillators'
    blocks and one Krylov weighting for all states let the exact zeros of v_q take the gap: 16 of
    18 with the quadrature states "unobservable" and ψ, ∇, ε "observable"."""
    from insalign.core.states import CENTRE_GROUPS
    from insalign.scenario.config import load_scenario

    from .conftest import ROOT

    sc = load_scenario(ROOT / "configs" / "assignment" / "sway-inertial.yaml",
                       {"duration_s": 20.0})
    case = obs.analyse(sc).cases[0]
    plan = make_plan(sc)
    lay = plan.layout
    osc = np.concatenate([np.arange(lay.n)[lay.slice(CENTRE_GROUPS[k])] for k in lay.centre_axes])
    assert lay.n == 18 and case.rank.rank == 15
    assert all(case.states[i].observable for i in osc)
    assert all(np.all(v.si[osc] == 0) for v in case.null)
    F = obs._with_centre(np.zeros((lay.n, lay.n)), plan)[np.ix_(osc, osc)]
    H = Aiding.of(plan.aiding_spec).H[0:3][:, osc]
    for lam in np.linalg.eigvals(F):
        assert np.linalg.matrix_rank(np.vstack([lam * np.eye(6) - F, H]), tol=1e-9) == 6
