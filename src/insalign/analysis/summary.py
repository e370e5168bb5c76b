"""The judgement of one results file and its summary as plain data (``align summary --json``).

From an :class:`insalign.analysis.results.Analysis` (SI throughout; NaN → None in the output):
the per-state rows, the group and all-state ANEES with their χ² bands, the full-covariance
consistency at the last record split into the observable and unobservable subspaces of the
file's own scenario (:func:`scenario_null_space`, which re-runs the observability analysis of
:mod:`insalign.engine.observability`), the limits σ∞, e∞ the filter converges to
(:func:`null_space_limits`) and the verdict that applies to the kind of experiment
(:func:`experiment`). :func:`summarize` is the dictionary; :func:`final_rows` the short table
after ``align run``. The text of both is :mod:`insalign.report.summary_text`.
"""

from __future__ import annotations

import math

import numpy as np
import yaml

from insalign.analysis.consistency import (
    anees_block,
    band_verdict,
    chi2_band,
    containment_threshold,
    finite_or_none,
    functional_nees,
    gaussian_fraction,
    group_indices,
    honest_groups,
    rms_ratio_band,
    verdicts,
)
from insalign.analysis.results import Analysis, file_layout, is_moving
from insalign.core.states import LAYOUT, StateLayout, layout_named
from insalign.engine.observability import analyse as observability
from insalign.scenario.config import scenario_from_dict


def null_space_limits(null_basis: np.ndarray, P0: np.ndarray, e0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What the filter converges to once every observable combination is known exactly
    (t → ∞, no process noise): the floor σ∞ and the limit e∞ of the mean error, both (n,), SI.

    With N the (n, k) SI basis of the unobservable subspace and P(0) the prior covariance, the
    posterior left after perfect observation of every functional aᵀx with aᵀN = 0 is the prior
    conditioned on them:

    * ``P∞ = N (Nᵀ P0⁻¹ N)⁻¹ Nᵀ`` → ``σ∞ = √diag P∞``;
    * ``e∞ = Π e0``, ``Π = N (Nᵀ P0⁻¹ N)⁻¹ Nᵀ P0⁻¹`` (the P0⁻¹-orthogonal projection on the null
      space) of the mean initial error ``e0`` (``−x̄(0)`` when x̂(0) = 0): the part of the
      initial error no measurement removes.

    Components that are zero in theory (a state off the null space) are returned as exact
    zeros. ``LinAlgError`` if P(0) is singular.
    """
    N = np.asarray(null_basis, dtype=float)
    n = N.shape[0]
    if N.ndim != 2 or N.shape[1] == 0:
        return np.zeros(n), np.zeros(n)
    P0 = np.asarray(P0, dtype=float)
    P0iN = np.linalg.solve(P0, N)                    # P0⁻¹ N
    M = N.T @ P0iN
    P_inf = N @ np.linalg.solve(M, N.T)
    e_inf = N @ np.linalg.solve(M, P0iN.T @ np.asarray(e0, dtype=float))
    floor = np.sqrt(np.clip(np.diag(P_inf), 0.0, None))
    sig0 = np.sqrt(np.clip(np.diag(P0), 0.0, None))
    tiny = floor <= 1e-9 * np.where(sig0 > 0, sig0, 1.0)
    return np.where(tiny, 0.0, floor), np.where(tiny, 0.0, e_inf)


def observable_directions(null_parts: np.ndarray, tol: float = 1e-9) -> list[np.ndarray]:
    """Unit 3-vectors orthogonal to every row of ``null_parts`` (k, 3): the directions of a
    3-component error (e.g. the bias resolved in NED) that no unobservable vector touches."""
    B = np.asarray(null_parts, dtype=float).reshape(-1, 3)
    scale = float(np.abs(B).max()) if B.size else 0.0
    if scale == 0.0:
        return [np.eye(3)[i] for i in range(3)]
    _, s, vt = np.linalg.svd(B / scale)
    r = int(np.sum(s > tol))
    return [vt[i] for i in range(r, 3)]


def scenario_null_space(scenario) -> tuple[np.ndarray, list[str]]:
    """SI basis (n, k) of the unobservable subspace of a scenario's own aiding (velocity, or
    velocity + magnetometer) at its true attitude, and the relations in words."""
    # the null space does not depend on the horizon of the Riccati table: one output step skips
    # the 25 Hz recursion (≈ 2 s for 600 s) and gives the same basis
    step = 1.0 / scenario.ins.output_rate_hz
    quick = scenario.model_copy(update={"observability": scenario.observability.model_copy(
        update={"horizon_s": step})})
    rep = observability(quick)
    # a turntable profile (motion.kind: positions) is judged on the null space of all its positions
    case = rep.multi if is_moving(scenario) and rep.multi is not None else rep.cases[-1]
    n = len(case.states)
    U = np.stack([v.si for v in case.null], axis=1) if case.null else np.zeros((n, 0))
    return U, [v.relation or v.words for v in case.null]


def final_consistency(an: Analysis) -> tuple[dict | None, dict | None, dict | None]:
    """Full-covariance consistency at the last record from ``runs/P_post_final`` (:attr:`Analysis.final`):

    * ``subspaces`` — the error split into the observable and unobservable subspaces of the
      file's own scenario (:func:`scenario_null_space`); with U the null basis, the observable
      functionals are the rows a with aᵀU = 0 (``observable``) and those with, in addition, no
      velocity component (``observable_without_velocity``: the states of :func:`honest_groups`);
      the unobservable ones are Ũᵀ S⁻¹ with Ũ = S⁻¹U orthonormalised, S = √diag P(0). Per run
      ``NEES = (A e)ᵀ (A P Aᵀ)⁻¹ (A e)`` (:func:`functional_nees`), averaged over the runs;
    * ``limits`` — the floor σ∞ and the mean-error limit e∞ of :func:`null_space_limits` with
      the file's P(0) and e0 = −(mean true state at record 0);
    * ``anees_without_velocity`` — the ANEES of the honest groups' states with their full
      covariance block.

    Bands use :attr:`Analysis.truth_draws` independent draws (one for fixed truth). None for
    files without ``runs/P_post_final`` (or with non-finite final values); what could not be
    read (:attr:`Analysis.final_error`, :class:`insalign.analysis.results.FinalRecord`) is raised.
    """
    if an.final_error is not None:
        raise an.final_error
    fin = an.final
    if fin is None:
        return None, None, None
    layout = an.layout
    n, draws = layout.n, an.truth_draws
    e, P = fin.err, fin.P
    honest = group_indices(layout, honest_groups(layout))
    sel = np.eye(n)[honest]
    nv = anees_block(functional_nees(e, P, sel), honest.size, draws)
    nv.update({"groups": [g.name for g in honest_groups(layout)], "states": [layout.names[i] for i in honest],
               "method": "full covariance block at the last record (runs/P_post_final)"})
    hist = an.post.anees_hidden
    if hist is not None:                 # the same NEES recorded at every record (runs/nees_hidden_post)
        post = an.post
        nv["method"] = ("full covariance block, every record (runs/nees_hidden_post); the last record equals "
                        "the block of runs/P_post_final")
        nv["mean"] = finite_or_none(np.mean(hist[post.first_record:]))
        nv["fraction_in_band"] = finite_or_none(post.band_shares(hist, honest.size, draws=draws)[1])
        nv["fraction_in_band_independent_runs"] = finite_or_none(post.band_shares(hist, honest.size)[1])
    if fin.config_error is not None:
        raise fin.config_error
    scenario = scenario_from_dict(yaml.safe_load(fin.config_yaml))
    U, words = scenario_null_space(scenario)
    if fin.P0_error is not None:
        raise fin.P0_error
    P0 = fin.P0
    s = np.sqrt(np.diag(P0))
    Ut = U / s[:, None]
    k = U.shape[1]
    sub = {"null_space_dimension": k, "unobservable_words": words}

    def complement(B: np.ndarray, m: int) -> np.ndarray:
        """Orthonormal basis (m, m − rank B) of the vectors orthogonal to the columns of B (m, k)."""
        if B.shape[1] == 0:
            return np.eye(m)
        u, sv, _ = np.linalg.svd(B, full_matrices=True)
        r = int(np.sum(sv > 1e-9 * sv.max()))
        return u[:, r:]

    W = complement(Ut, n)                          # whitened observable directions
    Wh = np.zeros((n, 0))                          # … and those without a velocity component
    if honest.size:
        Ch = complement(Ut[honest], honest.size)
        Wh = np.zeros((n, Ch.shape[1]))
        Wh[honest] = Ch
    Qu = np.linalg.qr(Ut)[0] if k else np.zeros((n, 0))
    for label, B in (("observable", W), ("observable_without_velocity", Wh), ("unobservable", Qu)):
        if B.shape[1] == 0:
            continue
        sub[label] = anees_block(functional_nees(e, P, B.T / s[None, :]), B.shape[1], draws)
    e0 = -np.asarray(an.moments["truth_mean"][0], dtype=float)
    floor, e_inf = null_space_limits(U, P0, e0)
    limits = {"null_space_dimension": k,
              "sigma_floor": dict(zip(layout.names, map(float, floor), strict=True)),
              "mean_error_limit": dict(zip(layout.names, map(float, e_inf), strict=True)),
              "note": "t → ∞ without process noise: σ∞² = diag N (Nᵀ P0⁻¹ N)⁻¹ Nᵀ, "
                      "e∞ = N (Nᵀ P0⁻¹ N)⁻¹ Nᵀ P0⁻¹ e0, e0 = −mean true state at record 0"}
    return sub, limits, nv


def final_parts(an: Analysis) -> dict:
    """:func:`final_consistency` as the summary holds it: ``subspaces``, ``limits``,
    ``anees_without_velocity``; a file whose scenario or final record cannot be judged gives
    ``{"subspaces": {"error": …}}`` instead of an exception."""
    out = {}
    try:
        out["subspaces"], out["limits"], out["anees_without_velocity"] = final_consistency(an)
    except Exception as err:  # noqa: BLE001 - an old or foreign scenario must not break the summary
        out["subspaces"] = {"error": f"{err.__class__.__name__}: {err}"}
    return out


def experiment(an: Analysis, out: dict) -> dict:
    """What kind of experiment a file is and the verdict that applies to it (``summary["experiment"]``).

    Fixed truth: the observable subspace of the honest groups, with the band of one draw; drawn
    truth: the ANEES of the honest groups with the band of N draws. Falls back to the all-state
    ANEES when the file has no final covariance.
    """
    layout = an.layout
    ins = an.config.get("ins", {}) or {}
    flt = an.config.get("filter", {}) or {}
    v_noise = float(ins.get("velocity_noise_mps", 0.0) or 0.0)
    v_sigma = flt.get("velocity_sigma_mps")
    motion = an.config.get("motion", {}) or {}
    honest = honest_groups(layout)
    symbols = ", ".join(g.symbol for g in honest)
    sub = out.get("subspaces") or {}
    headline = None
    if an.truth == "fixed" and "observable_without_velocity" in sub:
        headline = {"of": f"observable subspace of {symbols}", "source": "subspaces.observable_without_velocity",
                    **sub["observable_without_velocity"]}
    elif out.get("anees_without_velocity") is not None:
        headline = {"of": f"{symbols}, full covariance", "source": "anees_without_velocity",
                    **{k: v for k, v in out["anees_without_velocity"].items() if k not in ("groups", "states")}}
    else:
        a = out["anees"]
        band = chi2_band(a["n_states"], an.truth_draws)
        headline = {"of": f"all {layout.n} states", "source": "anees", "dimension": a["n_states"],
                    "anees": a["final"], "draws": an.truth_draws, "band95": list(band),
                    "verdict": band_verdict(a["final"] if a["final"] is not None else math.nan, band)}
    return {
        "truth": an.truth, "truth_from": an.truth_from, "truth_draws": an.truth_draws,
        "per_state_verdicts_apply": an.truth == "drawn",
        "honest_groups": [g.name for g in honest], "honest_symbols": symbols,
        "velocity_noise_mps": v_noise, "velocity_sigma_mps": v_sigma,
        "velocity_pessimistic_by_construction": bool(v_sigma is not None and v_noise < float(v_sigma)),
        # a swaying or rocking base: R also holds the velocity of the base's centre, not a state
        "base_moves": bool(motion.get("sway") or motion.get("disturbance")),
        "verdict": headline,
    }


def summarize(an: Analysis) -> dict:
    """The summary as plain data (SI units; NaN → None), the same content as the table."""
    extra = final_parts(an)
    layout = an.layout
    n_all = layout.n
    N = an.n_runs
    m = an.moments
    post = an.post
    mean, std, sig = m["error_post_mean"][-1], m["error_post_std"][-1], m["sigma_post_mean"][-1]
    rho = np.sqrt(post.nees_states[-1])
    inside = post.inside_fraction
    verdict = verdicts(rho, inside, N, post.k_sigma)
    lo1, hi1 = chi2_band(1, N)
    rlo, rhi = rms_ratio_band(N)
    states = []
    for i, name in enumerate(layout.names):
        grp = layout.group_of(i)
        states.append({
            "state": name, "group": grp.name, "unit": grp.si_unit,
            "final_mean_error": finite_or_none(mean[i]),
            "final_std_across_runs": finite_or_none(std[i]),
            "final_sigma_post_mean": finite_or_none(sig[i]),
            "spread_ratio": finite_or_none(std[i] / sig[i]),
            "rms_ratio": finite_or_none(rho[i]),
            "mean_within_3sigma_sqrtN": bool(abs(mean[i]) <= 3.0 * sig[i] / math.sqrt(N)),
            "inside_3sigma_fraction": finite_or_none(inside[i]),
            "nees_fraction_in_band": finite_or_none(post.fraction_in_band(post.nees_states[:, i], 1)),
            "verdict": verdict[i],
        })
    groups = {}
    for name, sl in layout.slices:
        vals = post.anees_group(sl)
        n_g = sl.stop - sl.start
        lo, hi = chi2_band(n_g, N)
        below, _inside, above = post.band_shares(vals, n_g)
        groups[name] = {"n_states": n_g, "band95": [lo, hi], "final": finite_or_none(vals[-1]),
                        "mean": finite_or_none(np.mean(vals[post.first_record:])),
                        "fraction_in_band": finite_or_none(post.fraction_in_band(vals, n_g)),
                        "fraction_below_band": finite_or_none(below), "fraction_above_band": finite_or_none(above)}
    lo, hi = chi2_band(n_all, N)
    diag = {"n_states": n_all, "method": "diagonal: sum of (e/sigma)^2", "band95": [lo, hi],
            "final": finite_or_none(post.anees[-1]), "mean": finite_or_none(np.mean(post.anees[post.first_record:])),
            "fraction_in_band": finite_or_none(post.fraction_in_band(post.anees, n_all))}
    if post.anees_full is not None:
        a = post.anees_full
        anees = {"n_states": n_all, "method": "full covariance: e^T P^-1 e (runs/nees_post)",
                 "band95": [lo, hi], "final": finite_or_none(a[-1]),
                 "mean": finite_or_none(np.mean(a[post.first_record:])),
                 "fraction_in_band": finite_or_none(post.fraction_in_band(a, n_all))}
    else:
        anees = diag
    out = {
        "file": an.path, "name": an.attrs["name"], "filter_kind": an.attrs["filter_kind"],
        "magnetometer": an.attrs["magnetometer"], "runs_planned": an.runs_planned, "runs_used": N,
        "partial": an.partial, "t_final_s": finite_or_none(an.time_s[-1]), "records": int(an.time_s.size),
        "state_groups": list(layout.group_names),
        "units": {**{g.name: g.si_unit for g in layout.groups}, "time": "s", "ratios, fractions, NEES": "1"},
        "nees_note": ("per-state and per-group NEES from sqrt(diag P) only: sum of (e/sigma)^2; equals the "
                      "true NEES only for diagonal P" + (f"; the {n_all}-state anees uses the stored full-P NEES"
                                                          if post.anees_full is not None else "")),
        "anees": anees,
        "anees_diagonal": diag,
        "anees_without_velocity": extra.get("anees_without_velocity"),
        "groups": groups,
        "states": states,
        "rule": {
            "inside_3sigma_expected": gaussian_fraction(post.k_sigma),
            "inside_3sigma_min": containment_threshold(N, post.k_sigma),
            "rms_ratio_band99": [rlo, rhi],
            "nees_state_band95": [lo1, hi1],
            "containment_records": f"{post.first_record}..{an.time_s.size - 1} (record 0 is P(0))",
            "verdict": "optimistic if rms_ratio > band or inside_3sigma < min; pessimistic if rms_ratio < band; "
                       "else consistent (rms_ratio = RMS over runs of e/sigma at the final record)",
        },
    }
    if an.psi_ss is not None:
        out["psi_steady_state_rad"] = [float(v) for v in an.psi_ss]
    sub = extra.get("subspaces")
    if sub is not None:
        out["subspaces"] = sub
    if extra.get("limits") is not None:
        out["limits"] = extra["limits"]
    if an.psi_ss is not None and an.truth == "fixed":
        psl = layout.slice("misalignment")
        lim = (extra.get("limits") or {}).get("mean_error_limit")
        names = layout.names[psl]
        out["psi_offset"] = {
            "states": list(names),
            "final_mean_error": [finite_or_none(v) for v in mean[psl]],
            "minus_psi_ss": [-float(v) for v in an.psi_ss],
            "mean_error_limit": None if lim is None else [lim[n] for n in names],
        }
    out["experiment"] = experiment(an, out)
    return out


def summary_layout(summary: dict) -> StateLayout:
    """The state layout a summary was made with (its ``state_groups``)."""
    return layout_named(summary["state_groups"]) if "state_groups" in summary else LAYOUT


def consistency_datasets(an: Analysis) -> dict[str, np.ndarray]:
    """The arrays ``align summary --write`` stores in ``stats/consistency`` (in this order):
    per-state and all-state diagonal ANEES of the posterior (K, n) and (K,), per group (K, groups),
    the ±3σ containment per state (n,) and the full-covariance ANEES (K,) when the file has it."""
    post = an.post
    out = {"nees_states_post": post.nees_states, "anees_post": post.anees,
           "anees_post_groups": np.stack([post.anees_group(sl) for _, sl in an.layout.slices], axis=1),
           "inside_3sigma_fraction": post.inside_fraction}
    if post.anees_full is not None:
        out["anees_post_full"] = post.anees_full
    return out


def final_rows(f) -> list[dict]:
    """Per state at the last record: mean error, its spread across runs, mean posterior σ (SI)."""
    g = f["stats"]
    mean, std, sig = g["error_post_mean"][-1], g["error_post_std"][-1], g["sigma_post_mean"][-1]
    return [{"state": name, "mean": float(mean[i]), "std": float(std[i]),
             "sigma": float(sig[i])} for i, name in enumerate(file_layout(f).names)]
