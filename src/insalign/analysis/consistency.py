"""Consistency statistics and verdicts: pure functions of arrays, no file, no printing.

Definitions (``docs/plots-and-statistics.md``): for run r, record k and state i the
normalised squared error is ``q = (e_rki / σ_rki)²`` with ``e = x̂ − x`` and ``σ = √P_ii``
(SI, the units of the state layout, :mod:`insalign.core.states`). A results file stores only
``√diag P``, so the NEES of :func:`nees_diag` is the *diagonal* NEES ``Σ_i q`` over the states
of a group — equal to the true ``eᵀ P⁻¹ e`` only when P is diagonal; :func:`functional_nees`
is the full-covariance NEES of linear functionals of the error. ANEES is its mean over the N
runs; under the filter's own hypothesis ``N · ANEES ~ χ²(N · n)`` (Bar-Shalom, Li &
Kirubarajan §5.4): :func:`chi2_band`, the RMS-ratio band :func:`rms_ratio_band`, the ±kσ
containment :func:`containment_threshold` and the per-state :func:`verdicts`.

The velocity states are pessimistic by construction (the INS velocity is measured without
noise and R only regularises S): :func:`honest_groups` are the groups the verdicts judge.
:func:`display_unit` chooses the engineer unit every table and figure shows a group in.
"""

from __future__ import annotations

import math

import numpy as np

from insalign.core import units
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


#: Confidence of the ANEES / NEES bands shown in plots and tables (two-sided).
ANEES_LEVEL = 0.95

#: Confidence of the per-state spread test used by the verdict (two-sided).
VERDICT_LEVEL = 0.99

#: Containment multiple: the ±kσ envelope that should hold practically all error samples.
K_SIGMA = 3.0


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
    from scipy.stats import chi2  # here, not at the top: scipy.stats adds ≈ 0.5 s to every command's start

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

    Same rule as :func:`insalign.analysis.summary.summarize`: ρ at the last record, containment over every run and
    record after record 0.
    """
    err, sigma = np.asarray(err, dtype=float), np.asarray(sigma, dtype=float)
    n_runs = err.shape[0]
    first = 1 if err.shape[1] > 1 else 0
    rho = np.sqrt(normalised_squares(err[:, -1], sigma[:, -1]).mean(axis=0))
    inside = containment_fraction(err[:, first:], sigma[:, first:], k)
    return {"rms_ratio": rho, "inside_fraction": inside, "verdict": verdicts(rho, inside, n_runs, k)}


def display_unit(group: str, max_abs_si: float, layout: StateLayout = LAYOUT) -> tuple[str, float]:
    """Engineer unit for a group given the largest magnitude shown: (label, SI → display factor).

    Misalignment per :func:`insalign.core.units.misalignment_unit`; velocity in m/s, mm/s below
    0.1 m/s and µm/s below 0.1 mm/s (numbers of order 1–1000 need no axis multiplier);
    accelerometer bias in mg, or µg when everything shown is below 0.1 mg; the other groups in
    their ``display_unit`` (:mod:`insalign.core.states`).
    """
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


def finite_or_none(x):
    """``float(x)``, or None for None, NaN and ±inf (the JSON of the summary has no NaN)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def band_verdict(anees: float, band: tuple[float, float]) -> str:
    """``optimistic`` above the band, ``pessimistic`` below it, else ``consistent``."""
    if not math.isfinite(anees):
        return "undetermined"
    return "optimistic" if anees > band[1] else ("pessimistic" if anees < band[0] else "consistent")


def anees_block(nees: np.ndarray, n: int, draws: int) -> dict:
    """ANEES of per-run NEES values (N,) of an n-dimensional error with the band of ``draws``
    independent truths and, for reference, the band of as many draws as there are runs."""
    N = int(nees.size)
    a = float(nees.mean())
    band = chi2_band(n, draws)
    band_runs = chi2_band(n, N)
    return {"dimension": n, "anees": finite_or_none(a), "draws": draws, "band95": list(band),
            "verdict": band_verdict(a, band), "band95_independent_runs": list(band_runs),
            "verdict_independent_runs": band_verdict(a, band_runs)}


def functional_nees(err: np.ndarray, P: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Per run, the NEES of the functionals ``y = A e``: ``yᵀ (A P Aᵀ)⁻¹ y``; err (N, n), P (N, n, n),
    A (m, n). Invariant to the choice of basis of A's row space."""
    y = err @ A.T
    M = np.einsum("ij,rjk,lk->ril", A, P, A)
    return np.einsum("ri,ri->r", y, np.linalg.solve(M, y[..., None])[..., 0])
