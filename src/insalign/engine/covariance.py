"""Covariance analysis: the filter's Riccati recursion alone, with no simulation.

The recursion is the engine's, step for step (:func:`insalign.engine.batch.run_batch`): the same
P(0) (``plan.P0``: diagonal, or joint from the TRIAD map), Q_d per 25 Hz step (diag(σ_q²), or
the IMU spec's Van Loan Q_d), Φ from :class:`insalign.physics.error_model.Discretisation` (with the
Gauss–Markov sensor states of ``bias_model: gauss_markov``),
H and R from :class:`insalign.physics.measurements.Aiding`, and
:func:`insalign.filter.kalman.predict` / :func:`insalign.filter.kalman.update` (Joseph form). The only
difference is the linearisation point: the engine builds Φ at the INS attitude D_p,INS,k−1^b,
this module at the **true** attitude D_t^b (or at a schedule of true attitudes for a
multi-position analysis). With a perfect INS (no sensor errors, ψ0 = 0) the two coincide and so
do the σ histories; otherwise they differ by the effect of a ~0.1° linearisation error.

P does not depend on the measurements, so this is the σ envelope of a Monte Carlo run computed in
about a second. LKF and EKF have the same P here (the reset does not change P).

Files follow ``docs/results-schema.md`` with root attribute ``mode="covariance"``,
``runs_planned = runs_done = 0``, ``stats/sigma_prior_mean`` and ``stats/sigma_post_mean`` (the σ
histories), ``stats/P_post_final`` (the final n×n posterior covariance) and no ``runs/``
group. See ``docs/observability.md``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import yaml

from insalign.core.files import atomic_write
from insalign.core.rotations import skew
from insalign.core.states import ACCEL_K2, GYRO_MISALIGNMENT, layout_for, layout_from_names
from insalign.core.text import print_table as print_rich_table
from insalign.filter import kalman
from insalign.filter import riccati as rc
from insalign.io.dims import label_results
from insalign.io.store import write_header
from insalign.physics.base_motion import nominal_motion
from insalign.physics.error_model import Discretisation
from insalign.physics.measurements import Aiding
from insalign.scenario.config import ConfigError, Scenario, scenario_from_dict
from insalign.scenario.plan import Plan, make_plan

#: ``mode`` attribute of a covariance-analysis results file.
MODE = "covariance"


@dataclass
class CovarianceHistory:
    """σ histories of the Riccati recursion, SI, shape (K, n); record j is step j·record_every."""

    time_s: np.ndarray
    sigma_prior: np.ndarray
    sigma_post: np.ndarray
    P_post_final: np.ndarray
    #: kfstat-style share of the final variance of state i that comes from P(0)_jj, (n, n) (or None)
    p0_share: np.ndarray | None = None


def riccati(plan: Plan, schedule: Sequence[tuple[np.ndarray, int]] | None = None, *,
            record_every: int | None = None, track_p0: bool = False) -> CovarianceHistory:
    """Run the filter's covariance recursion.

    Parameters
    ----------
    plan : Plan
    schedule : sequence of (C_ned_from_body, n_steps[, f_body, w_body]), optional
        Linearisation attitude(s) and how many 25 Hz steps each is held (piece-wise constant
        system). Default: the true attitude over the run (:meth:`Plan.linearisation_schedule`:
        one piece when static, the dwells and each slew step of a motion profile).
    record_every : int, optional
        Default ``plan.record_every``.
    track_p0 : bool
        Also compute the share of each final variance due to the initial uncertainty of each
        state (the "error distribution" of Yan's PSINS ``kfstat``): with ``A = Π (I − K H) Φ``,
        ``share[i, j] = A_ij (A P0)_ij / P_ii`` (``= A_ij² P0_jj / P_ii`` for a diagonal P(0)).
    """
    own = schedule is None
    if schedule is None:
        schedule = plan.linearisation_schedule()
    every = plan.record_every if record_every is None else int(record_every)
    if every < 1:
        raise ConfigError(f"record_every must be ≥ 1 (got {every})")
    total = int(sum(int(piece[1]) for piece in schedule))
    n_x = plan.layout.n
    aiding = Aiding.of(plan.aiding_spec)
    H, R = aiding.H, aiding.R
    Qd = plan.process_noise if plan.general_process_model else plan.qd_sigma ** 2
    if plan.layout.centre_axes:                 # the centre oscillators' Q_d blocks (centre_motion)
        Qd = (Qd if np.ndim(Qd) == 2 else np.diag(Qd)) + Discretisation.build(
            plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, plan.layout,
            **plan.centre_oscillators).centre_process_noise()
    P0 = np.asarray(plan.P0, float)
    P = P0[None].copy()
    x = np.zeros((1, n_x))
    nu = np.zeros((1, plan.n_meas))
    K = total // every + 1
    prior = np.empty((K, n_x))
    post = np.empty((K, n_x))
    prior[0] = post[0] = kalman.sigmas(P)[0]
    A = np.eye(n_x) if track_p0 else None
    K_f, K_u = moving_base_terms(plan, total) if own and plan.moving_base_model else (None, None)
    H0 = H
    k = 0
    for (Phi0, n), piece in zip(transitions(plan, schedule), schedule, strict=True):
        Phi = Phi0[None]
        for _ in range(n):
            k += 1
            if aiding.varies:               # H at the piece's attitude, rows without a measurement zero
                H = aiding.H_at(np.asarray(piece[0], float), k)
            if K_f is not None:                    # the sensed f in Φ's [f×], H's −[u×] (centre_motion)
                Phi = Phi0[None].copy()
                Phi[0, 0:3] += K_f[k - 1] @ Phi0[3:6]
                H = (H if aiding.varies else H0).copy()
                H[..., 0:3, 3:6] += K_u[k - 1]
            x, P = kalman.predict(x, P, Phi, Qd)
            P_prior = P
            rec = k % every == 0
            if rec:
                prior[k // every] = kalman.sigmas(P)[0]
            x, P, S = kalman.update(x, P, nu, H, R)
            if rec:
                post[k // every] = kalman.sigmas(P)[0]
            if track_p0:
                gain = np.linalg.solve(S[0], H @ P_prior[0]).T           # K = P⁻ Hᵀ S⁻¹
                A = (np.eye(n_x) - gain @ H) @ Phi[0] @ A
    share = None
    if track_p0:
        share = A * (A @ P0) / np.diag(P[0])[:, None]
    return CovarianceHistory(time_s=np.arange(K) * every * plan.step_dt_s, sigma_prior=prior,
                             sigma_post=post, P_post_final=P[0].copy(), p0_share=share)


def moving_base_terms(plan: Plan, total: int) -> tuple[np.ndarray, np.ndarray]:
    """Along the nominal motion (phases zero, what :func:`riccati` linearises along), per step
    k = 1 … total: ``K_f = [(f^n + g)×] T`` at the step's middle and ``K_u = −[u×]``,
    ``u = D (ω_nb × r)`` at its end (the filter's per-step terms, :mod:`insalign.physics.centre_motion`),
    each (total, 3, 3)."""
    site = plan.imu_site
    motion = nominal_motion(plan.base_motion, site.euler_mean_rad, plan.earth_rate_ned_rps, plan.gravity_ned)
    T = plan.step_dt_s
    k = np.arange(1, total + 1, dtype=float)
    _, _, _, vel, acc = motion.kinematics((k - 0.5) * T)
    d = acc[0] + 2.0 * np.cross(plan.earth_rate_ned_rps, vel[0])          # f^n + g = p̈ + 2Ω × ṗ
    C, w, _, _, _ = motion.kinematics(k * T)
    u = (C[0] @ np.cross(w[0], motion.r)[..., None])[..., 0]
    return skew(d * T), skew(-u)


def transitions(plan: Plan, schedule: Sequence[tuple] | None = None) -> list[tuple[np.ndarray, int]]:
    """Φ (n, n) of each piece of ``schedule`` (default: the plan's true-attitude schedule) and its
    step count: the linearisation of :func:`riccati`, built once per piece."""
    if schedule is None:
        schedule = plan.linearisation_schedule()
    disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s, plan.layout,
                                bias_rate_rps=plan.bias_rate_rps,
                                **plan.centre_oscillators)
    out = []
    for piece in schedule:
        C, n = np.asarray(piece[0], float), int(piece[1])
        # scale-factor states: the sensed specific force and rate of the piece (default: at rest)
        f_b, w_b = (piece[2], piece[3]) if len(piece) > 2 else (None, None)
        if f_b is None:
            f_b, w_b = C.T @ -plan.gravity_ned, C.T @ plan.earth_rate_ned_rps
        Phi = disc.transition(C[None], None, np.asarray(f_b, float)[None], np.asarray(w_b, float)[None])
        out.append((Phi[0], n))
    return out


def sigma_history(plan: Plan, states: slice, schedule: Sequence[tuple] | None = None, *,
                  backend: str = "compiled") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Posterior σ of the states ``states`` (a contiguous slice of the layout, SI) at **every**
    step of the recursion of :func:`riccati` (the same P(0), Φ, Q_d, H, R), compiled
    (:func:`insalign.filter.riccati.riccati_steps`) or by its plain twin (``backend="reference"``).

    Returns ``time_s`` (K,) (step k at k·Δt after the TRIAD window; row 0 is P(0)),
    ``sigma`` (K, len(states)) and the final posterior P (n, n).
    """
    steps = rc.riccati_steps if backend == "compiled" else rc.riccati_steps_numpy
    pieces = transitions(plan, schedule)
    total = sum(n for _, n in pieces)
    aiding = Aiding.of(plan.aiding_spec)
    H, R = np.ascontiguousarray(aiding.H), np.ascontiguousarray(aiding.R, dtype=float)
    Qd = np.ascontiguousarray(plan.process_noise if plan.general_process_model else np.diag(plan.qd_sigma ** 2))
    P = np.array(plan.P0, float)
    first, stop, _ = states.indices(plan.layout.n)
    sig = np.empty((total + 1, stop - first))
    sig[0] = np.sqrt(np.diag(P))[first:stop]
    k = 1
    for Phi, n in pieces:
        steps(P, np.ascontiguousarray(Phi), Qd, H, R, n, first, sig[k:k + n])
        k += n
    return np.arange(total + 1) * plan.step_dt_s, sig, P


# --------------------------------------------------------------------------------------------- files

def write_covariance_file(target: str | Path, plan: Plan, hist: CovarianceHistory,
                          extra_attrs: dict | None = None) -> Path:
    """Write ``hist`` in the results layout (``mode="covariance"``), atomically via ``.partial``."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(target) as tmp, h5py.File(tmp, "w") as f:
        write_header(f, plan, runs_planned=0, mode=MODE, runs_done=0,
                     linearisation="true attitude D_t^b", **(extra_attrs or {}))
        f["time_s"] = hist.time_s
        g = f.create_group("stats")
        g.attrs["n_runs"] = 0
        g["sigma_prior_mean"] = hist.sigma_prior
        g["sigma_post_mean"] = hist.sigma_post
        g["P_post_final"] = hist.P_post_final
        label_results(f)
    return target


# --------------------------------------------------------------------------------------------- sweep

def _split_top_level(text: str) -> list[str]:
    """Split on commas outside brackets: ``"0.1,[1,1,5],2"`` → ``["0.1", "[1,1,5]", "2"]``."""
    parts, depth, cur = [], 0, []
    for ch in text:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
            if depth < 0:
                raise ConfigError(f"--sweep: unbalanced '{ch}' in {text!r}")
        if ch == "," and depth == 0:
            parts.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    if depth != 0:
        raise ConfigError(f"--sweep: unbalanced brackets in {text!r}")
    parts.append("".join(cur).strip())
    return parts


def parse_sweep(text: str) -> tuple[str, list[tuple[str, object]]]:
    """``"filter.p0.misalignment_deg=0.1,1,5"`` → ``(key, [("0.1", 0.1), ("1", 1), ("5", 5)])``.

    A value may be a YAML list in brackets (``=[0.1,0.1,1],[1,1,5]``).
    """
    if "=" not in text:
        raise ConfigError(f"--sweep {text}: expected KEY=V1,V2,...")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"--sweep {text}: empty key")
    values = []
    for part in _split_top_level(raw):
        if not part:
            raise ConfigError(f"--sweep {text}: empty value in the list")
        try:
            values.append((part, yaml.safe_load(part)))
        except yaml.YAMLError:
            raise ConfigError(f"--sweep {text}: value {part!r} is not valid YAML") from None
    return key, values


def value_tag(raw: str) -> str:
    """File-name-safe text of a sweep value: ``"[0.1, 0.1, 1]"`` → ``"0.1_0.1_1"``."""
    tag = re.sub(r"[^A-Za-z0-9.+\-]+", "_", raw).strip("_")
    return tag or "value"


def sweep_paths(out: Path, key: str, raws: Sequence[str]) -> list[Path]:
    """One file per value, named after the key's last part and the value: ``<stem>_<leaf>_<value><suffix>``."""
    leaf = key.split(".")[-1]
    suffix = out.suffix or ".h5"
    paths = [out.with_name(f"{out.stem}_{leaf}_{value_tag(r)}{suffix}") for r in raws]
    if len(set(paths)) != len(paths):
        raise ConfigError(f"--sweep {key}: two values give the same file name ({', '.join(map(str, raws))})")
    return paths


def default_output(scenario: Scenario) -> Path:
    """``output.path`` with ``.cov`` before the suffix: ``results/default.h5`` → ``results/default.cov.h5``."""
    p = Path(scenario.output.path)
    return p.with_name(f"{p.stem}.cov{p.suffix or '.h5'}")


@dataclass
class CovarianceCase:
    path: Path
    scenario: Scenario
    label: str | None
    history: CovarianceHistory | None = None


def plan_cases(scenario: Scenario, out: Path | None = None, sweep: str | None = None) -> list[CovarianceCase]:
    """The files to write: one, or one per ``--sweep`` value (each value validated here)."""
    out = Path(out) if out is not None else default_output(scenario)
    if sweep is None:
        return [CovarianceCase(out, scenario, None)]
    key, values = parse_sweep(sweep)
    paths = sweep_paths(out, key, [r for r, _ in values])
    base = yaml.safe_load(scenario.to_yaml())       # the validated scenario, keys as in a file
    cases = []
    for (raw, val), path in zip(values, paths, strict=True):
        sc = scenario_from_dict(base, {key: val}, source=f"--sweep {key}={raw}")
        cases.append(CovarianceCase(path, sc, f"{key}={raw}"))
    return cases


def run_cases(cases: Sequence[CovarianceCase], written: list[Path] | None = None) -> list[CovarianceCase]:
    """Compute every case, then write them (targets already checked by the caller).

    Parameters
    ----------
    cases : sequence of CovarianceCase
        The cases of :func:`plan_cases`.
    written : list of Path, optional
        Filled with each file once it is in place, so that a caller stopped by a signal can say
        exactly which files it replaced: all computing happens first (an interrupt there writes
        nothing), then the files are written one by one, each atomically.
    """
    plans = []
    for c in cases:
        plans.append(make_plan(c.scenario))
        c.history = riccati(plans[-1])
    for c, plan in zip(cases, plans, strict=True):
        extra = {"sweep": c.label} if c.label else {}
        write_covariance_file(c.path, plan, c.history, extra)
        if written is not None:
            written.append(Path(c.path))
    return cases


# --------------------------------------------------------------------------------------------- table

def print_table(cases: Sequence[CovarianceCase]) -> None:
    """Final posterior σ per state: σ(0), σ(T) and their ratio, or one σ(T) column per sweep value."""
    from rich.table import Table

    t_end = float(cases[0].history.time_s[-1])
    sweep = cases[0].label is not None
    table = Table(title=f"covariance analysis: posterior σ at t = {t_end:g} s (linearised at the true attitude)")
    table.add_column("state")
    if sweep:
        key = cases[0].label.split("=", 1)[0]
        for c in cases:
            table.add_column(c.label.split("=", 1)[1], justify="right")
        table.caption = f"one column per value of {key}"
    else:
        for col in ("σ(0)", "σ(T)", "σ(T)/σ(0)"):
            table.add_column(col, justify="right")
    table.add_column("unit")
    layout = max((layout_for(c.scenario.filter.second_order, c.scenario.filter.estimate_scale_factors,
                             c.scenario.filter.bias_model == "turn_on_plus_instability",
                             c.scenario.filter.estimate_misalignment, c.scenario.filter.estimate_k2)
                  for c in cases), key=lambda lay: lay.n)
    for g in layout.groups:
        label, k = g.display_unit, g.display_factor
        for i in range(layout.n)[layout.slice(g)]:
            if sweep:
                cells = [f"{c.history.sigma_post[-1, i] * k:.4g}" if i < c.history.sigma_post.shape[1] else "—"
                         for c in cases]
            else:
                h = cases[0].history
                s0, s1 = h.sigma_post[0, i], h.sigma_post[-1, i]
                cells = [f"{s0 * k:.4g}", f"{s1 * k:.4g}", f"{s1 / s0:.3g}"]
            table.add_row(layout.labels[i], *cells, label)
    print_rich_table(table)
    if not sweep:
        line = calibration_verdict(layout, cases[0].history)
        if line:
            print(line)


#: σ(T)/σ(0) above which a calibration term is "not calibrated by this sequence" (issue 35)
NOT_CALIBRATED_RATIO = 0.5


def calibration_verdict(layout, history: CovarianceHistory) -> str | None:
    """One line naming the fed-back sensor terms a sequence leaves with σ(T)/σ(0) >
    :data:`NOT_CALIBRATED_RATIO` (layouts with misalignment or k₂ states; None otherwise)."""
    if not (layout.has(GYRO_MISALIGNMENT) or layout.has(ACCEL_K2)):
        return None
    cal = [i for i in layout.calibration_states if layout.group_of(i).name not in ("accel_bias", "gyro_drift")]
    ratio = history.sigma_post[-1] / history.sigma_post[0]
    bad = [f"{layout.labels[i]} {ratio[i]:.2f}" for i in cal if ratio[i] > NOT_CALIBRATED_RATIO]
    if not bad:
        return (f"every scale factor, misalignment and k₂ calibrated by this sequence "
                f"(σ(T)/σ(0) ≤ {NOT_CALIBRATED_RATIO:g})")
    return f"not calibrated by this sequence (σ(T)/σ(0) > {NOT_CALIBRATED_RATIO:g}): " + ", ".join(bad)


def print_final_sigma(f) -> None:
    """`align summary` of a covariance file: σ(0), σ(T) and their ratio per state."""
    from rich.table import Table

    post = f["stats/sigma_post_mean"]
    s0, s1 = post[0], post[-1]
    table = Table(title=f"{f.attrs['name']} (covariance only): posterior σ at t = {float(f['time_s'][-1]):g} s")
    for col in ("state", "σ(0)", "σ(T)", "σ(T)/σ(0)", "unit"):
        table.add_column(col, justify="left" if col == "state" else "right")
    layout = layout_from_names(f.attrs["state_names"])
    for g in layout.groups:
        label, k = g.display_unit, g.display_factor
        for i in range(layout.n)[layout.slice(g)]:
            table.add_row(layout.labels[i], f"{s0[i] * k:.4g}", f"{s1[i] * k:.4g}", f"{s1[i] / s0[i]:.3g}", label)
    print_rich_table(table)
