"""The overlapping Allan deviation of a sampled rate and its equivalent degrees of freedom: the
estimator shared by ``align imu --allan`` (:mod:`insalign.io.imu_export`, a simulated log) and
``align characterise`` (:mod:`insalign.analysis.allan`, a recorded one). The theory it is compared
with is :meth:`insalign.physics.imu_spec.SensorSpec.allan_variance`.

The estimator is the overlapping Allan variance of NIST SP 1065 eq. (11) on the phase
``x_i = Σ_{j<i} y_j T`` (the integrated rate, an angle or a velocity)::

    σ²(mT) = Σ_{i=0}^{n−2m} (x_{i+2m} − 2 x_{i+m} + x_i)² / (2 (mT)² (n + 1 − 2m))

the same numbers as ``allantools.oadev`` (to rounding, ``tests/test_characterise.py``),
computed in blocks so that the temporaries of one averaging time stay a few MB whatever the length
of the log (allantools forms three arrays of the log's length per τ).
"""

from __future__ import annotations

import math

import numpy as np

#: fewest samples of an Allan deviation: averaging times from 1 sample to n/10 samples
ALLAN_MIN_SAMPLES = 100
#: samples per block of the second differences: one 64 kB buffer, in cache (3× faster than
#: whole-array temporaries, measured)
BLOCK = 1 << 13


def octave_taus(dt_s: float, n: int, per_octave: int = 4, longest: float = 0.1) -> np.ndarray:
    """Averaging times m·T from 1 sample to ``longest`` × n samples, ``per_octave`` per factor of 2.

    Parameters
    ----------
    dt_s : float
        Sample period T, s.
    n : int
        Number of rate samples.
    per_octave : int
        Averaging times per factor of 2.
    longest : float
        Largest m as a fraction of n (0.1: ``align imu --allan``; at most 0.25 for an estimate
        that still averages n/2 second differences).

    Returns
    -------
    numpy.ndarray
        Averaging times, s (distinct whole numbers of samples).
    """
    m_max = max(1, int(n * longest))
    m = np.unique(np.round(2.0 ** np.arange(0, math.log2(m_max) + 1e-9, 1.0 / per_octave)).astype(int))
    return m * dt_s


def averaging_factors(taus, dt_s: float, n: int) -> np.ndarray:
    """Whole numbers of samples m of the averaging times ``taus`` (s), as allantools picks them
    (``floor(τ/T)``, zero and repeats dropped, m < n/2 kept), with a tolerance for τ/T that is a
    whole number up to rounding."""
    m = np.floor(np.asarray(taus, float) / dt_s + 1e-9).astype(np.int64)
    m = np.unique(m[m > 0])
    return m[2 * m < n + 1]


def phase(rate: np.ndarray, dt_s: float) -> np.ndarray:
    """The phase ``x`` (n + 1,) of one rate column (n,): x_0 = 0, x_{i+1} = x_i + y_i T (float64,
    whatever the input's precision)."""
    x = np.empty(len(rate) + 1)
    x[0] = 0.0
    np.cumsum(np.asarray(rate, float) * dt_s, out=x[1:])
    return x


def oavar_phase(x: np.ndarray, m: int, dt_s: float) -> float:
    """Overlapping Allan variance at τ = m·T of the phase ``x`` (n + 1,), in blocks of :data:`BLOCK`
    (rate units squared)."""
    n_terms = len(x) - 2 * m
    if n_terms <= 0:
        return math.nan
    buf = np.empty(min(BLOCK, n_terms))
    s = 0.0
    for i0 in range(0, n_terms, BLOCK):
        k = min(BLOCK, n_terms - i0)
        d = buf[:k]
        np.multiply(x[i0 + m:i0 + m + k], -2.0, out=d)
        d += x[i0 + 2 * m:i0 + 2 * m + k]
        d += x[i0:i0 + k]
        s += float(d @ d)
    return s / (2.0 * n_terms * (m * dt_s) ** 2)


def overlapping_adev(rate: np.ndarray, dt_s: float, taus) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation of each column of ``rate`` at the averaging times ``taus``.

    Parameters
    ----------
    rate : numpy.ndarray
        (n, k) sensed rate (rad/s) or specific force (m/s²), any frame, one column per channel.
    dt_s : float
        Sample period T, s.
    taus : array_like
        Requested averaging times, s (rounded down to whole samples as allantools does).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The averaging times used (s) and the Allan deviation (len, k) in the rate's unit.
    """
    rate = np.asarray(rate)
    if rate.ndim == 1:
        rate = rate[:, None]
    m = averaging_factors(taus, dt_s, len(rate))
    out = np.empty((len(m), rate.shape[1]))
    for c in range(rate.shape[1]):
        x = phase(rate[:, c], dt_s)
        out[:, c] = [oavar_phase(x, int(mj), dt_s) for mj in m]
    return m * dt_s, np.sqrt(out)


def edf_overlapping(alpha: int, m: int, n_phase: int) -> float:
    """Equivalent degrees of freedom of the overlapping Allan variance at τ = m·T from ``n_phase``
    phase points, for power-law noise S_y ∝ f^α (2 white PM, 0 white FM = ARW/VRW, −1 flicker FM
    ≈ the top of a bias-instability bump, −2 random-walk FM = RRW): Greenhall's algorithm
    (allantools ``edf_greenhall``; Greenhall & Riley, PTTI 2003)."""
    import allantools

    alpha = int(min(2, max(-2, alpha)))
    return float(allantools.edf_greenhall(alpha=alpha, d=2, m=int(m), N=int(n_phase), overlapping=True,
                                          modified=False))


def chi2_ratio_interval(edf: float, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` interval of ``σ/σ̂`` given ``edf σ̂²/σ² ~ χ²(edf)``: multiply a measured
    deviation by these two numbers to bound the true one."""
    from scipy.stats import chi2

    a = (1.0 - level) / 2.0
    edf = max(float(edf), 1e-3)
    low = chi2.ppf(a, edf)
    return math.sqrt(edf / chi2.ppf(1.0 - a, edf)), (math.sqrt(edf / low) if low > edf * 1e-300 else math.inf)


def adev_interval(tau_s: float, dt_s: float, n: int, alpha: int, level: float) -> tuple[float, float]:
    """Two-sided ``level`` confidence interval of ``σ̂/σ`` of the overlapping ADEV at τ from n
    samples, for power-law noise α (0 white FM = ARW/VRW, −1 flicker ≈ a bias-instability bump,
    −2 random-walk FM = RRW): ``edf σ̂²/σ² ~ χ²(edf)`` with Greenhall's equivalent degrees of
    freedom (:func:`edf_overlapping`)."""
    from scipy.stats import chi2

    edf = edf_overlapping(alpha, int(round(tau_s / dt_s)), n)
    a = (1.0 - level) / 2.0
    return math.sqrt(chi2.ppf(a, edf) / edf), math.sqrt(chi2.ppf(1.0 - a, edf) / edf)
