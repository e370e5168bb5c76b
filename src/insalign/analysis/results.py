"""Reading a results file for the analysis: the one reader on the analysis side.

Everything is read in SI from the finished, healthy runs (``runs/done`` and not
``runs/failed_record``): the across-run moments (``stats/`` when they were computed from
exactly these runs, else recomputed), one block-wise pass of the normalised errors
(:class:`Consistency`), the state layout, the stored scenario and the kind of truth, the TRIAD
steady state Ψ_ss (rad, NED) of a one-attitude velocity-only file and what the full-covariance
judgement needs at the last record (:class:`FinalRecord`). Run datasets are read in time
blocks bounded by :data:`READ_BUDGET_BYTES`. :func:`analyse` gathers it all into an
:class:`Analysis`; the judgement itself is :mod:`insalign.analysis.summary`.

Two things decide which tests mean anything for a file (:func:`insalign.analysis.summary.experiment`):

* **the truth** (:func:`truth_of`) — with ``truth_mode: fixed`` the bias and drift are the same
  in every run, so the N runs share one draw of the truth: the part of the error the truth sets
  (the whole error along the unobservable combinations, and whatever of the prior an observable
  direction has not yet forgotten) is common to the runs, and ``χ²(N·n)`` bands, which assume N
  independent draws, do not apply. The band of one draw, ``χ²(n)``, contains the N-run band
  and holds whatever the split between common offset and run-to-run noise; it is the band used
  for fixed truth. With ``truth_mode: drawn`` the runs are independent draws and every band
  applies.
* **the velocity measurement** — the INS velocity is measured without noise
  (``ins.velocity_noise_mps: 0``) and R only regularises S, so the velocity states are
  pessimistic by construction. Verdicts are given on the other groups (selected by the state
  layout, :func:`insalign.analysis.consistency.honest_groups`) next to the all-state values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import yaml

from insalign.analysis.consistency import ANEES_LEVEL, K_SIGMA, across_run_moments, chi2_band, normalised_squares
from insalign.core.schema import STATS_MOMENTS, STATS_STATE_MOMENTS
from insalign.core.states import LAYOUT, StateLayout, layout_from_names
from insalign.core.text import plural
from insalign.io.store import ResultsError, aiding_names
from insalign.physics.triad import steady_state_misalignment

#: Memory bound for one block of run data read from a results file (all arrays of a block).
READ_BUDGET_BYTES = 64 * 2**20


def file_error(f, what: str):
    """A :class:`insalign.io.store.ResultsError` naming the file: ``<file>: <what>``."""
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


def _attr(f, key, default=None):
    v = f.attrs.get(key, default)
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, np.generic):
        v = v.item()
    return v


def stored_scenario(f) -> dict:
    """The scenario stored in the file (``config_yaml``) as a dict ({} if absent or unreadable)."""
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


def is_moving(scenario_or_config) -> bool:
    """Several attitudes held in turn (``motion.kind: positions``): no single-attitude steady state."""
    m = scenario_or_config.get("motion") if isinstance(scenario_or_config, dict) else \
        getattr(scenario_or_config, "motion", None)
    if m is None:
        return False
    kind, pos = (m.get("kind"), m.get("positions") or []) if isinstance(m, dict) else (m.kind, m.positions)
    return kind == "positions" and len(pos) > 1


def site_steady_state(site, accel_bias_body=None, gyro_drift_body=None) -> np.ndarray:
    """Ψ_ss (rad, NED) of :func:`insalign.physics.triad.steady_state_misalignment` for the
    ``site/`` group of a results file (``gravity_mps2``, ``latitude_rad``, ``C_body_from_ned``,
    ``earth_rate_ned_rps``).

    ``accel_bias_body`` / ``gyro_drift_body`` (SI, body) default to the scenario's
    ``site/accel_bias_body_mps2`` / ``site/gyro_drift_body_rps``; :func:`analyse` passes the mean
    over runs of the true values at record 0, which equals them unless bias and drift are
    drawn per run (Ψ_ss is linear in ∇, ε, so the line is then that of the mean error).
    """
    bias = site["accel_bias_body_mps2"][...] if accel_bias_body is None else accel_bias_body
    drift = site["gyro_drift_body_rps"][...] if gyro_drift_body is None else gyro_drift_body
    return steady_state_misalignment(site["C_body_from_ned"][...], bias, drift, site["gravity_mps2"][()],
                                     site["latitude_rad"][()], site["earth_rate_ned_rps"][...])


def _prior(f, rows) -> np.ndarray:
    if "site" in f and "P0" in f["site"]:
        return np.asarray(f["site/P0"][...], dtype=float)
    return np.asarray(f["runs/P0"][...], dtype=float)[rows].mean(axis=0)


@dataclass
class FinalRecord:
    """What the full-covariance judgement (:func:`insalign.analysis.summary.final_consistency`)
    reads from a file, for the finished runs: the posterior error (N, n) and covariance
    (N, n, n) at the last record (SI), the stored scenario (``config_yaml``, as stored) and P(0)
    (n, n). The scenario and P(0) are read ahead of their use; a failure to read either is kept
    in ``config_error`` / ``P0_error`` and raised where the value is used."""

    err: np.ndarray
    P: np.ndarray
    config_yaml: object = None
    config_error: Exception | None = None
    P0: np.ndarray | None = None
    P0_error: Exception | None = None


def read_final(f, rows: np.ndarray) -> FinalRecord | None:
    """The :class:`FinalRecord` of a file; None without ``runs/P_post_final`` or when the final
    errors or covariances are not all finite."""
    if "runs" not in f or "P_post_final" not in f["runs"]:
        return None
    e = np.asarray(f["runs/error_post"][:, -1, :])[rows]
    P = np.asarray(f["runs/P_post_final"][...])[rows]
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(e))):
        return None
    out = FinalRecord(err=e, P=P)
    try:
        out.config_yaml = f.attrs["config_yaml"]
    except Exception as err:  # noqa: BLE001 - raised where the scenario is used (final_consistency)
        out.config_error = err
    try:
        out.P0 = _prior(f, rows)
    except Exception as err:  # noqa: BLE001 - raised where P(0) is used (final_consistency)
        out.P0_error = err
    return out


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
    layout: StateLayout = LAYOUT
    truth: str = "fixed"                #: "fixed" (one bias/drift for every run) or "drawn"
    truth_from: str = ""                #: where ``truth`` was read
    config: dict = field(default_factory=dict)   #: the stored scenario (``config_yaml``), parsed
    final: FinalRecord | None = None    #: the last record for the full-covariance judgement, or None
    final_error: Exception | None = None  #: why :attr:`final` could not be read (reported by the summary)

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
        runs = (plural(self.n_runs, "run") if not self.partial
                else f"{self.n_runs} of {self.runs_planned} runs finished")
        others = "".join(f", {name.replace('_', ' ')} on" for name in a.get("aiding", ())
                         if name not in ("velocity", "magnetometer"))
        return (f"{a['name']}: {str(a['filter_kind']).upper()}, {runs}, "
                f"magnetometer {'on' if a['magnetometer'] else 'off'}{others}")


def analyse(f, budget: int = READ_BUDGET_BYTES) -> Analysis:
    """Read an open results file (``store.open_results``) into an :class:`Analysis`."""
    rows = finished_runs(f)
    try:
        time_s = np.asarray(f["time_s"][...], dtype=float)
        attrs = {"name": str(_attr(f, "name", "results")), "filter_kind": str(_attr(f, "filter_kind", "?")),
                 "magnetometer": "magnetometer" in aiding_names(f), "aiding": aiding_names(f)}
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
    if attrs["aiding"] == ("velocity",) and not is_moving(config):   # the one-attitude, velocity-only Ψ_ss
        t0 = moments["truth_mean"][0]
        bias, drift = t0[layout.slice("accel_bias")], t0[layout.slice("gyro_drift")]
        ok = np.all(np.isfinite(bias)) and np.all(np.isfinite(drift))
        try:
            psi_ss = site_steady_state(site, bias if ok else None, drift if ok else None)
        except (KeyError, OSError, TypeError, ValueError):
            raise file_error(f, "site/ group incomplete or unreadable") from None
    post = scan_consistency(f, rows, "post", budget=budget)
    an = Analysis(path=str(getattr(f, "filename", "")), attrs=attrs, time_s=time_s, rows=rows,
                  runs_planned=planned, moments=moments, post=post, psi_ss=psi_ss, layout=layout, truth=truth,
                  truth_from=truth_from, config=config)
    try:
        an.final = read_final(f, rows)
    except Exception as err:  # noqa: BLE001 - an old or foreign file must not break the summary
        an.final_error = err
    return an
