"""Statistics of Monte Carlo errors across runs (shared by the store, ``align summary`` and ``align plot``).

Definitions (``docs/plots-and-statistics.md``): for run r, record k and state i the
normalised squared error is ``q = (e_rki / σ_rki)²`` with ``e = x̂ − x`` and ``σ = √P_ii``.
The results file stores only ``√diag P``, so every NEES here is the *diagonal* NEES
``Σ_i q`` over the states of a group — equal to the true ``eᵀ P⁻¹ e`` only when P is diagonal.
ANEES is its mean over the N finished runs; under the filter's own hypothesis
``N · ANEES ~ χ²(N · n)`` (Bar-Shalom, Li & Kirubarajan §5.4).

Everything is computed in SI from the finished runs (``runs/done``), reading the run datasets
in time blocks bounded by :data:`READ_BUDGET_BYTES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .schema import STATS_MOMENTS, STATS_STATE_MOMENTS
from .states import BIAS, DRIFT, LAYOUT, MISALIGNMENT, N_STATES, SENSOR, STATE_NAMES


def across_run_moments(block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample standard deviation (ddof = 1; 0 for one run) over the leading run axis."""
    n = block.shape[0]
    if n == 0:
        nan = np.full(block.shape[1:], np.nan)
        return nan, nan
    mean = block.mean(axis=0)
    std = block.std(axis=0, ddof=1) if n > 1 else np.zeros(block.shape[1:])
    return mean, std


#: Memory bound for one block of run data read from a results file (all arrays of a block).
READ_BUDGET_BYTES = 64 * 2**20
#: Confidence of the ANEES / NEES bands shown in plots and tables (two-sided).
ANEES_LEVEL = 0.95
#: Confidence of the per-state spread test used by the verdict (two-sided).
VERDICT_LEVEL = 0.99
#: Containment multiple: the ±kσ envelope that should hold practically all error samples.
K_SIGMA = 3.0


# ---------------------------------------------------------------------------------------------
# Formulas
# ---------------------------------------------------------------------------------------------

def normalised_squares(err: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``(e / σ)²`` elementwise (the per-state NEES, n = 1)."""
    return np.square(np.asarray(err, dtype=float) / np.asarray(sigma, dtype=float))


def nees_diag(err: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Diagonal NEES ``Σ_i (e_i/σ_i)²`` over the last axis (true NEES only for diagonal P)."""
    return normalised_squares(err, sigma).sum(axis=-1)


def anees_diag(err: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """ANEES: the diagonal NEES averaged over the leading run axis; arrays (N, ..., n)."""
    return nees_diag(err, sigma).mean(axis=0)


def chi2_band(n_states: int, n_runs: int, level: float = ANEES_LEVEL) -> tuple[float, float]:
    """Two-sided ``level`` band of ANEES for N runs of an n-state NEES: ``N·ANEES ~ χ²(N·n)``."""
    from scipy.stats import chi2

    if n_runs < 1 or n_states < 1:
        return math.nan, math.nan
    a = (1.0 - level) / 2.0
    dof = n_runs * n_states
    return float(chi2.ppf(a, dof) / n_runs), float(chi2.ppf(1.0 - a, dof) / n_runs)


def rms_ratio_band(n_runs: int, level: float = VERDICT_LEVEL) -> tuple[float, float]:
    """Band of ``ρ = RMS_r(e/σ)`` for N runs: ``N ρ² ~ χ²(N)`` (the sample variance about the
    filter's claimed mean 0), two-sided ``level``."""
    lo, hi = chi2_band(1, n_runs, level)
    return math.sqrt(lo), math.sqrt(hi)


def gaussian_fraction(k: float = K_SIGMA) -> float:
    """P(|z| ≤ k) for a standard normal z (68.27 / 95.45 / 99.73 % for k = 1 / 2 / 3)."""
    return math.erf(k / math.sqrt(2.0))


def containment_fraction(err: np.ndarray, sigma: np.ndarray, k: float = K_SIGMA) -> np.ndarray:
    """Fraction of samples with ``|e| ≤ kσ``, per state (last axis), over every other axis."""
    inside = np.abs(err) <= k * np.asarray(sigma)
    return inside.reshape(-1, inside.shape[-1]).mean(axis=0)


def containment_threshold(n_runs: int, k: float = K_SIGMA) -> float:
    """Lowest containment fraction still called consistent: ``p − 3 √(p(1−p)/N)``.

    Samples of one run are strongly correlated in time, so a run counts as one independent
    sample (conservative); p is the Gaussian fraction inside ±kσ.
    """
    p = gaussian_fraction(k)
    return p - 3.0 * math.sqrt(p * (1.0 - p) / max(1, n_runs))


def verdicts(rms_ratio, inside_fraction, n_runs: int, k: float = K_SIGMA) -> list[str]:
    """Per state: ``"optimistic"``, ``"pessimistic"`` or ``"consistent"``.

    * optimistic — ``ρ > ρ_hi`` (errors larger than σ claims) or containment below
      :func:`containment_threshold`;
    * pessimistic — ``ρ < ρ_lo`` (errors smaller than σ claims);
    * consistent — otherwise.

    ``ρ`` is the RMS over runs of ``e/σ`` at the final record, ``[ρ_lo, ρ_hi]`` its
    :data:`VERDICT_LEVEL` band from :func:`rms_ratio_band`.
    """
    lo, hi = rms_ratio_band(n_runs)
    c_min = containment_threshold(n_runs, k)
    out = []
    for rho, c in zip(np.atleast_1d(rms_ratio), np.atleast_1d(inside_fraction), strict=True):
        if not (np.isfinite(rho) and np.isfinite(c)):
            out.append("undetermined")
        elif rho > hi or c < c_min:
            out.append("optimistic")
        elif rho < lo:
            out.append("pessimistic")
        else:
            out.append("consistent")
    return out


def assess_arrays(err: np.ndarray, sigma: np.ndarray, k: float = K_SIGMA) -> dict:
    """Verdict inputs and verdicts from in-memory histories ``(N, K, n)`` (tests, notebooks).

    Same rule as :func:`summarize`: ρ at the last record, containment over every run and
    record after record 0.
    """
    err, sigma = np.asarray(err, dtype=float), np.asarray(sigma, dtype=float)
    n_runs = err.shape[0]
    first = 1 if err.shape[1] > 1 else 0
    rho = np.sqrt(normalised_squares(err[:, -1], sigma[:, -1]).mean(axis=0))
    inside = containment_fraction(err[:, first:], sigma[:, first:], k)
    return {"rms_ratio": rho, "inside_fraction": inside, "verdict": verdicts(rho, inside, n_runs, k)}


# ---------------------------------------------------------------------------------------------
# Units and theory
# ---------------------------------------------------------------------------------------------

def display_unit(group: str, max_abs_si: float) -> tuple[str, float]:
    """Engineer unit for a group given the largest magnitude shown: (label, SI → display factor).

    Misalignment per :func:`insalign.units.misalignment_unit`; accelerometer bias in mg, or µg
    when everything shown is below 0.1 mg; the other groups in their ``display_unit``
    (:mod:`insalign.states`).
    """
    from . import units

    if group == "misalignment":
        return units.misalignment_unit(max_abs_si if np.isfinite(max_abs_si) else 0.0)
    if group == "accel_bias" and np.isfinite(max_abs_si) and max_abs_si < 0.1 * units.MILLI_G:
        return "µg", 1.0 / units.MICRO_G
    g = LAYOUT.group(group)
    return g.display_unit, g.display_factor


def steady_state_misalignment(site, accel_bias_body=None, gyro_drift_body=None) -> np.ndarray:
    """First-order TRIAD / velocity-only equilibrium misalignment Ψ_ss (rad, NED), shape (3,).

    ``ψ_N = ∇_E/g``, ``ψ_E = −∇_N/g``, ``ψ_D = ε_E/(Ω cos λ) − tan λ · ∇_E/g`` with ∇, ε resolved
    in NED by ``C_ned_from_body = (site/C_body_from_ned)ᵀ``. This is the *true* misalignment
    the INS settles at; along these unobservable directions the estimate stays at its prior
    mean 0, so the mean estimation error ``x̂ − x`` tends to ``−Ψ_ss``.

    ``accel_bias_body`` / ``gyro_drift_body`` (SI, body) default to the scenario's
    ``site/accel_bias_body_mps2`` / ``site/gyro_drift_body_rps``; :func:`analyse` passes the mean
    over runs of the true values at record 0, which equals them unless bias and drift are
    drawn per run (Ψ_ss is linear in ∇, ε, so the line is then that of the mean error).
    """
    g = float(site["gravity_mps2"][()])
    lat = float(site["latitude_rad"][()])
    C_ned_from_body = np.asarray(site["C_body_from_ned"][...]).T
    bias = site["accel_bias_body_mps2"][...] if accel_bias_body is None else accel_bias_body
    drift = site["gyro_drift_body_rps"][...] if gyro_drift_body is None else gyro_drift_body
    bias_ned = C_ned_from_body @ np.asarray(bias, dtype=float)
    drift_ned = C_ned_from_body @ np.asarray(drift, dtype=float)
    omega = float(np.linalg.norm(site["earth_rate_ned_rps"][...]))
    return np.array([bias_ned[1] / g, -bias_ned[0] / g,
                     drift_ned[1] / (omega * math.cos(lat)) - math.tan(lat) * bias_ned[1] / g])


# ---------------------------------------------------------------------------------------------
# Reading a results file
# ---------------------------------------------------------------------------------------------

def _fail(f, what: str):
    from .store import ResultsError

    return ResultsError(f"{getattr(f, 'filename', 'results file')}: {what}")


def finished_runs(f) -> np.ndarray:
    """Indices of the finished, numerically healthy runs (``runs/done`` and not
    ``runs/failed_record``); :class:`ResultsError` if there are none."""
    try:
        done = np.asarray(f["runs/done"][...], dtype=bool)
        if "failed_record" in f["runs"]:
            done &= np.asarray(f["runs/failed_record"][...]) < 0
    except (KeyError, OSError):
        raise _fail(f, "no readable runs/done dataset (not a complete insalign results file?)") from None
    rows = np.flatnonzero(done)
    if rows.size == 0:
        raise _fail(f, "holds no finished runs (runs/done is all false)")
    return rows


def _time_blocks(K: int, n_rows: int, n_arrays: int, budget: int = READ_BUDGET_BYTES):
    per_record = max(1, n_rows) * N_STATES * 8 * max(1, n_arrays)
    tb = max(1, budget // per_record)
    if tb >= 1024:                                   # whole HDF5 chunks along time
        tb -= tb % 1024
    return [(k0, min(K, k0 + tb)) for k0 in range(0, K, tb)]


def _read(f, name: str, k0: int, k1: int, rows: np.ndarray, n_total: int) -> np.ndarray:
    try:
        block = f[name][:, k0:k1]
    except KeyError:
        raise _fail(f, f"missing dataset {name}") from None
    except OSError:
        raise _fail(f, f"cannot read {name} (file truncated or corrupt)") from None
    return block if rows.size == n_total else block[rows]


MOMENT_NAMES = STATS_STATE_MOMENTS


def read_moments(f, rows: np.ndarray | None = None, budget: int = READ_BUDGET_BYTES) -> dict[str, np.ndarray]:
    """Across-run moments (K, n) of the finished runs, SI; names as in ``stats/``.

    Taken from ``stats/`` when it was computed from exactly these runs (``n_runs`` equals the
    number of finished runs), otherwise recomputed from ``runs/`` block by block.
    """
    rows = finished_runs(f) if rows is None else rows
    g = f.get("stats") if hasattr(f, "get") else None
    if g is not None and int(g.attrs.get("n_runs", -1)) == rows.size and all(n in g for n in MOMENT_NAMES):
        try:
            return {n: np.asarray(g[n][...]) for n in MOMENT_NAMES}
        except OSError:
            raise _fail(f, "cannot read stats/ (file truncated or corrupt)") from None
    K = f["time_s"].shape[0]
    N = f["runs/done"].shape[0]
    out = {n: np.empty((K, N_STATES)) for n in MOMENT_NAMES}
    for k0, k1 in _time_blocks(K, N, 1, budget):
        for src in (n for n in STATS_MOMENTS if not n.startswith("nees")):
            mean, std = across_run_moments(_read(f, f"runs/{src}", k0, k1, rows, N))
            out[f"{src}_mean"][k0:k1] = mean
            if f"{src}_std" in out:
                out[f"{src}_std"][k0:k1] = std
    return out


@dataclass
class Consistency:
    """Normalised-error statistics of the finished runs for ``which`` = ``"post"`` or ``"prior"``.

    ``nees_states[k, i]`` is the mean over runs of ``(e/σ)²`` — the per-state ANEES (n = 1);
    group and all-state ANEES (diagonal NEES) are sums of its columns. ``anees_full`` is the
    all-state ANEES of the full-covariance NEES ``eᵀP⁻¹e`` when the file stores it per run
    (``runs/nees_<which>``), else None. Containment counts ``|e| ≤ kσ`` over runs and records
    ``first_record …``.
    """

    which: str
    n_runs: int
    nees_states: np.ndarray            # (K, n)
    inside_counts: np.ndarray          # (n,)
    n_samples: int                     # samples counted per state
    final_err: np.ndarray              # (N, n) at the last record
    final_sigma: np.ndarray            # (N, n)
    first_record: int = 1
    k_sigma: float = K_SIGMA
    anees_full: np.ndarray | None = None    # (K,) or None

    @property
    def anees(self) -> np.ndarray:
        """Diagonal ANEES of all the states, (K,)."""
        return self.nees_states.sum(axis=1)

    def anees_group(self, sl: slice) -> np.ndarray:
        """Diagonal ANEES of a group of states, (K,)."""
        return self.nees_states[:, sl].sum(axis=1)

    @property
    def inside_fraction(self) -> np.ndarray:
        return self.inside_counts / max(1, self.n_samples)

    def fraction_in_band(self, values: np.ndarray, n_states: int, level: float = ANEES_LEVEL) -> float:
        """Fraction of records (from ``first_record``) whose ANEES lies in its χ² band."""
        lo, hi = chi2_band(n_states, self.n_runs, level)
        v = np.asarray(values)[self.first_record:]
        return float(np.mean((v >= lo) & (v <= hi))) if v.size else math.nan


def scan_consistency(f, rows: np.ndarray | None = None, which: str = "post", k: float = K_SIGMA,
                     budget: int = READ_BUDGET_BYTES) -> Consistency:
    """One block-wise pass over ``runs/error_<which>`` and ``runs/sigma_<which>``."""
    rows = finished_runs(f) if rows is None else rows
    K = f["time_s"].shape[0]
    N = f["runs/done"].shape[0]
    first = 1 if K > 1 else 0
    nees = np.empty((K, N_STATES))
    counts = np.zeros(N_STATES, dtype=np.int64)
    full_name = f"runs/nees_{which}"
    full = np.empty(K) if full_name in f else None
    e = s = None
    for k0, k1 in _time_blocks(K, N, 2, budget):
        e = _read(f, f"runs/error_{which}", k0, k1, rows, N)
        s = _read(f, f"runs/sigma_{which}", k0, k1, rows, N)
        nees[k0:k1] = normalised_squares(e, s).mean(axis=0)
        j = max(0, first - k0)
        counts += (np.abs(e[:, j:]) <= k * s[:, j:]).sum(axis=(0, 1))
        if full is not None:
            full[k0:k1] = _read(f, full_name, k0, k1, rows, N).mean(axis=0)
    return Consistency(which=which, n_runs=int(rows.size), nees_states=nees, inside_counts=counts,
                       n_samples=int(rows.size * (K - first)), final_err=e[:, -1].copy(),
                       final_sigma=s[:, -1].copy(), first_record=first, k_sigma=k, anees_full=full)


# ---------------------------------------------------------------------------------------------
# Summary (align summary; reused by the plots' captions)
# ---------------------------------------------------------------------------------------------

@dataclass
class Analysis:
    """Everything the summary and the plots need from one results file (SI)."""

    path: str
    attrs: dict
    time_s: np.ndarray
    rows: np.ndarray                    # finished runs used
    runs_planned: int
    moments: dict[str, np.ndarray]
    post: Consistency
    psi_ss: np.ndarray | None = None    # theory Ψ_ss (rad), velocity-only filters
    extra: dict = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        return int(self.rows.size)

    @property
    def partial(self) -> bool:
        return self.n_runs < self.runs_planned

    def describe(self) -> str:
        """``default: LKF, 8 runs, magnetometer off`` (+ the finished/planned note)."""
        a = self.attrs
        runs = f"{self.n_runs} runs" if not self.partial else f"{self.n_runs} of {self.runs_planned} runs finished"
        return (f"{a['name']}: {str(a['filter_kind']).upper()}, {runs}, "
                f"magnetometer {'on' if a['magnetometer'] else 'off'}")


def _attr(f, key, default=None):
    v = f.attrs.get(key, default)
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.generic):
        v = v.item()
    return v


def analyse(f, budget: int = READ_BUDGET_BYTES) -> Analysis:
    """Read an open results file (``store.open_results``) into an :class:`Analysis`."""
    from .store import ResultsError

    rows = finished_runs(f)
    try:
        time_s = np.asarray(f["time_s"][...], dtype=float)
        attrs = {"name": str(_attr(f, "name", "results")), "filter_kind": str(_attr(f, "filter_kind", "?")),
                 "magnetometer": bool(_attr(f, "magnetometer", False))}
        planned = int(_attr(f, "runs_planned", f["runs/done"].shape[0]))
        site = f["site"]
    except (KeyError, OSError, TypeError, ValueError) as err:
        if isinstance(err, ResultsError):
            raise
        raise _fail(f, f"incomplete or corrupt results file ({err.__class__.__name__}: {err})") from None
    moments = read_moments(f, rows, budget)
    psi_ss = None
    if not attrs["magnetometer"]:
        t0 = moments["truth_mean"][0]
        ok = np.all(np.isfinite(t0[SENSOR]))
        try:
            psi_ss = steady_state_misalignment(site, t0[BIAS] if ok else None, t0[DRIFT] if ok else None)
        except (KeyError, OSError, TypeError, ValueError):
            raise _fail(f, "site/ group incomplete or unreadable") from None
    post = scan_consistency(f, rows, "post", budget=budget)
    try:
        sub = subspace_consistency(f)
    except Exception as err:  # noqa: BLE001 - an old or foreign scenario must not break the summary
        sub = {"error": f"{err.__class__.__name__}: {err}"}
    return Analysis(path=str(getattr(f, "filename", "")), attrs=attrs, time_s=time_s, rows=rows,
                    runs_planned=planned, moments=moments, post=post, psi_ss=psi_ss, extra={"subspaces": sub})


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def summarize(an: Analysis) -> dict:
    """The summary as plain data (SI units; NaN → None), the same content as the table."""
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
    for i, name in enumerate(STATE_NAMES):
        grp = LAYOUT.group_of(i)
        states.append({
            "state": name, "group": grp.name, "unit": grp.si_unit,
            "final_mean_error": _finite(mean[i]),
            "final_std_across_runs": _finite(std[i]),
            "final_sigma_post_mean": _finite(sig[i]),
            "spread_ratio": _finite(std[i] / sig[i]),
            "rms_ratio": _finite(rho[i]),
            "mean_within_3sigma_sqrtN": bool(abs(mean[i]) <= 3.0 * sig[i] / math.sqrt(N)),
            "inside_3sigma_fraction": _finite(inside[i]),
            "nees_fraction_in_band": _finite(post.fraction_in_band(post.nees_states[:, i], 1)),
            "verdict": verdict[i],
        })
    groups = {}
    for name, sl in LAYOUT.slices:
        vals = post.anees_group(sl)
        n_g = sl.stop - sl.start
        lo, hi = chi2_band(n_g, N)
        groups[name] = {"n_states": n_g, "band95": [lo, hi], "final": _finite(vals[-1]),
                        "mean": _finite(np.mean(vals[post.first_record:])),
                        "fraction_in_band": _finite(post.fraction_in_band(vals, n_g))}
    lo, hi = chi2_band(N_STATES, N)
    diag = {"n_states": N_STATES, "method": "diagonal: sum of (e/sigma)^2", "band95": [lo, hi],
            "final": _finite(post.anees[-1]), "mean": _finite(np.mean(post.anees[post.first_record:])),
            "fraction_in_band": _finite(post.fraction_in_band(post.anees, N_STATES))}
    if post.anees_full is not None:
        a = post.anees_full
        anees = {"n_states": N_STATES, "method": "full covariance: e^T P^-1 e (runs/nees_post)",
                 "band95": [lo, hi], "final": _finite(a[-1]), "mean": _finite(np.mean(a[post.first_record:])),
                 "fraction_in_band": _finite(post.fraction_in_band(a, N_STATES))}
    else:
        anees = diag
    out = {
        "file": an.path, "name": an.attrs["name"], "filter_kind": an.attrs["filter_kind"],
        "magnetometer": an.attrs["magnetometer"], "runs_planned": an.runs_planned, "runs_used": N,
        "partial": an.partial, "t_final_s": _finite(an.time_s[-1]), "records": int(an.time_s.size),
        "units": {**{g.name: g.si_unit for g in LAYOUT.groups}, "time": "s", "ratios, fractions, NEES": "1"},
        "nees_note": ("per-state and per-group NEES from sqrt(diag P) only: sum of (e/sigma)^2; equals the "
                      "true NEES only for diagonal P" + (f"; the {N_STATES}-state anees uses the stored full-P NEES"
                                                          if post.anees_full is not None else "")),
        "anees": anees,
        "anees_diagonal": diag,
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
    if an.extra.get("subspaces") is not None:
        out["subspaces"] = an.extra["subspaces"]
    return out


def summary_table(summary: dict):
    """A rich Table of :func:`summarize`'s output in engineer units (one section per group)."""
    from rich import box
    from rich.table import Table

    s = summary
    title = (f"{s['name']}: {s['filter_kind'].upper()}, "
             + (f"{s['runs_used']} of {s['runs_planned']} runs finished (finished runs only)"
                if s["partial"] else f"{s['runs_used']} runs")
             + f", magnetometer {'on' if s['magnetometer'] else 'off'} — posterior at t = {s['t_final_s']:g} s")
    rlo, rhi = s["rule"]["rms_ratio_band99"]
    caption = (f"mean, std (across runs), σ (filter, posterior) at the last record. RMS/σ: RMS over runs of e/σ, "
               f"99 % band [{rlo:.2f}, {rhi:.2f}]. μ≈0: |mean| ≤ 3σ/√N. in ±3σ: all runs and records, expected "
               f"{100 * s['rule']['inside_3sigma_expected']:.2f} %, optimistic below "
               f"{100 * s['rule']['inside_3sigma_min']:.1f} %. NEES ok: share of records whose per-state ANEES "
               f"lies in its 95 % χ² band (√diag P only).")
    t = Table(title=title, caption=caption, caption_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    cols = ("state", "mean", "std", "σ", "std/σ", "RMS/σ", "μ≈0", "in ±3σ", "NEES ok", "verdict")
    for c in cols:
        t.add_column(c, justify="left" if c in ("state", "verdict") else "right", no_wrap=True)
    states = s["states"]
    for gname, sl in LAYOUT.slices:
        block = states[sl]
        big = max((abs(v) for r in block for v in (r["final_mean_error"], r["final_std_across_runs"],
                                                    r["final_sigma_post_mean"]) if v is not None), default=0.0)
        label, k = display_unit(gname, big)
        t.add_row(f"[bold]{LAYOUT.group(gname).title}[/] ({label})", end_section=False)
        for j, r in enumerate(block):
            style = {"optimistic": "red", "pessimistic": "yellow"}.get(r["verdict"], "green")
            t.add_row("  " + r["state"], _fmt(r["final_mean_error"], k, "+.3g"), _fmt(r["final_std_across_runs"], k),
                      _fmt(r["final_sigma_post_mean"], k), _fmt(r["spread_ratio"], 1, ".2f"),
                      _fmt(r["rms_ratio"], 1, ".2f"), "yes" if r["mean_within_3sigma_sqrtN"] else "no",
                      _fmt(r["inside_3sigma_fraction"], 100, ".2f") + " %",
                      _fmt(r["nees_fraction_in_band"], 100, ".0f") + " %", f"[{style}]{r['verdict']}[/]",
                      end_section=j == len(block) - 1)
    return t


def _fmt(v, k, spec=".3g") -> str:
    return "—" if v is None else format(v * k, spec)


def anees_lines(summary: dict) -> list[str]:
    """One line per ANEES (all states, then per group): final value, band, time share inside."""
    out = []
    both = [("full P", summary["anees"])] if summary["anees"]["method"].startswith("full") else []
    for label, a in [*both, ("diagonal", summary["anees_diagonal"])]:
        out.append(f"ANEES ({N_STATES} states, {label}): final {a['final']:.3g}, mean {a['mean']:.3g}, "
                   f"95 % band [{a['band95'][0]:.2f}, {a['band95'][1]:.2f}], "
                   f"inside {100 * a['fraction_in_band']:.0f} % of records")
    for g, d in summary["groups"].items():
        out.append(f"  {LAYOUT.group(g).title:<20} (n = {d['n_states']}): final {d['final']:.3g}, "
                   f"mean {d['mean']:.3g}, "
                   f"band [{d['band95'][0]:.2f}, {d['band95'][1]:.2f}], inside {100 * d['fraction_in_band']:.0f} %")
    return out


def print_summary(summary: dict, console=None) -> None:
    from rich.console import Console

    if console is None:
        console = Console()
        if not console.is_terminal:            # piped: do not squeeze the table into 80 columns
            console = Console(width=120)
    console.print(summary_table(summary))
    for line in anees_lines(summary):
        console.print(line, highlight=False)
    sub = summary.get("subspaces")
    if sub and "error" not in sub:
        for label in ("observable", "unobservable"):
            if label in sub:
                d = sub[label]
                what = "" if label == "observable" else f" ({'; '.join(sub['unobservable_words'])})"
                console.print(f"{label} subspace{what}: ANEES {d['anees']:.3g} (n = {d['dimension']}, 95 % band "
                              f"{d['band95'][0]:.3g}–{d['band95'][1]:.3g}) → {d['verdict']}", highlight=False)
    if summary["partial"]:
        console.print(f"note: {summary['runs_used']} of {summary['runs_planned']} planned runs finished; "
                      "statistics use the finished runs only", highlight=False)


def write_summary(path, an: Analysis, summary: dict) -> None:
    """Store the consistency statistics in ``stats/consistency`` (only on request).

    The file is copied to ``<name>.partial``, written there and renamed into place, so a
    failure never leaves the original half-modified.
    """
    import json
    import os
    import shutil
    from pathlib import Path

    import h5py

    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    shutil.copyfile(path, tmp)
    try:
        with h5py.File(tmp, "r+") as f:
            if "stats" not in f:
                f.create_group("stats")
            if "consistency" in f["stats"]:
                del f["stats/consistency"]
            g = f["stats"].create_group("consistency")
            g.attrs["n_runs"] = an.n_runs
            g.attrs["which"] = "post"
            g.attrs["note"] = summary["nees_note"]
            g.attrs["summary_json"] = json.dumps(summary)
            g["nees_states_post"] = an.post.nees_states
            g["anees_post"] = an.post.anees
            g["anees_post_groups"] = np.stack([an.post.anees_group(sl) for _, sl in LAYOUT.slices], axis=1)
            g["inside_3sigma_fraction"] = an.post.inside_fraction
            if an.post.anees_full is not None:
                g["anees_post_full"] = an.post.anees_full
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------------------------------------
# The short table printed after ``align run``
# ---------------------------------------------------------------------------------------------

def final_rows(f) -> list[dict]:
    """Per state at the last record: mean error, its spread across runs, mean posterior σ (SI)."""
    g = f["stats"]
    mean, std, sig = g["error_post_mean"][-1], g["error_post_std"][-1], g["sigma_post_mean"][-1]
    return [{"state": name, "mean": float(mean[i]), "std": float(std[i]),
             "sigma": float(sig[i])} for i, name in enumerate(STATE_NAMES)]


def print_final_summary(path) -> None:
    """Short table: final mean error, MC spread and filter σ per state, in engineer units."""
    from rich.console import Console
    from rich.table import Table

    from .store import open_results

    with open_results(path) as f:
        rows = final_rows(f)
        t_end = float(f["time_s"][-1])
        title = (f"{f.attrs['name']}: {f.attrs['filter_kind'].upper()}, {f['stats'].attrs['n_runs']} runs, "
                 f"magnetometer {'on' if f.attrs['magnetometer'] else 'off'} — posterior at t = {t_end:g} s")
    table = Table(title=title)
    for col in ("state", "mean error", "MC std", "filter σ", "unit"):
        table.add_column(col, justify="right" if col != "state" else "left")
    for name, sl in LAYOUT.slices:
        block = rows[sl]
        label, k = display_unit(name, max(max(abs(r["sigma"]), abs(r["std"])) for r in block))
        for r in block:
            table.add_row(r["state"], f"{r['mean'] * k:+.4g}", f"{r['std'] * k:.4g}", f"{r['sigma'] * k:.4g}", label)
    Console().print(table)


def print_covariance(P, title: str = "covariance") -> None:
    """σ per state (engineer units; misalignment in deg) and the correlation matrix of a covariance (n×n)."""
    from rich.console import Console
    from rich.table import Table

    from . import units

    sig = np.sqrt(np.diag(P))
    corr = P / np.outer(np.where(sig > 0, sig, 1), np.where(sig > 0, sig, 1))
    table = Table(title=title)
    table.add_column("state")
    table.add_column("σ", justify="right")
    for n in STATE_NAMES:
        table.add_column(n, justify="right")
    for i, n in enumerate(STATE_NAMES):
        g = LAYOUT.group_of(i)
        label, k = ("deg", 1 / units.DEG) if g is MISALIGNMENT else (g.display_unit, g.display_factor)
        cells = [f"{corr[i, j]:+.2f}" if i != j and abs(corr[i, j]) >= 0.005 else ("1" if i == j else "")
                 for j in range(N_STATES)]
        table.add_row(n, f"{sig[i] * k:.3g} {label}", *cells)
    Console(width=170).print(table)


def subspace_consistency(f) -> dict | None:
    """Consistency at the final record split into the observable and unobservable subspaces.

    The unobservable basis U comes from the observability analysis of the file's own scenario
    (:func:`insalign.observability.analyse`, at the true attitude). In coordinates whitened by
    √diag P(0), U and its orthogonal complement W give the functionals ``A_u = Ũᵀ S⁻¹`` and
    ``A_o = W̃ᵀ S⁻¹``; per run, ``NEES_s = (A_s e)ᵀ (A_s P A_sᵀ)⁻¹ (A_s e)`` with the stored final
    posterior P, averaged over runs and tested against the χ² band of its dimension. With one
    fixed bias/drift for every run the unobservable part is not zero-mean by design, so it is the
    observable part that tells whether the filter is right. Returns None for files without
    ``runs/P_post_final``.
    """
    if "runs" not in f or "P_post_final" not in f["runs"]:
        return None
    import yaml

    from .config import scenario_from_dict
    from .observability import analyse as observability

    rows = finished_runs(f)
    if rows.size == 0:
        return None
    scenario = scenario_from_dict(yaml.safe_load(f.attrs["config_yaml"]))
    case = observability(scenario).cases[-1]
    U = np.stack([v.si for v in case.null], axis=1) if case.null else np.zeros((N_STATES, 0))
    s = np.sqrt(np.diag(f["site/P0"][...]))
    Ut = U / s[:, None]
    Q, _ = np.linalg.qr(np.concatenate([Ut, np.eye(N_STATES)], axis=1))
    k = U.shape[1]
    Uo, Wo = Q[:, :k], Q[:, k:N_STATES]
    e = f["runs/error_post"][:, -1, :][rows]
    P = f["runs/P_post_final"][...][rows]
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(e))):
        return None
    out = {"unobservable_words": [v.relation or v.words for v in case.null]}
    N = rows.size
    for label, B in (("observable", Wo), ("unobservable", Uo)):
        n = B.shape[1]
        if n == 0:
            continue
        A = B.T / s[None, :]
        y = e @ A.T
        M = A @ P @ A.T
        nees = np.einsum("ri,ri->r", y, np.linalg.solve(M, y[..., None])[..., 0])
        lo, hi = chi2_band(n, N)
        a = float(nees.mean())
        verdict = "optimistic" if a > hi else ("pessimistic" if a < lo else "consistent")
        out[label] = {"dimension": n, "anees": a, "band95": [lo, hi], "verdict": verdict}
    return out
