"""Statistics of Monte Carlo errors across runs (shared by the store, ``align summary`` and ``align plot``).

Definitions (``docs/plots-and-statistics.md``): for run r, record k and state i the
normalised squared error is ``q = (e_rki / σ_rki)²`` with ``e = x̂ − x`` and ``σ = √P_ii``.
The results file stores only ``√diag P``, so every NEES here is the *diagonal* NEES
``Σ_i q`` over the states of a group — equal to the true ``eᵀ P⁻¹ e`` only when P is diagonal.
ANEES is its mean over the N finished runs; under the filter's own hypothesis
``N · ANEES ~ χ²(N · n)`` (Bar-Shalom, Li & Kirubarajan §5.4).

Two things decide which of these tests mean anything for a file (:func:`experiment`):

* **the truth** — with ``truth_mode: fixed`` the bias and drift are the same in every run, so
  the N runs share one draw of the truth: the part of the error the truth sets (the whole
  error along the unobservable combinations, and whatever of the prior an observable direction
  has not yet forgotten) is common to the runs, and ``χ²(N·n)`` bands, which assume N
  independent draws, do not apply. The band of one draw, ``χ²(n)``, contains the N-run band
  and holds whatever the split between common offset and run-to-run noise; it is the band used
  for fixed truth. With ``truth_mode: drawn`` the runs are independent draws and every band
  applies.
* **the velocity measurement** — the INS velocity is measured without noise
  (``ins.velocity_noise_mps: 0``) and R only regularises S, so the velocity states are
  pessimistic by construction. Verdicts are given on the other groups (selected by the state
  layout, :func:`honest_groups`) next to the all-state values.

Everything is computed in SI from the finished runs (``runs/done``), reading the run datasets
in time blocks bounded by :data:`READ_BUDGET_BYTES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from insalign.core.schema import STATS_MOMENTS, STATS_STATE_MOMENTS
from insalign.core.states import LAYOUT, StateGroup, StateLayout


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

def display_unit(group: str, max_abs_si: float, layout: StateLayout = LAYOUT) -> tuple[str, float]:
    """Engineer unit for a group given the largest magnitude shown: (label, SI → display factor).

    Misalignment per :func:`insalign.core.units.misalignment_unit`; velocity in m/s, mm/s below
    0.1 m/s and µm/s below 0.1 mm/s (numbers of order 1–1000 need no axis multiplier);
    accelerometer bias in mg, or µg when everything shown is below 0.1 mg; the other groups in
    their ``display_unit`` (:mod:`insalign.core.states`).
    """
    from insalign.core import units

    big = max_abs_si if np.isfinite(max_abs_si) else 0.0
    if group == "misalignment":
        return units.misalignment_unit(big)
    if group == "velocity" and big < 0.1:
        return ("µm/s", 1e6) if big < 1e-4 else ("mm/s", 1e3)
    if group == "accel_bias" and np.isfinite(max_abs_si) and max_abs_si < 0.1 * units.MILLI_G:
        return "µg", 1.0 / units.MICRO_G
    g = layout.group(group)
    return g.display_unit, g.display_factor


def honest_groups(layout: StateLayout = LAYOUT) -> tuple[StateGroup, ...]:
    """The groups whose P the verdicts judge: every group but the velocity error.

    The INS velocity is the measurement itself, taken without noise, and R only regularises S:
    the velocity states are pessimistic by construction. Selected by group, so a block added to
    the layout (second-order terms, Gauss–Markov biases) is judged with the rest.
    """
    return tuple(g for g in layout.groups if g.name != "velocity")


def group_indices(layout: StateLayout, groups) -> np.ndarray:
    """State indices of the given groups, in layout order."""
    names = {g.name if isinstance(g, StateGroup) else g for g in groups}
    return np.array([i for i in range(layout.n) if layout.group_of(i).name in names], dtype=int)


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


# ---------------------------------------------------------------------------------------------
# Reading a results file
# ---------------------------------------------------------------------------------------------

def file_error(f, what: str):
    """A :class:`insalign.io.store.ResultsError` naming the file: ``<file>: <what>``."""
    from insalign.io.store import ResultsError

    return ResultsError(f"{getattr(f, 'filename', 'results file')}: {what}")


def finished_runs(f) -> np.ndarray:
    """Indices of the finished, numerically healthy runs (``runs/done`` and not
    ``runs/failed_record``); :class:`ResultsError` if there are none."""
    try:
        done = np.asarray(f["runs/done"][...], dtype=bool)
        if "failed_record" in f["runs"]:
            done &= np.asarray(f["runs/failed_record"][...]) < 0
    except (KeyError, OSError):
        raise file_error(f, "no readable runs/done dataset (not a complete insalign results file?)") from None
    rows = np.flatnonzero(done)
    if rows.size == 0:
        raise file_error(f, "holds no finished runs (runs/done is all false)")
    return rows


def _time_blocks(K: int, n_rows: int, n_arrays: int, budget: int = READ_BUDGET_BYTES, n_states: int = LAYOUT.n):
    per_record = max(1, n_rows) * n_states * 8 * max(1, n_arrays)
    tb = max(1, budget // per_record)
    if tb >= 1024:                                   # whole HDF5 chunks along time
        tb -= tb % 1024
    return [(k0, min(K, k0 + tb)) for k0 in range(0, K, tb)]


def _read(f, name: str, k0: int, k1: int, rows: np.ndarray, n_total: int) -> np.ndarray:
    try:
        block = f[name][:, k0:k1]
    except KeyError:
        raise file_error(f, f"missing dataset {name}") from None
    except OSError:
        raise file_error(f, f"cannot read {name} (file truncated or corrupt)") from None
    return block if rows.size == n_total else block[rows]


MOMENT_NAMES = STATS_STATE_MOMENTS


def file_layout(f) -> StateLayout:
    """The state layout of a results file (its ``state_names`` attribute, else the 12-state one)."""
    from insalign.core.states import layout_from_names

    names = f.attrs.get("state_names") if hasattr(f, "attrs") else None
    if names is None:
        return LAYOUT
    try:
        return layout_from_names(np.atleast_1d(np.asarray(names)).tolist())
    except KeyError as err:
        raise file_error(f, str(err.args[0])) from None


def _n_states(f) -> int:
    ds = f.get("runs/error_post") if hasattr(f, "get") else None
    return int(ds.shape[-1]) if ds is not None else LAYOUT.n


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
            raise file_error(f, "cannot read stats/ (file truncated or corrupt)") from None
    K = f["time_s"].shape[0]
    N = f["runs/done"].shape[0]
    n = _n_states(f)
    out = {m: np.empty((K, n)) for m in MOMENT_NAMES}
    for k0, k1 in _time_blocks(K, N, 1, budget, n):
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
    anees_hidden: np.ndarray | None = None  # (K,) full-P ANEES of every state but velocity, or None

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
        return self.band_shares(values, n_states, level)[1]

    def band_shares(self, values: np.ndarray, n_states: int, level: float = ANEES_LEVEL,
                    draws: int | None = None) -> tuple[float, float, float]:
        """Fractions of records (from ``first_record``) below, inside and above the χ² band of
        ``draws`` independent draws (default: the number of runs)."""
        lo, hi = chi2_band(n_states, self.n_runs if draws is None else draws, level)
        v = np.asarray(values)[self.first_record:]
        if not v.size:
            return math.nan, math.nan, math.nan
        return float(np.mean(v < lo)), float(np.mean((v >= lo) & (v <= hi))), float(np.mean(v > hi))


def scan_consistency(f, rows: np.ndarray | None = None, which: str = "post", k: float = K_SIGMA,
                     budget: int = READ_BUDGET_BYTES) -> Consistency:
    """One block-wise pass over ``runs/error_<which>`` and ``runs/sigma_<which>``."""
    rows = finished_runs(f) if rows is None else rows
    K = f["time_s"].shape[0]
    N = f["runs/done"].shape[0]
    n = _n_states(f)
    first = 1 if K > 1 else 0
    nees = np.empty((K, n))
    counts = np.zeros(n, dtype=np.int64)
    full_name, hidden_name = f"runs/nees_{which}", f"runs/nees_hidden_{which}"
    full = np.empty(K) if full_name in f else None
    hidden = np.empty(K) if hidden_name in f else None
    e = s = None
    for k0, k1 in _time_blocks(K, N, 2, budget, n):
        e = _read(f, f"runs/error_{which}", k0, k1, rows, N)
        s = _read(f, f"runs/sigma_{which}", k0, k1, rows, N)
        nees[k0:k1] = normalised_squares(e, s).mean(axis=0)
        j = max(0, first - k0)
        counts += (np.abs(e[:, j:]) <= k * s[:, j:]).sum(axis=(0, 1))
        if full is not None:
            full[k0:k1] = _read(f, full_name, k0, k1, rows, N).mean(axis=0)
        if hidden is not None:
            hidden[k0:k1] = _read(f, hidden_name, k0, k1, rows, N).mean(axis=0)
    return Consistency(which=which, n_runs=int(rows.size), nees_states=nees, inside_counts=counts,
                       n_samples=int(rows.size * (K - first)), final_err=e[:, -1].copy(),
                       final_sigma=s[:, -1].copy(), first_record=first, k_sigma=k, anees_full=full,
                       anees_hidden=hidden)


# ---------------------------------------------------------------------------------------------
# Summary (align summary; reused by the plots and the report)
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
    layout: StateLayout = LAYOUT
    truth: str = "fixed"                #: "fixed" (one bias/drift for every run) or "drawn"
    truth_from: str = ""                #: where ``truth`` was read
    config: dict = field(default_factory=dict)   #: the stored scenario (``config_yaml``), parsed

    @property
    def n_runs(self) -> int:
        return int(self.rows.size)

    @property
    def partial(self) -> bool:
        return self.n_runs < self.runs_planned

    @property
    def truth_draws(self) -> int:
        """Independent draws of the truth behind the statistics: N for drawn truth, 1 for fixed."""
        return self.n_runs if self.truth == "drawn" else 1

    def describe(self) -> str:
        """``default: LKF, 8 runs, magnetometer off`` (+ the finished/planned note)."""
        a = self.attrs
        runs = (_plural(self.n_runs, "run") if not self.partial
                else f"{self.n_runs} of {self.runs_planned} runs finished")
        return (f"{a['name']}: {str(a['filter_kind']).upper()}, {runs}, "
                f"magnetometer {'on' if a['magnetometer'] else 'off'}")


def _plural(n: int, word: str) -> str:
    return f"{n} {word if n == 1 else word + 's'}"


def _attr(f, key, default=None):
    v = f.attrs.get(key, default)
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.generic):
        v = v.item()
    return v


def stored_scenario(f) -> dict:
    """The scenario stored in the file (``config_yaml``) as a dict ({} if absent or unreadable)."""
    import yaml

    try:
        d = yaml.safe_load(str(_attr(f, "config_yaml", "") or ""))
    except yaml.YAMLError:
        return {}
    return d if isinstance(d, dict) else {}


def truth_of(f, config: dict | None = None) -> tuple[str, str]:
    """``("fixed" | "drawn", where it was read)``: the ``truth_mode`` attribute the writer stores,
    else the scenario's ``imu.accel_bias_sigma_mg`` / ``imu.gyro_drift_sigma_dph`` (drawn when given)."""
    mode = _attr(f, "truth_mode")
    if mode in ("fixed", "drawn"):
        return str(mode), "attrs truth_mode"
    imu = (stored_scenario(f) if config is None else config).get("imu", {}) or {}
    drawn = imu.get("accel_bias_sigma_mg") is not None or imu.get("gyro_drift_sigma_dph") is not None
    return ("drawn" if drawn else "fixed"), "config_yaml imu.*_sigma keys"


def analyse(f, budget: int = READ_BUDGET_BYTES) -> Analysis:
    """Read an open results file (``store.open_results``) into an :class:`Analysis`."""
    from insalign.io.store import ResultsError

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
        raise file_error(f, f"incomplete or corrupt results file ({err.__class__.__name__}: {err})") from None
    layout = file_layout(f)
    config = stored_scenario(f)
    truth, truth_from = truth_of(f, config)
    moments = read_moments(f, rows, budget)
    psi_ss = None
    if not attrs["magnetometer"] and not _moving(config):       # the one-attitude theory of Ψ_ss
        t0 = moments["truth_mean"][0]
        bias, drift = t0[layout.slice("accel_bias")], t0[layout.slice("gyro_drift")]
        ok = np.all(np.isfinite(bias)) and np.all(np.isfinite(drift))
        try:
            psi_ss = steady_state_misalignment(site, bias if ok else None, drift if ok else None)
        except (KeyError, OSError, TypeError, ValueError):
            raise file_error(f, "site/ group incomplete or unreadable") from None
    post = scan_consistency(f, rows, "post", budget=budget)
    an = Analysis(path=str(getattr(f, "filename", "")), attrs=attrs, time_s=time_s, rows=rows,
                  runs_planned=planned, moments=moments, post=post, psi_ss=psi_ss, layout=layout, truth=truth,
                  truth_from=truth_from, config=config)
    try:
        an.extra["subspaces"], an.extra["limits"], an.extra["anees_without_velocity"] = final_consistency(f, an)
    except Exception as err:  # noqa: BLE001 - an old or foreign scenario must not break the summary
        an.extra["subspaces"] = {"error": f"{err.__class__.__name__}: {err}"}
    return an


def _finite(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def band_verdict(anees: float, band: tuple[float, float]) -> str:
    """``optimistic`` above the band, ``pessimistic`` below it, else ``consistent``."""
    if not math.isfinite(anees):
        return "undetermined"
    return "optimistic" if anees > band[1] else ("pessimistic" if anees < band[0] else "consistent")


def _anees_block(nees: np.ndarray, n: int, draws: int) -> dict:
    """ANEES of per-run NEES values (N,) of an n-dimensional error with the band of ``draws``
    independent truths and, for reference, the band of as many draws as there are runs."""
    N = int(nees.size)
    a = float(nees.mean())
    band = chi2_band(n, draws)
    band_runs = chi2_band(n, N)
    return {"dimension": n, "anees": _finite(a), "draws": draws, "band95": list(band),
            "verdict": band_verdict(a, band), "band95_independent_runs": list(band_runs),
            "verdict_independent_runs": band_verdict(a, band_runs)}


def functional_nees(err: np.ndarray, P: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Per run, the NEES of the functionals ``y = A e``: ``yᵀ (A P Aᵀ)⁻¹ y``; err (N, n), P (N, n, n),
    A (m, n). Invariant to the choice of basis of A's row space."""
    y = err @ A.T
    M = np.einsum("ij,rjk,lk->ril", A, P, A)
    return np.einsum("ri,ri->r", y, np.linalg.solve(M, y[..., None])[..., 0])


def scenario_null_space(scenario) -> tuple[np.ndarray, list[str]]:
    """SI basis (n, k) of the unobservable subspace of a scenario's own aiding (velocity, or
    velocity + magnetometer) at its true attitude, and the relations in words."""
    from insalign.engine.observability import analyse as observability

    # the null space does not depend on the horizon of the Riccati table: one output step skips
    # the 25 Hz recursion (≈ 2 s for 600 s) and gives the same basis
    step = 1.0 / scenario.ins.output_rate_hz
    quick = scenario.model_copy(update={"observability": scenario.observability.model_copy(
        update={"horizon_s": step})})
    rep = observability(quick)
    # a turntable profile (motion.kind: positions) is judged on the null space of all its positions
    case = rep.multi if _moving(scenario) and rep.multi is not None else rep.cases[-1]
    n = len(case.states)
    U = np.stack([v.si for v in case.null], axis=1) if case.null else np.zeros((n, 0))
    return U, [v.relation or v.words for v in case.null]


def _moving(scenario_or_config) -> bool:
    """Several attitudes held in turn (``motion.kind: positions``): no single-attitude steady state."""
    m = scenario_or_config.get("motion") if isinstance(scenario_or_config, dict) else \
        getattr(scenario_or_config, "motion", None)
    if m is None:
        return False
    kind, pos = (m.get("kind"), m.get("positions") or []) if isinstance(m, dict) else (m.kind, m.positions)
    return kind == "positions" and len(pos) > 1


def _prior(f, rows) -> np.ndarray:
    if "site" in f and "P0" in f["site"]:
        return np.asarray(f["site/P0"][...], dtype=float)
    return np.asarray(f["runs/P0"][...], dtype=float)[rows].mean(axis=0)


def final_consistency(f, an: Analysis) -> tuple[dict | None, dict | None, dict | None]:
    """Full-covariance consistency at the last record from ``runs/P_post_final``:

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
    files without ``runs/P_post_final``.
    """
    import yaml

    from insalign.scenario.config import scenario_from_dict

    if "runs" not in f or "P_post_final" not in f["runs"]:
        return None, None, None
    rows, layout = an.rows, an.layout
    n, draws = layout.n, an.truth_draws
    e = np.asarray(f["runs/error_post"][:, -1, :])[rows]
    P = np.asarray(f["runs/P_post_final"][...])[rows]
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(e))):
        return None, None, None
    honest = group_indices(layout, honest_groups(layout))
    sel = np.eye(n)[honest]
    nv = _anees_block(functional_nees(e, P, sel), honest.size, draws)
    nv.update({"groups": [g.name for g in honest_groups(layout)], "states": [layout.names[i] for i in honest],
               "method": "full covariance block at the last record (runs/P_post_final)"})
    hist = an.post.anees_hidden
    if hist is not None:                 # the same NEES recorded at every record (runs/nees_hidden_post)
        post = an.post
        nv["method"] = ("full covariance block, every record (runs/nees_hidden_post); the last record equals "
                        "the block of runs/P_post_final")
        nv["mean"] = _finite(np.mean(hist[post.first_record:]))
        nv["fraction_in_band"] = _finite(post.band_shares(hist, honest.size, draws=draws)[1])
        nv["fraction_in_band_independent_runs"] = _finite(post.band_shares(hist, honest.size)[1])
    scenario = scenario_from_dict(yaml.safe_load(f.attrs["config_yaml"]))
    U, words = scenario_null_space(scenario)
    P0 = _prior(f, rows)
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
        sub[label] = _anees_block(functional_nees(e, P, B.T / s[None, :]), B.shape[1], draws)
    e0 = -np.asarray(an.moments["truth_mean"][0], dtype=float)
    floor, e_inf = null_space_limits(U, P0, e0)
    limits = {"null_space_dimension": k,
              "sigma_floor": dict(zip(layout.names, map(float, floor), strict=True)),
              "mean_error_limit": dict(zip(layout.names, map(float, e_inf), strict=True)),
              "note": "t → ∞ without process noise: σ∞² = diag N (Nᵀ P0⁻¹ N)⁻¹ Nᵀ, "
                      "e∞ = N (Nᵀ P0⁻¹ N)⁻¹ Nᵀ P0⁻¹ e0, e0 = −mean true state at record 0"}
    return sub, limits, nv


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
        "verdict": headline,
    }


def summarize(an: Analysis) -> dict:
    """The summary as plain data (SI units; NaN → None), the same content as the table."""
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
    for name, sl in layout.slices:
        vals = post.anees_group(sl)
        n_g = sl.stop - sl.start
        lo, hi = chi2_band(n_g, N)
        below, _inside, above = post.band_shares(vals, n_g)
        groups[name] = {"n_states": n_g, "band95": [lo, hi], "final": _finite(vals[-1]),
                        "mean": _finite(np.mean(vals[post.first_record:])),
                        "fraction_in_band": _finite(post.fraction_in_band(vals, n_g)),
                        "fraction_below_band": _finite(below), "fraction_above_band": _finite(above)}
    lo, hi = chi2_band(n_all, N)
    diag = {"n_states": n_all, "method": "diagonal: sum of (e/sigma)^2", "band95": [lo, hi],
            "final": _finite(post.anees[-1]), "mean": _finite(np.mean(post.anees[post.first_record:])),
            "fraction_in_band": _finite(post.fraction_in_band(post.anees, n_all))}
    if post.anees_full is not None:
        a = post.anees_full
        anees = {"n_states": n_all, "method": "full covariance: e^T P^-1 e (runs/nees_post)",
                 "band95": [lo, hi], "final": _finite(a[-1]), "mean": _finite(np.mean(a[post.first_record:])),
                 "fraction_in_band": _finite(post.fraction_in_band(a, n_all))}
    else:
        anees = diag
    out = {
        "file": an.path, "name": an.attrs["name"], "filter_kind": an.attrs["filter_kind"],
        "magnetometer": an.attrs["magnetometer"], "runs_planned": an.runs_planned, "runs_used": N,
        "partial": an.partial, "t_final_s": _finite(an.time_s[-1]), "records": int(an.time_s.size),
        "state_groups": list(layout.group_names),
        "units": {**{g.name: g.si_unit for g in layout.groups}, "time": "s", "ratios, fractions, NEES": "1"},
        "nees_note": ("per-state and per-group NEES from sqrt(diag P) only: sum of (e/sigma)^2; equals the "
                      "true NEES only for diagonal P" + (f"; the {n_all}-state anees uses the stored full-P NEES"
                                                          if post.anees_full is not None else "")),
        "anees": anees,
        "anees_diagonal": diag,
        "anees_without_velocity": an.extra.get("anees_without_velocity"),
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
    sub = an.extra.get("subspaces")
    if sub is not None:
        out["subspaces"] = sub
    if an.extra.get("limits") is not None:
        out["limits"] = an.extra["limits"]
    if an.psi_ss is not None and an.truth == "fixed":
        psl = layout.slice("misalignment")
        lim = (an.extra.get("limits") or {}).get("mean_error_limit")
        names = layout.names[psl]
        out["psi_offset"] = {
            "states": list(names),
            "final_mean_error": [_finite(v) for v in mean[psl]],
            "minus_psi_ss": [-float(v) for v in an.psi_ss],
            "mean_error_limit": None if lim is None else [lim[n] for n in names],
        }
    out["experiment"] = experiment(an, out)
    return out


def summary_layout(summary: dict) -> StateLayout:
    """The state layout a summary was made with (its ``state_groups``)."""
    from insalign.core.states import layout_named

    return layout_named(summary["state_groups"]) if "state_groups" in summary else LAYOUT


def summary_context(summary: dict, key_prefix: str = "", layout: StateLayout | None = None) -> dict:
    """The data of the ``summary_intro.j2`` paragraph: the summary as a traced tree, the
    misalignment unit its numbers are shown in and the state labels."""
    from insalign.report.render import Tree

    layout = summary_layout(summary) if layout is None else layout
    psi = summary.get("psi_offset")
    big = max((abs(v) for v in (psi["minus_psi_ss"] + [x for x in psi["final_mean_error"] if x is not None])),
              default=0.0) if psi else 0.0
    return {"s": Tree(summary, key_prefix), "psi_unit": display_unit("misalignment", big)[0],
            "labels": dict(zip(layout.names, layout.labels, strict=True))}


def intro_text(summary: dict) -> str:
    """The first paragraph of ``align summary``: the experiment type and the verdicts that apply."""
    from insalign.report.render import render

    return render("summary_intro.j2", None, **summary_context(summary)).strip()


def summary_table(summary: dict, layout: StateLayout | None = None):
    """A rich Table of :func:`summarize`'s output in engineer units (one section per group)."""
    from rich import box
    from rich.table import Table

    s = summary
    layout = summary_layout(summary) if layout is None else layout
    rlo, rhi = s["rule"]["rms_ratio_band99"]
    caption = (f"mean, std (across runs), σ (filter, posterior) at the last record. RMS/σ: RMS over runs of e/σ, "
               f"99 % band [{rlo:.2f}, {rhi:.2f}]. μ≈0: |mean| ≤ 3σ/√N. in ±3σ: all runs and records, expected "
               f"{100 * s['rule']['inside_3sigma_expected']:.2f} %, optimistic below "
               f"{100 * s['rule']['inside_3sigma_min']:.1f} %. NEES ok: share of records whose per-state ANEES "
               f"lies in its 95 % χ² band (√diag P only).")
    if not s["experiment"]["per_state_verdicts_apply"]:
        caption += " Fixed truth: the bands assume independent draws of the truth (see above)."
    t = Table(caption=caption, caption_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    cols = ("state", "mean", "std", "σ", "std/σ", "RMS/σ", "μ≈0", "in ±3σ", "NEES ok", "verdict")
    for c in cols:
        t.add_column(c, justify="left" if c in ("state", "verdict") else "right", no_wrap=True)
    states = s["states"]
    for gname, sl in layout.slices:
        block = states[sl]
        big = max((abs(v) for r in block for v in (r["final_mean_error"], r["final_std_across_runs"],
                                                    r["final_sigma_post_mean"]) if v is not None), default=0.0)
        label, k = display_unit(gname, big, layout)
        t.add_row(f"[bold]{layout.group(gname).title}[/] ({label})", end_section=False)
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


def _band_text(d: dict) -> str:
    lo, hi = d["band95"]
    return f"95 % band [{lo:.3g}, {hi:.3g}]"


def anees_lines(summary: dict, layout: StateLayout | None = None) -> list[str]:
    """One line per ANEES (all states, the honest groups, then per group): final value, band, time share inside."""
    layout = summary_layout(summary) if layout is None else layout
    out = []
    n = summary["anees"]["n_states"]
    both = [("full P", summary["anees"])] if summary["anees"]["method"].startswith("full") else []
    for label, a in [*both, ("diagonal", summary["anees_diagonal"])]:
        out.append(f"ANEES ({n} states, {label}): final {a['final']:.3g}, mean {a['mean']:.3g}, "
                   f"95 % band [{a['band95'][0]:.2f}, {a['band95'][1]:.2f}], "
                   f"inside {100 * a['fraction_in_band']:.0f} % of records")
    nv = summary.get("anees_without_velocity")
    if nv is not None:
        line = (f"ANEES without velocity ({summary['experiment']['honest_symbols']}, {nv['dimension']} states, "
                f"full P): final {nv['anees']:.3g}" + (f", mean {nv['mean']:.3g}" if nv.get("mean") is not None else "")
                + f", 95 % band [{nv['band95_independent_runs'][0]:.2f}, {nv['band95_independent_runs'][1]:.2f}] for "
                f"{_plural(summary['runs_used'], 'independent draw')}"
                + (f" (inside {100 * nv['fraction_in_band_independent_runs']:.0f} % of records)"
                   if nv.get("fraction_in_band_independent_runs") is not None else ""))
        if nv["draws"] != summary["runs_used"]:
            line += (f", [{nv['band95'][0]:.2f}, {nv['band95'][1]:.2f}] for one, fixed truth"
                     + (f" (inside {100 * nv['fraction_in_band']:.0f} %)" if nv.get("fraction_in_band") is not None
                        else ""))
        out.append(line + f" → {nv['verdict']}")
    for g, d in summary["groups"].items():
        out.append(f"  {layout.group(g).title:<20} (n = {d['n_states']}): final {d['final']:.3g}, "
                   f"mean {d['mean']:.3g}, band [{d['band95'][0]:.2f}, {d['band95'][1]:.2f}]: "
                   f"inside {100 * d['fraction_in_band']:.0f} %, below {100 * d['fraction_below_band']:.0f} %, "
                   f"above {100 * d['fraction_above_band']:.0f} % of records")
    return out


def subspace_lines(summary: dict) -> list[str]:
    sub = summary.get("subspaces")
    if not sub or "error" in sub:
        return []
    out = []
    for label in ("observable", "observable_without_velocity", "unobservable"):
        if label not in sub:
            continue
        d = sub[label]
        what = {"observable": "observable subspace",
                "observable_without_velocity": f"observable subspace of {summary['experiment']['honest_symbols']}",
                "unobservable": f"unobservable subspace ({'; '.join(sub['unobservable_words'])})"}[label]
        band = f"{_band_text(d)} for {_plural(d['draws'], 'draw')} of the truth"
        out.append(f"{what}: ANEES {d['anees']:.3g} (n = {d['dimension']}), {band} → {d['verdict']}")
    return out


def print_summary(summary: dict, console=None, layout: StateLayout | None = None) -> None:
    """The first paragraph (experiment type, verdicts that apply), the table, the ANEES lines."""
    from rich.console import Console

    layout = summary_layout(summary) if layout is None else layout
    if console is None:
        console = Console()
        if not console.is_terminal:            # piped: do not squeeze the table into 80 columns
            console = Console(width=120)
    # the prose lines are not cut at a width: the terminal wraps them, a pipe gets whole lines
    console.print(intro_text(summary), markup=False, highlight=False, soft_wrap=True)
    console.print(summary_table(summary, layout))
    for line in anees_lines(summary, layout) + subspace_lines(summary):
        console.print(line, markup=False, highlight=False, soft_wrap=True)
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
            g["anees_post_groups"] = np.stack([an.post.anees_group(sl) for _, sl in an.layout.slices], axis=1)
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
             "sigma": float(sig[i])} for i, name in enumerate(file_layout(f).names)]


def print_final_summary(path) -> None:
    """Short table: final mean error, MC spread and filter σ per state, in engineer units."""
    from rich.console import Console
    from rich.table import Table

    from insalign.io.store import open_results

    with open_results(path) as f:
        layout = file_layout(f)
        rows = final_rows(f)
        t_end = float(f["time_s"][-1])
        n_runs = int(f["stats"].attrs["n_runs"])
        title = (f"{f.attrs['name']}: {f.attrs['filter_kind'].upper()}, {_plural(n_runs, 'run')}, "
                 f"magnetometer {'on' if f.attrs['magnetometer'] else 'off'} — posterior at t = {t_end:g} s")
    table = Table(title=title)
    for col in ("state", "mean error", "MC std", "filter σ", "unit"):
        table.add_column(col, justify="right" if col != "state" else "left")
    for name, sl in layout.slices:
        block = rows[sl]
        label, k = display_unit(name, max(max(abs(r["sigma"]), abs(r["std"])) for r in block), layout)
        for r in block:
            table.add_row(r["state"], f"{r['mean'] * k:+.4g}", f"{r['std'] * k:.4g}", f"{r['sigma'] * k:.4g}", label)
    Console().print(table)


def print_covariance(P, title: str = "covariance", layout: StateLayout = LAYOUT) -> None:
    """σ per state and the correlation matrix of a covariance (n×n), in the units of every other
    table (each group's magnitude-chosen :func:`display_unit`: arcmin for a misalignment of 0.1°)."""
    from rich.console import Console
    from rich.table import Table

    P = np.asarray(P, dtype=float)
    sig = np.sqrt(np.diag(P))
    corr = P / np.outer(np.where(sig > 0, sig, 1), np.where(sig > 0, sig, 1))
    table = Table(title=title)
    table.add_column("state")
    table.add_column("σ", justify="right")
    for n in layout.names:
        table.add_column(n, justify="right")
    for i, n in enumerate(layout.names):
        g = layout.group_of(i)
        label, k = display_unit(g.name, float(sig[layout.slice(g)].max()), layout)
        cells = [f"{corr[i, j]:+.2f}" if i != j and abs(corr[i, j]) >= 0.005 else ("1" if i == j else "")
                 for j in range(layout.n)]
        table.add_row(n, f"{sig[i] * k:.3g} {label}", *cells)
    Console(width=170).print(table)
