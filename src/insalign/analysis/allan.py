"""Characterising an IMU from a static log: the overlapping Allan deviation of each channel with
its confidence intervals, and a fit of the simulator's noise model with uncertainties.

**The estimate.** For each channel, the overlapping Allan variance ``Â(τ)`` (the shared estimator
:func:`insalign.physics.allan.oavar_phase`) on log-spaced τ = m·T (4 per octave) from one sample
to a quarter of the log. Its 95 % interval comes from the equivalent degrees of freedom ν(τ)
(Greenhall's algorithm, :func:`insalign.physics.allan.edf_overlapping`) for the power-law noise
α that the *fitted model* has at that τ (the local slope μ = d ln A/d ln τ gives α = −μ − 1):
``ν Â/A ~ χ²(ν)``.

**The model** is the simulator's (:meth:`insalign.physics.imu_spec.SensorSpec.allan_variance`,
evaluated here through unit specs, term by term, so that the fit and the simulation cannot drift
apart), plus the two terms the simulator does not generate but real logs show::

    A(τ) = N²/τ + σ_GM² g(τ; τ_c) + K² τ/3   [+ 3 Q²/τ² (quantisation) + R² τ²/2 (rate ramp)]

with g the Gauss–Markov Allan variance of unit σ (:func:`insalign.physics.imu_spec.gm_allan_variance`).
Given τ_c the model is linear in c = (N², σ_GM², K², Q², R²): weighted least squares for c with
weights 1/Var(Â_i) of the latest model (not of the measured Â, which would pull the fit down),
τ_c by a one-dimensional search in ln τ_c, three times. Q and R are tried each on its own and
kept when they would be resolved (below) and are 3 σ above 0. The fit uses every second τ.
Generalised least squares with the full C below was tried first and dropped: whitening by a C
whose eigenvalues span 10 orders (neighbours correlated 0.9) turns small errors of the
correlation model into large errors of the estimate, and its intervals covered the truth in 13 of
20 seeds; the weighted fit with the sandwich covariance covered it in 19 and 20.

**The covariance of the Â (they are not independent).** Overlapping estimates at neighbouring τ
share their data: their correlation is close to 1 at τ ratios of 2^¼. Modelled as
``C_ij = ρ_ij √(V_i V_j)``:

* ``V_i = 2 A_i²/ν_i``, the variance of a χ² with Greenhall's ν_i at the model's α_i (exact for a
  power law, finite-length effects included), or the long-record variance below when larger (a
  Gauss–Markov bump is no power law: its estimates scatter 1.2–1.5× more than a flicker floor's,
  measured by Monte Carlo). The rate ramp is deterministic: it adds only its cross term with the
  noise, ``Var Â ≈ 2 (A_s² + 2 A_R A_s)/ν_s``;
* ``ρ_ij`` from the long-record (Gaussian, Whittle) approximation: the second differences
  d^m_k = x_{k+2m} − 2x_{k+m} + x_k of the phase have cross-spectrum H_m H_m'* S_x, so
  ``Cov(Â_m, Â_m') ∝ 2 Σ_k Cov(d^m_0, d^m'_k)² = 2 ∫ |H_m|² |H_m'|² S_x² df`` with
  ``|H_m(f)|² = 16 sin⁴(π f m)`` and S_x the model's phase spectrum (white FM, Gauss–Markov, RRW
  from their rate spectra, quantisation as white phase; aliasing and the record's edges are
  ignored in ρ — they are in V). The integral is taken on 1200 log-spaced cells with the
  oscillating factor averaged exactly over each cell (a product of cosines, each times its
  cell's sinc), so that ratios of m up to 10⁶ cost the same.

**The uncertainties.** The parameter covariance is the sandwich of the weighted fit,
``(JᵀWJ)⁻¹ JᵀWCWJ (JᵀWJ)⁻¹`` (J: derivatives of A in c and ln τ_c, W the weights): the covariance
of that estimator when the Â have the covariance C. A term of squared amplitude ĉ ± s has
ν_c = 2ĉ²/s² degrees of freedom; its 95 % interval is the χ²(ν_c) one,
``[ĉ ν_c/χ²_0.975, ĉ ν_c/χ²_0.025]``, and τ_c's is log-normal.

**Resolved or a bound** (the rule of issue 36): a term is resolved when at some τ with ν ≥ 10 its
asymptote is ≥ 50 % of the model's A and its interval excludes 0 — the χ²(ν_c) interval, whose
lower end is ≥ ĉ/5 when ν_c ≥ 2 (ĉ ≥ s) and tends to 0 below; else it is reported as its 95 %
upper bound from the profile χ² (:mod:`insalign.analysis.allan_profile`: the other terms re-fitted
≥ 0, τ_c free over a grid, the Δχ² calibrated to the sandwich), the same rule for every term.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from insalign.analysis.allan_covariance import correlation
from insalign.analysis.allan_profile import profile_bounds
from insalign.io.log_chunks import CHANNELS, StaticRecord
from insalign.io.logs import DataError
from insalign.physics.allan import chi2_ratio_interval, edf_overlapping, oavar_phase, octave_taus
from insalign.physics.imu_spec import (
    FLICKER_FLOOR,
    SensorSpec,
    gm_allan_variance,
    gm_sigma_from_bias_instability,
)

#: the terms of the fit, in the order of c
TERMS = ("white", "gm", "rrw", "quantisation", "ramp")
#: fewest degrees of freedom at a τ that resolves a term, and its least share of A there (issue 36)
RESOLVE_EDF = 10.0
RESOLVE_SHARE = 0.5
#: a resolved term's estimate is at least this many of its σ (ν_c = 2ĉ²/s² ≥ 2)
MIN_Z = 2.0
#: one-sided 95 % normal quantile (upper bounds) and two-sided (τ_c)
Z_BOUND = 1.6448536269514722
Z_TWO = 1.959963984540054
#: the longest τ as a fraction of the log (the estimate still averages n/2 second differences)
LONGEST = 0.25
#: τ_c of the profile bounds' grid, from a third of the shortest τ to three times the longest
PROFILE_TAU_C = 121
#: σ_GM = this × B (the simulator's convention, imu_spec)
GM_PER_B = float(gm_sigma_from_bias_instability(1.0))


@dataclass
class Term:
    """One fitted noise term of a channel, SI (N: rad/√s or (m/s)/√s; σ_GM, B: rad/s or m/s²;
    τ_c: s; K: rad/s/√s or (m/s²)/√s; Q: rad or m/s; R: rad/s² or m/s³)."""

    name: str
    value: float                      #: the estimate (≥ 0; NaN when not fitted)
    low: float                        #: 95 % interval (resolved) or 0
    high: float                       #: 95 % interval, or the 95 % upper bound
    resolved: bool
    edf: float = math.nan             #: degrees of freedom of the squared amplitude (2ĉ²/s²)

    @property
    def bound(self) -> float | None:
        """The 95 % upper bound of an unresolved term (None when resolved)."""
        return None if self.resolved else self.high


@dataclass
class ChannelFit:
    """The Allan deviation of one channel and the fitted model (SI)."""

    channel: str
    taus_s: np.ndarray                #: averaging times, s
    adev: np.ndarray                  #: overlapping Allan deviation (rate unit)
    adev_low: np.ndarray              #: its 95 % interval
    adev_high: np.ndarray
    edf: np.ndarray                   #: equivalent degrees of freedom at each τ
    terms: dict[str, Term]            #: white, gm_sigma, gm_tau_s, bias_instability, rrw, quantisation, ramp
    floor: Term                       #: the flicker floor: min ADEV / 0.664, with its χ² interval
    chi2: float                       #: GLS χ² of the fit
    dof: int                          #: points − parameters
    c: np.ndarray = field(repr=False, default=None)      #: (5,) squared amplitudes
    cov: np.ndarray = field(repr=False, default=None)    #: (6, 6) covariance of (c, ln τ_c)
    used: np.ndarray = field(repr=False, default=None)   #: (5,) the terms of the model kept

    def model_avar(self, taus=None) -> np.ndarray:
        """The fitted Allan variance at ``taus`` (s; default the measured ones)."""
        taus = self.taus_s if taus is None else np.asarray(taus, float)
        tau_c = self.terms["gm_tau_s"].value
        return term_basis(taus, tau_c if math.isfinite(tau_c) else 1.0) @ np.where(self.used, self.c, 0.0)

    def term_avar(self, name: str, taus) -> np.ndarray:
        """One term's asymptote (its Allan variance) at ``taus``, from the *estimate*."""
        k = TERMS.index(name)
        tau_c = self.terms["gm_tau_s"].value
        return term_basis(np.asarray(taus, float), tau_c if math.isfinite(tau_c) else 1.0)[:, k] * max(self.c[k], 0.0) \
            * bool(self.used[k])


# --------------------------------------------------------------------------------------------- the model

def term_basis(taus: np.ndarray, tau_c: float) -> np.ndarray:
    """(len τ, 5) Allan variance of each term at unit squared amplitude: white, RRW and GM through
    the simulator's :class:`SensorSpec` (one channel of a unit spec), then quantisation, ramp."""
    taus = np.asarray(taus, float)
    one, zero = np.ones(6), np.zeros(6)
    white = SensorSpec(one, zero, np.full(6, np.inf), zero, zero, zero, zero, zero).allan_variance(taus)[:, 0]
    rrw = SensorSpec(zero, zero, np.full(6, np.inf), one, zero, zero, zero, zero).allan_variance(taus)[:, 0]
    gm = gm_allan_variance(1.0, tau_c, taus)
    return np.column_stack([white, gm, rrw, 3.0 / taus**2, taus**2 / 2.0])


def _dbasis_dlntau(taus: np.ndarray, tau_c: float) -> np.ndarray:
    """∂g/∂ln τ_c of the unit GM term (central difference, relative step 1e-4)."""
    h = 1e-4
    return (gm_allan_variance(1.0, tau_c * math.exp(h), taus) - gm_allan_variance(1.0, tau_c * math.exp(-h), taus)) \
        / (2 * h)


def _alphas(taus: np.ndarray, avar: np.ndarray) -> np.ndarray:
    """Power-law α at each τ from the local slope μ of A (α = −μ − 1; μ < −1.75: white PM, 2)."""
    lt, la = np.log(taus), np.log(np.maximum(avar, 1e-300))
    mu = np.gradient(la, lt) if len(taus) > 1 else np.array([-1.0])
    alpha = np.clip(np.round(-mu - 1.0), -2, 1)
    return np.where(mu < -1.75, 2, alpha).astype(int)


@functools.lru_cache(maxsize=4096)
def _edf(alpha: int, m: int, n_phase: int) -> float:
    return edf_overlapping(alpha, m, n_phase)


# --------------------------------------------------------------------------------------------- the fit

def _wls(y: np.ndarray, B: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted least squares ``y ≈ B c`` with weights w (1/variance), columns scaled to unit
    norm (the terms differ by 20 orders of magnitude): (c, Σ w r²)."""
    sw = np.sqrt(w)
    Bw = B * sw[:, None]
    scale = np.linalg.norm(Bw, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    c = np.linalg.lstsq(Bw / scale, y * sw, rcond=None)[0] / scale
    r = (y - B @ c) * sw
    return c, float(r @ r)


def _sandwich(J: np.ndarray, w: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Covariance of the weighted-least-squares estimate when the data have covariance C:
    ``(JᵀWJ)⁻¹ JᵀWCWJ (JᵀWJ)⁻¹``, W = diag(w), the columns of J scaled to unit norm first."""
    Jw = J * w[:, None]
    scale = np.linalg.norm(J * np.sqrt(w)[:, None], axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    Js, Jws = J / scale, Jw / scale
    A = np.linalg.pinv(Js.T @ Jws, rcond=1e-13, hermitian=True)
    return A @ (Jws.T @ C @ Jws) @ A / np.outer(scale, scale)


def _best_tau_c(y, taus, w, use, grid) -> tuple[float, np.ndarray, float]:
    """τ_c of least weighted χ² (a grid in ln τ_c, then a golden-section refinement) with the
    terms ``use`` (bool (5,)): (τ_c, c, χ²)."""
    def chi2(lt):
        c, x2 = _wls(y, term_basis(taus, math.exp(lt))[:, use], w)
        return x2, c

    values = [chi2(lt)[0] for lt in grid]
    k = int(np.argmin(values))
    lo, hi = grid[max(0, k - 1)], grid[min(len(grid) - 1, k + 1)]
    g = (math.sqrt(5) - 1) / 2
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    fa, fb = chi2(a)[0], chi2(b)[0]
    for _ in range(30):
        if fa < fb:
            hi, b, fb = b, a, fa
            a = hi - g * (hi - lo)
            fa = chi2(a)[0]
        else:
            lo, a, fa = a, b, fb
            b = lo + g * (hi - lo)
            fb = chi2(b)[0]
    lt = 0.5 * (lo + hi)
    x2, cu = chi2(lt)
    c = np.zeros(5)
    c[use] = cu
    return math.exp(lt), c, x2


def _model_weights(taus, m, n_phase, c, tau_c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(model A, ν at each τ, the variance of Â) under the model c, τ_c. The rate ramp is
    deterministic: with A = A_s + A_R (noise + ramp), Var Â ≈ 2 (A_s² + 2 A_R A_s)/ν_s, ν_s of the
    noise alone (the ramp adds no spread of its own, only its cross term with the noise)."""
    model = term_basis(taus, tau_c) @ c
    model = np.maximum(model, 1e-12 * np.max(np.abs(model)))
    ramp = term_basis(taus, tau_c)[:, 4] * max(c[4], 0.0)
    noise = np.maximum(model - ramp, 1e-12 * np.max(model))
    edf = np.array([_edf(int(a), int(mj), n_phase) for a, mj in zip(_alphas(taus, noise), m, strict=True)])
    var = 2.0 * (noise**2 + 2.0 * ramp * noise) / edf
    return model, 2.0 * model**2 / var, var


def _ramp_inflation(taus, c, tau_c) -> np.ndarray:
    """1 + 2 A_R/A_s: the noise-only variance of Â times this is its variance with the ramp."""
    B = term_basis(taus, tau_c)
    ramp = B[:, 4] * max(c[4], 0.0)
    noise = np.maximum(B[:, :4] @ np.maximum(c[:4], 0.0), 1e-300)
    return 1.0 + 2.0 * ramp / noise


def _param_covariance(taus, m, dt, c, tau_c, w, use, *, var, len_log):
    """(6, 6) covariance of (c, ln τ_c) of the fit with the terms ``use`` (sandwich with the model's
    covariance of the Â); a term left out gets the variance it has in the fit with every term.
    Returns (cov, the variances of the Â used, their covariance C)."""
    rho, var_long = correlation(m, dt, c, tau_c, len_log)
    # Greenhall's ν is exact for a power law with the record's edges; the long-record value sees the
    # model's own spectrum (a Gauss–Markov bump is no power law): the larger variance of the two
    var = np.maximum(var, var_long * _ramp_inflation(taus, c, tau_c))
    C = rho * np.sqrt(np.outer(var, var))
    J = np.column_stack([term_basis(taus, tau_c), _dbasis_dlntau(taus, tau_c) * c[1]])
    cov = np.full((6, 6), np.nan)
    keep = np.r_[use, c[1] > 0]
    cov[np.ix_(keep, keep)] = _sandwich(J[:, keep], w, C)
    wide = np.r_[np.ones(5, bool), c[1] > 0]
    cov_wide = np.full((6, 6), np.nan)
    cov_wide[np.ix_(wide, wide)] = _sandwich(J[:, wide], w, C)
    for k in np.flatnonzero(~use):
        cov[k, k] = cov_wide[k, k]
    return cov, var, C


def fit_channel(avar: np.ndarray, m: np.ndarray, dt: float, n: int, quantisation: bool = True,
                ramp: bool = True) -> tuple[np.ndarray, float, np.ndarray, float, np.ndarray]:
    """Fit the model to the overlapping Allan variance ``avar`` at averaging factors ``m``:
    weighted least squares with the model's variances (iterated), the sandwich covariance with
    the model's correlations (module docstring).

    Parameters
    ----------
    avar : numpy.ndarray
        Measured Allan variance (rate unit²) at τ = m·dt.
    m : numpy.ndarray
        Averaging factors (samples).
    dt : float
        Sample period, s.
    n : int
        Samples of the log.
    quantisation, ramp : bool
        Try the quantisation and rate-ramp terms (each kept when it would be resolved: 3 σ above 0
        and ≥ 50 % of A at a τ with ν ≥ 10).

    Returns
    -------
    (c, tau_c, cov, chi2, edf, use, bounds)
        Squared amplitudes (5,) (a term left out: its estimate in the fit with every term),
        τ_c (s), covariance (6, 6) of (c, ln τ_c), the weighted χ², ν at each τ, the terms
        kept (bool (5,)) and each term's 95 % profile-χ² upper bound (5,) (squared amplitudes).
    """
    taus = m * dt
    n_phase = n + 1
    grid = np.linspace(math.log(taus[0] / 3), math.log(taus[-1] * 3), 40)
    use = np.array([True, True, True, False, False])
    # start: the measured values as their own scale, then the model's (a measured value that
    # fell low would otherwise pull the fit down)
    edf0 = np.array([_edf(int(a), int(mj), n_phase) for a, mj in zip(_alphas(taus, avar), m, strict=True)])
    w = edf0 / (2.0 * avar**2)

    def iterate(use, w, times=3):
        use = use.copy()
        for _ in range(times):
            tau_c, c, x2 = _best_tau_c(avar, taus, w, use, grid)
            # no negative variance in the model: a term fitted below 0 leaves it (its bound comes
            # from the fit with every term), the rest is fitted again
            while (c[use] < 0).any() and use.sum() > 1:
                use[np.flatnonzero(use)[int(np.argmin(c[use]))]] = False
                tau_c, c, x2 = _best_tau_c(avar, taus, w, use, grid)
            _model, _edf_m, var = _model_weights(taus, m, n_phase, c, tau_c)
            w = 1.0 / var
        return tau_c, c, x2, w, var, use

    tau_c, c, x2, w, var, use = iterate(use, w)
    for k, wanted in ((3, quantisation), (4, ramp)):
        if not wanted:
            continue
        trial = use.copy()
        trial[k] = True
        t2, c2, x22, w2, var2, trial = iterate(trial, w, 2)
        if not trial[k]:
            continue
        cov2, v2, _ = _param_covariance(taus, m, dt, c2, t2, w2, trial, var=var2, len_log=n)
        model2 = np.maximum(term_basis(taus, t2) @ c2, 1e-300)
        strong = (2.0 * model2**2 / v2 >= RESOLVE_EDF) & (term_basis(taus, t2)[:, k] * c2[k] >= RESOLVE_SHARE * model2)
        # kept when it would be resolved (and 3 σ above 0): a random walk over a short log looks like
        # a ramp at its longest τ, where ν is small
        if c2[k] > 3.0 * math.sqrt(max(cov2[k, k], 0.0)) and strong.any():
            use, tau_c, c, x2, w, var = trial, t2, c2, x22, w2, var2
    cov, var, C = _param_covariance(taus, m, dt, c, tau_c, w, use, var=var, len_log=n)
    dropped = ~use[:3]
    if dropped.any():
        # a basic term fitted below 0 left the model, but the data do not say it is absent: a kept
        # term is only as certain as it is in the fit that still holds the dropped one (at the τ_c
        # of that fit) — else a short log's Gauss–Markov bump, dropped, reappears as a "resolved"
        # random walk whose interval excludes the truth
        # random walk; the Gauss–Markov term at its best τ_c and across the τ_c grid (below its peak
        # a bump rises as a random walk does: only its turnover inside the record separates them)
        full = use.copy()
        full[:3] = True
        t_best = _best_tau_c(avar, taus, w, full, grid)[0]
        for t_full in (t_best, *np.exp(grid[::4]), math.exp(grid[-1])):
            c_full = np.zeros(5)
            c_full[full] = _wls(avar, term_basis(taus, t_full)[:, full], w)[0]
            cov_full, _, _ = _param_covariance(taus, m, dt, np.maximum(c_full, 0.0), t_full, w, full, var=var,
                                            len_log=n)
            for k in np.flatnonzero(use):
                # at the τ_c fitted every kept term; across the grid the random walk only (a bump at
                # another τ_c is another term: below the record's τ it is white noise, which stays N)
                if math.isfinite(cov_full[k, k]) and (t_full == t_best or k == 2):
                    cov[k, k] = max(cov[k, k], cov_full[k, k])
    c_wide = _wls(avar, term_basis(taus, tau_c), w)[0]
    model = np.maximum(term_basis(taus, tau_c) @ c, 1e-300)
    # every term's 95 % upper bound from the profile χ² (the others re-fitted, τ_c free)
    grid_fine = np.r_[np.linspace(grid[0], grid[-1], PROFILE_TAU_C), math.log(tau_c)]
    bases = np.stack([term_basis(taus, math.exp(lt)) for lt in grid_fine])
    model_terms = use.copy()
    model_terms[:3] = True
    bounds = profile_bounds(avar, w, C, bases, model_terms, list(range(5)))
    return np.where(use, c, c_wide), tau_c, cov, x2, 2.0 * model**2 / var, use, bounds


# --------------------------------------------------------------------------------------------- a channel

def _interval(c: float, s: float) -> tuple[float, float, float]:
    """95 % χ² interval of a squared amplitude ĉ ± s (ν = 2ĉ²/s²), as amplitudes: (low, high, ν)."""
    from scipy.stats import chi2

    if not (c > 0 and s > 0 and math.isfinite(s)) or 2.0 * c * c / (s * s) < 0.5:
        return 0.0, math.sqrt(max(c, 0.0) + Z_BOUND * (s if math.isfinite(s) else 0.0)), math.nan
    nu = 2.0 * c * c / (s * s)
    return math.sqrt(c * nu / chi2.ppf(0.975, nu)), math.sqrt(c * nu / chi2.ppf(0.025, nu)), nu


def characterise_channel(rec: StaticRecord, c_index: int, name: str, detrend: bool = False,
                         per_octave: int = 4) -> ChannelFit:
    """The Allan deviation and the fit of channel ``c_index`` of a static record.

    Parameters
    ----------
    rec : StaticRecord
        The log (rate and specific force in body axes, SI).
    c_index : int
        Channel 0…5: gyro x, y, z (rad/s), accel x, y, z (m/s²).
    name : str
        The channel's label.
    detrend : bool
        Take each channel's least-squares line out first (a temperature drift; the ramp term is
        then not fitted).
    per_octave : int
        Averaging times per factor of 2.

    Returns
    -------
    ChannelFit
    """
    dt, n = rec.dt_s, rec.n
    x = rec.phase(c_index, detrend=detrend)
    taus = octave_taus(dt, n, per_octave=per_octave, longest=LONGEST)
    m = np.unique(np.round(taus / dt).astype(np.int64))
    avar = np.array([oavar_phase(x, int(mj), dt) for mj in m])
    del x
    ok = avar > 0
    if ok.sum() < 4:
        raise DataError(f"{rec.path}: {name}: the same value throughout (a stuck or missing channel): "
                        "nothing to characterise")
    return fit_adev(avar[ok], m[ok], dt, n, name, detrend=detrend)


def fit_adev(avar: np.ndarray, m: np.ndarray, dt: float, n: int, name: str, detrend: bool = False) -> ChannelFit:
    """The fit, intervals and bounds of one channel from its overlapping Allan variance (the part of
    :func:`characterise_channel` after the estimate).

    Parameters
    ----------
    avar : numpy.ndarray
        Overlapping Allan variance (rate unit², > 0) at τ = m·dt, m increasing.
    m : numpy.ndarray
        Averaging factors, samples.
    dt : float
        Sample period, s.
    n : int
        Samples of the log.
    name : str
        The channel's label.
    detrend : bool
        The log was detrended (the ramp term is then not fitted).

    Returns
    -------
    ChannelFit
    """
    # the fit on every second τ (and the last): neighbours at 2^¼ are correlated ≈ 0.9 and add
    # little, but four times the pairs of the covariance
    sub = np.unique(np.r_[np.arange(0, len(m), 2), len(m) - 1])
    c, tau_c, cov, x2, _, use, bounds = fit_channel(avar[sub], m[sub], dt, n, ramp=not detrend)
    taus = m * dt
    model = np.maximum(term_basis(taus, tau_c) @ np.where(use, c, 0.0), 1e-300)
    var = _model_weights(taus, m, n + 1, np.where(use, c, 0.0), tau_c)[2]
    var = np.maximum(var, correlation(m, dt, np.where(use, c, 0.0), tau_c, n, diagonal=True)
                     * _ramp_inflation(taus, np.where(use, c, 0.0), tau_c))
    edf = 2.0 * model**2 / var
    d = np.diag(cov)[:5]
    s = np.where(np.isfinite(d) & (d > 0), np.sqrt(np.where(d > 0, d, 1.0)), np.inf)   # degenerate: no σ
    share = np.column_stack([term_basis(taus, tau_c)[:, k] * max(c[k], 0.0) for k in range(5)]) / model[:, None]
    strong = (edf[:, None] >= RESOLVE_EDF) & (share >= RESOLVE_SHARE)
    adev = np.sqrt(avar)
    ratio = np.array([chi2_ratio_interval(e) for e in edf])
    terms = {}
    for k, key in enumerate(TERMS):
        lo, hi, nu = _interval(c[k], s[k])
        # "its 95 % interval excludes 0": the χ²(ν_c) interval reported, whose lower end is a
        # fifth of ĉ or more from ν_c = 2 (ĉ ≥ s) on and tends to 0 below
        resolved = bool(use[k] and strong[:, k].any() and c[k] >= MIN_Z * s[k])
        if not resolved:                          # the profile-χ² bound (allan_profile); the
            # linearised one only if no parabola curves (a column the others span exactly)
            lo, hi = 0.0, math.sqrt(bounds[k] if math.isfinite(bounds[k]) else max(c[k], 0.0) + Z_BOUND * s[k])
        terms[key] = Term(key, math.sqrt(max(c[k], 0.0)), lo, hi, resolved, nu)
    gm = terms.pop("gm")
    terms["gm_sigma"] = gm
    s_lt = math.sqrt(cov[5, 5]) if math.isfinite(cov[5, 5]) and cov[5, 5] > 0 else math.inf
    terms["gm_tau_s"] = Term("gm_tau_s", tau_c, tau_c * math.exp(-Z_TWO * s_lt) if gm.resolved else 0.0,
                             tau_c * math.exp(Z_TWO * s_lt) if gm.resolved else math.inf, gm.resolved)
    terms["bias_instability"] = Term("bias_instability", gm.value / GM_PER_B, gm.low / GM_PER_B, gm.high / GM_PER_B,
                                     gm.resolved, gm.edf)
    # the flicker floor: the minimum of the ADEV / 0.664 when the minimum is inside the τ measured
    # (with ν ≥ 10), else a bound: the least upper end of the intervals / 0.664
    j = int(np.argmin(adev))
    inside = 0 < j < len(adev) - 1 and edf[j] >= RESOLVE_EDF
    floor = Term("flicker_floor", adev[j] / FLICKER_FLOOR, adev[j] * ratio[j, 0] / FLICKER_FLOOR if inside else 0.0,
                 (adev[j] * ratio[j, 1] if inside else float(np.min(adev * ratio[:, 1]))) / FLICKER_FLOOR,
                 bool(inside), float(edf[j]))
    return ChannelFit(name, taus, adev, adev * ratio[:, 0], adev * ratio[:, 1], edf, terms, floor, x2,
                      int(len(sub) - 1 - use.sum() - (c[1] > 0)), c, cov, use)


def characterise(rec: StaticRecord, detrend: bool = False, progress=None) -> list[ChannelFit]:
    """:func:`characterise_channel` of the six channels.

    Parameters
    ----------
    rec : StaticRecord
        The log: body-axis rate (rad/s) and specific force (m/s²).
    detrend : bool
        Take each channel's least-squares line out first.
    progress : callable, optional
        ``progress(done, 6)`` after each channel.

    Returns
    -------
    list of ChannelFit
        gyro x, y, z, accel x, y, z.
    """
    out = []
    for c in range(6):
        out.append(characterise_channel(rec, c, CHANNELS[c], detrend=detrend))
        if progress is not None:
            progress(c + 1, 6)
    return out


#: the start of a log compared with the rest for a turn-on transient: this long, s (at most a tenth)
TRANSIENT_S = 300.0
#: a start whose mean is this many σ (of the fitted model at that averaging time) off the rest
TRANSIENT_SIGMAS = 5.0


def transient_warnings(rec: StaticRecord, fits: list[ChannelFit], trimmed: bool = False) -> list[str]:
    """A turn-on transient: the mean of the log's first :data:`TRANSIENT_S` (or tenth) against the
    mean of the next as long, in σ of that difference under the fitted model (two adjacent averages
    over τ differ by 2 A(τ) in variance: the Allan variance's own definition).

    Parameters
    ----------
    rec : StaticRecord
        The log (SI, body axes).
    fits : list of ChannelFit
        Its six fits (:func:`characterise`).
    trimmed : bool
        The start was trimmed already (the advice then says: trim more).

    Returns
    -------
    list of str
        One line per channel beyond :data:`TRANSIENT_SIGMAS`.
    """
    k = max(2, min(int(TRANSIENT_S / rec.dt_s), rec.n // 10))
    first = np.concatenate([b[: 2 * k] for b in rec.blocks[: 2 * k // len(rec.blocks[0]) + 2]])[: 2 * k]
    head = first[:k].mean(axis=0, dtype=np.float64)
    rest = first[k:].mean(axis=0, dtype=np.float64)
    out = []
    tau = k * rec.dt_s
    for c, fit in enumerate(fits):
        sigma = math.sqrt(2.0 * float(fit.model_avar([tau])[0]))
        z = abs(head[c] - rest[c]) / sigma if sigma > 0 else 0.0
        if z > TRANSIENT_SIGMAS:
            out.append(f"{fit.channel}: the first {tau:.4g} s differ from the rest by {z:.3g} σ of the fitted "
                       "model: a turn-on transient? "
                       + ("trim more (--trim-s)" if trimmed else "drop it with --trim-s"))
    return out


def constant_errors(rec: StaticRecord, latitude_deg: float, height_m: float) -> dict:
    """What the mean of a static log says about the constant errors at a known site, without the
    attitude (engineers' units, names with their unit): |f̄| − g; the gyro's mean along the vertical
    (the direction of f̄) less the Earth rate's vertical Ω sin φ; its horizontal magnitude less
    Ω cos φ (a lower bound of the horizontal bias, the heading being unknown).

    Parameters
    ----------
    rec : StaticRecord
        The log: body-axis rate (rad/s) and specific force (m/s²).
    latitude_deg : float
        Geodetic latitude of the site, deg.
    height_m : float
        Height above the ellipsoid, m.

    Returns
    -------
    dict
        ``accel_norm_minus_g_mg``, ``gyro_vertical_bias_dph``, ``gyro_horizontal_excess_dph``.
    """
    from insalign.core import earth, units  # start-up: only with a site

    lat = math.radians(latitude_deg)
    g = earth.normal_gravity(lat, height_m)
    w, f = rec.mean[0:3], rec.mean[3:6]
    up = f / np.linalg.norm(f)                    # at rest the accelerometers sense −g: "up"
    w_up = float(w @ up)
    w_h = float(np.linalg.norm(w - w_up * up))
    return {"accel_norm_minus_g_mg": (float(np.linalg.norm(f)) - g) / units.MILLI_G,
            "gyro_vertical_bias_dph": (w_up - earth.OMEGA_IE * math.sin(lat)) / units.DEG_PER_HOUR,
            "gyro_horizontal_excess_dph": (w_h - earth.OMEGA_IE * math.cos(lat)) / units.DEG_PER_HOUR}
