"""Observability analysis: ranks, the unobservable subspace against its analytic form, multi-position."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from scipy.linalg import subspace_angles

from insalign import cli
from insalign import observability as obs
from insalign.config import scenario_from_dict
from insalign.error_model import system_matrix
from insalign.measurements import Aiding
from insalign.plan import make_plan
from insalign.states import N_STATES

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
    assert np.abs(Aiding.of(plan).H @ U).max() == 0.0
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
    O = obs.observability_matrix(F, Aiding.of(plan).H)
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
    H = Aiding.of(plan).H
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
