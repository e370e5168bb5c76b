"""The consistency of a calibration Monte Carlo (issue 35's acceptance, docs/calibrate.md): from the
results file of ``align run`` of a calibration sequence (truth drawn per run), at the last record,

* the ANEES of the calibration block (biases, drifts, scale factors, misalignments, k₂) inside its
  N-run χ² 99 % band;
* per calibration state at most k of N runs outside ±3σ, k the binomial(N, 0.0027) quantile at
  family-wise 1 % over the states;
* |mean(e/σ)| ≤ 3.53/√N per state (family-wise 1 % over 24 states: the normal quantile 3.53);
* the final σ per state, in display units (σ/σ₀ too).

Usage::

    align run configs/calibration/nineteen-position.yaml -o n19.h5 --runs 100
    python scripts/calibration_mc.py n19.h5
"""

from __future__ import annotations

import argparse
import sys

import h5py
import numpy as np
from scipy.stats import binom, chi2, norm

from insalign.core.states import layout_from_names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results")
    a = ap.parse_args(argv)
    with h5py.File(a.results, "r") as f:
        names = [n.decode() for n in f.attrs["state_names"]]
        e = f["runs/error_post"][:, -1]
        P = f["runs/P_post_final"][...]
        P0 = f["site/P0"][...]
    lay = layout_from_names(names)
    cal = np.array(lay.calibration_states)
    N, n = len(e), len(cal)
    e, P = e[:, cal], P[:, cal][:, :, cal]
    nees = np.einsum("bi,bi->b", e, np.linalg.solve(P, e[..., None])[..., 0])
    lo, hi = chi2.ppf([0.005, 0.995], n * N) / N
    ok = bool(lo <= nees.mean() <= hi)
    print(f"{a.results}: {N} runs; ANEES of the calibration block ({n} states) {nees.mean():.2f}, "
          f"band [{lo:.2f}, {hi:.2f}] {'ok' if ok else 'OUT'}")
    sig = np.sqrt(np.diagonal(P, axis1=1, axis2=2))
    z = e / sig
    k = int(binom.ppf(1 - 0.01 / n, N, 2 * norm.sf(3.0)))
    mean_bound = norm.ppf(1 - 0.01 / n / 2) / np.sqrt(N)
    factor = lay.display_factors()[cal]
    units = np.repeat([g.display_unit for g in lay.groups], [g.size for g in lay.groups])[cal]
    s0 = np.sqrt(np.diag(P0))[cal]
    print(f"per state: runs outside ±3σ (at most {k}), mean(e/σ) (|·| ≤ {mean_bound:.3f}), final σ, σ/σ₀")
    for j in range(n):
        out = int((np.abs(z[:, j]) > 3).sum())
        m = float(z[:, j].mean())
        good = out <= k and abs(m) <= mean_bound
        ok &= good
        print(f"  {names[cal[j]]:10s} {out:3d}  {m:+.3f}  σ {np.sqrt(np.mean(sig[:, j] ** 2)) * factor[j]:.4g} "
              f"{units[j]}  σ/σ₀ {np.sqrt(np.mean(sig[:, j] ** 2)) / s0[j]:.3g} {'' if good else 'OUT'}")
    print("all inside their bands" if ok else "SOME OUTSIDE their bands")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
