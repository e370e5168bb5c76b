"""Numerical health of a batch: non-finite values and lost positive definiteness.

Checked in the parent on every recorded step of every run before anything is written: a run
whose estimate, error or σ becomes non-finite (a covariance that lost positive definiteness has
a negative diagonal, hence a NaN σ, or a negative NEES) is cut at that record — the record and
everything after it are stored as NaN — and reported by run, step, time and state, so no garbage
is written and the statistics skip it (``runs/failed_record``; ``stats`` use only healthy runs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.core.errors import NoUsableRunError
from insalign.core.schema import BY_NAME, STATE_ARRAYS
from insalign.core.states import LAYOUT


@dataclass(frozen=True)
class Failure:
    run: int
    record: int
    step: int
    time_s: float
    what: str

    def where(self) -> str:
        """Run, step, time and what went wrong, one line."""
        return f"run {self.run}: numerical failure at step {self.step} (t = {self.time_s:g} s): {self.what}"

    def message(self) -> str:
        return f"{self.where()}; the run is cut there and left out of the statistics"


class NoUsableRuns(NoUsableRunError):
    """Every finished run of a Monte Carlo failed numerically: there is nothing to keep.

    Raised by :func:`insalign.engine.montecarlo.run_monte_carlo` instead of writing the results file
    (an existing target is left as it was, the partial file is removed); ``align run`` exits 3.
    """

    def __init__(self, target, runs: int, first: str):
        super().__init__(f"{target}: no usable run: all {runs} runs failed numerically (first: {first}); "
                         "nothing was written")
        self.target, self.runs, self.first = target, runs, first


def check_batch(res, record_steps: np.ndarray, step_dt_s: float, state_names=LAYOUT.names) -> list[Failure]:
    """Find the first bad record of each run of ``res`` (a BatchResult); cut the run there (NaN).
    ``state_names``: the names of the state axis (the plan's layout)."""
    B, K = res.sigma_post.shape[:2]
    bad = np.zeros((B, K), dtype=bool)
    culprit = np.full((B, K), -1)
    for name in STATE_ARRAYS:
        a = getattr(res, name)
        if a is None:                       # not recorded (no truth; no estimates in a Monte Carlo file)
            continue
        nf = ~np.isfinite(a)
        if name.startswith("sigma"):
            nf |= a < 0
        hit = nf.any(axis=-1)
        first_state = np.argmax(nf, axis=-1)
        culprit = np.where(hit & ~bad, first_state + 100 * STATE_ARRAYS.index(name), culprit)
        bad |= hit
    for name in ("nees_prior", "nees_post"):
        a = getattr(res, name, None)
        if a is not None:
            # only non-finite: a PSD but singular P (e.g. TRIAD P(0) without noise) gives NEES of
            # rounding size and either sign; lost definiteness shows as a negative σ² above
            hit = ~np.isfinite(a)
            culprit = np.where(hit & ~bad, 1000 + ("nees_prior", "nees_post").index(name), culprit)
            bad |= hit
    failures = []
    for b in np.flatnonzero(bad.any(axis=1)):
        j = int(np.argmax(bad[b]))
        c = int(culprit[b, j])
        if c >= 1000:
            which = ("prior", "posterior")[c - 1000]
            what = f"{which} NEES is not finite (covariance singular or not positive definite)"
        else:
            arr, state = STATE_ARRAYS[c // 100], state_names[c % 100]
            what = f"{arr} of {state} is not finite" + (" or negative" if arr.startswith("sigma") else "")
        step = int(record_steps[j])
        failures.append(Failure(int(res.runs[b]), j, step, step * step_dt_s, what))
        for name, a in res.arrays.items():
            if "record" in BY_NAME[name].axes:
                a[b, j:] = np.nan                         # per-record arrays: from the bad record on
            else:
                a[b] = np.nan
    return failures
