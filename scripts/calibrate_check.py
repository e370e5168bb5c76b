"""Check ``align calibrate --filter`` against the Monte Carlo (issue 35, docs/calibrate.md): for each
seed, ``align imu`` of a ``motion.kind: positions`` scenario (its truth drawn per seed) exported as a
log, ``align calibrate LOG --scenario S --filter --k2``; then

* per seed, the NEES of all the terms (24 with k₂) against the final covariance the results file
  holds, inside its χ² 99 % band;
* per term, the printed σ against the RMS error over the seeds: RMS(e/σ) inside the χ²(N)/N band
  (family-wise 1 % over the terms), and pooled over every term and seed inside χ²(nN)/(nN).

Usage (full size: 5 seeds of the twelve-position sequence, ≈ 1 min each on 2 cores)::

    python scripts/calibrate_check.py [configs/calibration/twelve-position.yaml] [--seeds 5] [--dir DIR]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np
from scipy.stats import chi2

from insalign.analysis.calibration_filter import term_names, to_vector
from insalign.physics.calibration import Calibration, from_yaml
from insalign.scenario.config import load_scenario

ALIGN = str(Path(sys.executable).with_name("align"))
ROOT = Path(__file__).resolve().parents[1]


def truth_vector(path: Path) -> np.ndarray:
    """The export's true terms (24,) SI in :data:`VECTOR` order."""
    with h5py.File(path, "r") as f:
        t = f["truth"]
        c = Calibration(accel_scale=t["accel_scale_factor"][...], gyro_scale=t["gyro_scale_factor"][...],
                        accel_misalignment=t["accel_misalignment"][...], gyro_misalignment=t["gyro_misalignment"][...],
                        accel_k2=t["accel_k2_per_mps2"][...], accel_bias=t["accel_turn_on_bias_mps2"][...],
                        gyro_bias=t["gyro_turn_on_bias_rps"][...])
    return to_vector(c)


def one_seed(scenario: Path, seed: int, work: Path, k2: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """Export seed ``seed``, calibrate it; returns (error (24,), covariance (24, 24), seconds)."""
    import time

    s = load_scenario(scenario)
    window = s.ins.coarse_window_s if s.ins.alignment == "inertial_frame" else s.ins.triad_window_s
    log, res, cal = work / f"seed{seed}.h5", work / f"seed{seed}.cal.h5", work / f"seed{seed}.cal.yaml"
    subprocess.run([ALIGN, "imu", str(scenario), "--duration-s", f"{window + s.duration_s:.10g}", "-o", str(log),
                    "--set", f"monte_carlo.seed={seed}", "--force"], check=True, capture_output=True)
    t0 = time.perf_counter()
    subprocess.run([ALIGN, "calibrate", str(log), "--scenario", str(scenario), "--filter", *(["--k2"] if k2 else []),
                    "-o", str(res), "--calibration-out", str(cal), "--force", "-q"], check=True, capture_output=True)
    dt = time.perf_counter() - t0
    final = to_vector(from_yaml(cal.read_text(), str(cal)))
    with h5py.File(res, "r") as f:
        P = np.asarray(f.attrs["calibration_final_covariance"], float)
    return final - truth_vector(log), P, dt


def check(errors: np.ndarray, covs: np.ndarray, alpha: float = 0.01) -> bool:
    """Print the NEES per seed and the σ-vs-RMS table; True when everything is inside its band."""
    N = len(errors)
    sig = np.sqrt(np.diagonal(covs, axis1=1, axis2=2))
    used = np.all(sig > 0, axis=0)
    n = int(used.sum())
    lo, hi = chi2.ppf([0.005, 0.995], n)
    ok = True
    for k, (e, P) in enumerate(zip(errors, covs, strict=True)):
        nees = float(e[used] @ np.linalg.solve(P[np.ix_(used, used)], e[used]))
        inside = lo <= nees <= hi
        ok &= inside
        verdict = "ok" if inside else "OUT"
        print(f"seed {k + 1}: NEES of the {n} terms {nees:7.2f}  band [{lo:.2f}, {hi:.2f}]  {verdict}")
    z = errors[:, used] / sig[:, used]
    a = alpha / n
    blo, bhi = np.sqrt(chi2.ppf([a / 2, 1 - a / 2], N) / N)
    ratio = np.sqrt(np.mean(z**2, axis=0))
    names = np.array(term_names())[used]
    print(f"RMS error / printed σ per term over {N} seeds (band [{blo:.2f}, {bhi:.2f}], family-wise {alpha:g}):")
    for name, r, s in zip(names, ratio, np.sqrt(np.mean(sig[:, used] ** 2, axis=0)), strict=True):
        inside = blo <= r <= bhi
        ok &= inside
        print(f"  {name:26s} {r:5.2f}   σ {s:.3g} SI {'' if inside else 'OUT'}")
    pooled = float(np.mean(z**2))
    plo, phi = chi2.ppf([0.005, 0.995], z.size) / z.size
    ok &= plo <= pooled <= phi
    print(f"pooled mean (e/σ)² {pooled:.3f}  band [{plo:.3f}, {phi:.3f}]  (RMS/σ {np.sqrt(pooled):.3f})")
    return bool(ok)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default=str(ROOT / "configs/calibration/twelve-position.yaml"))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--dir", default=None, help="keep the logs and results here (default: a temporary folder)")
    ap.add_argument("--no-k2", action="store_true", help="without the accelerometers' k₂")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.dir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        out = [one_seed(Path(a.scenario), s, work, k2=not a.no_k2) for s in range(1, a.seeds + 1)]
    print(f"{a.scenario}: {a.seeds} seeds, align calibrate {np.mean([o[2] for o in out]):.1f} s each")
    ok = check(np.array([o[0] for o in out]), np.array([o[1] for o in out]))
    print("all inside their bands" if ok else "SOME OUTSIDE their bands")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
