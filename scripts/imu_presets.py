"""Figures of docs/imu-model.md for the IMU presets (markdown on stdout).

    python scripts/imu_presets.py accuracy            # align covariance per preset: tilt, heading at 60/300/600 s
    python scripts/imu_presets.py allan [--hours 2] [--figures DIR]   # exported data vs the spec's Allan curve
    python scripts/imu_presets.py consistency [--runs 100] [--duration 600]   # GM truth: GM vs random-constant filter

Each preset runs from ``configs/imu/<preset>.yaml`` (the default site and attitude, ``qd: from_imu``,
P(0) from the TRIAD map with the spec's bias σ).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from insalign.analysis.consistency import assess_arrays, chi2_band, containment_fraction, containment_threshold
from insalign.core import units
from insalign.core.states import LAYOUT
from insalign.engine.covariance import riccati
from insalign.io.imu_export import adev_interval, allan_figure, overlapping_adev, simulate_recording
from insalign.physics.imu_spec import PRESETS
from insalign.scenario.config import load_scenario, scenario_from_dict
from insalign.scenario.plan import make_plan

ROOT = Path(__file__).resolve().parent.parent
#: beyond this heading σ the small-angle error model (and so the number) means nothing
HEADING_LIMIT_DEG = 30.0


def accuracy(times=(60.0, 300.0, 600.0)) -> None:
    psi = LAYOUT.slice("misalignment")
    print("| IMU preset | " + " | ".join(f"tilt σ at {t:g} s | heading σ at {t:g} s" for t in times) + " |")
    print("|---|" + "---:|---:|" * len(times))
    for name in PRESETS:
        plan = make_plan(load_scenario(ROOT / "configs" / "imu" / f"{name}.yaml", {"duration_s": max(times)}))
        h = riccati(plan, record_every=1)
        cells = []
        for t in times:
            k = int(round(t / plan.step_dt_s))
            s = h.sigma_post[k, psi]
            tilt = math.sqrt((s[0] ** 2 + s[1] ** 2) / 2) / units.ARCMIN
            head = s[2] / units.DEG
            cells += [f"{tilt:.3g}′", f"> {HEADING_LIMIT_DEG:g}° (no gyrocompassing)" if head > HEADING_LIMIT_DEG
                      else f"{head:.3g}°"]
        print(f"| `{name}` | " + " | ".join(cells) + " |")
    print("\ntilt σ = √((σ_ψN² + σ_ψE²)/2); heading σ = σ_ψD; posterior σ of `align covariance "
          "configs/imu/<preset>.yaml` (linearised at the true attitude)")


def allan(hours: float, figures: Path | None) -> None:
    print("| preset | channel | ADEV(1 s)/spec | 99.9 % interval | bump τ, s | ADEV(bump)/spec | 99.9 % interval |")
    print("|---|---|---:|---|---:|---:|---|")
    for name in PRESETS:
        plan = make_plan(scenario_from_dict({"name": f"imu-{name}", "imu": {"preset": name}}))
        rec = simulate_recording(plan, hours * 3600.0)
        dt, n = plan.imu_dt_s, len(rec.time_s)
        sp = plan.sensor_spec
        peaks = np.round(sp.gm_peak_tau_s() / dt) * dt
        _, a1 = overlapping_adev(rec.rate, dt, [1.0])
        th1 = sp.allan_deviation([1.0])[0]
        lo1, hi1 = adev_interval(1.0, dt, n, 0, 0.999)
        for c in range(6):
            _, ab = overlapping_adev(rec.rate[:, c:c + 1], dt, [peaks[c]])
            thb = sp.allan_deviation([peaks[c]])[0, c]
            lob, hib = adev_interval(peaks[c], dt, n, -1, 0.999)
            ch = ("gyro " if c < 3 else "accel ") + "xyz"[c % 3]
            print(f"| {name} | {ch} | {a1[0, c] / th1[c]:.4f} | [{lo1:.3f}, {hi1:.3f}] | {peaks[c]:.0f} | "
                  f"{ab[0, 0] / thb:.3f} | [{lob:.3f}, {hib:.3f}] |")
        if figures is not None:
            figures.mkdir(parents=True, exist_ok=True)
            allan_figure(rec, figures / f"allan-{name}.png")


def consistency(runs: int, duration_s: float) -> None:
    from insalign.engine.batch import run_batch

    truth = {"preset": "navigation", "gyro_drift_sigma_dph": 0.0, "accel_bias_sigma_mg": 0.0,
             "gyro_scale_factor_sigma_ppm": 0.0, "accel_scale_factor_sigma_ppm": 0.0}
    idx = np.concatenate([np.arange(LAYOUT.slice(g).start, LAYOUT.slice(g).stop)
                          for g in ("misalignment", "accel_bias", "gyro_drift")])
    names = [LAYOUT.labels[i] for i in idx]
    print(f"{runs} runs × {duration_s:g} s, truth: `navigation` preset with Gauss–Markov biases only; "
          f"containment threshold {containment_threshold(runs):.4f}, ANEES band (n = {len(idx)}) "
          f"[{chi2_band(len(idx), runs)[0]:.3f}, {chi2_band(len(idx), runs)[1]:.3f}]\n")
    print("| filter bias_model | " + " | ".join(f"{n} 3σ" for n in names) + " | ANEES in band | final ANEES | "
          "full-P ANEES in band | optimistic states |")
    print("|---|" + "---:|" * len(names) + "---:|---:|---:|---|")
    for model in ("gauss_markov", "random_constant"):
        plan = make_plan(scenario_from_dict({"imu": truth, "duration_s": duration_s,
                                             "filter": {"qd": "from_imu", "bias_model": model,
                                                        "p0": {"from": "triad", "biases": "from_imu"}},
                                             "monte_carlo": {"runs": runs}, "output": {"record_every": 25}}))
        res = run_batch(plan, np.arange(runs))
        e, s = res.error_post[..., idx], res.sigma_post[..., idx]
        inside = containment_fraction(e[:, 1:], s[:, 1:])
        anees = ((e[:, 1:] / s[:, 1:]) ** 2).sum(axis=-1).mean(axis=0)
        lo, hi = chi2_band(len(idx), runs)
        ver = assess_arrays(e, s)["verdict"]
        bad = [n for n, v in zip(names, ver, strict=True) if v == "optimistic"]
        full = res.nees_hidden_post[:, 1:].mean(axis=0)           # eᵀP⁻¹e over ψ/∇/ε, full marginal P
        print(f"| `{model}` | " + " | ".join(f"{c:.4f}" for c in inside)
              + f" | {np.mean((anees >= lo) & (anees <= hi)):.1%} | {anees[-1]:.2f} | "
              f"{np.mean((full >= lo) & (full <= hi)):.1%} | {', '.join(bad) or '—'} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    sub.add_parser("accuracy")
    a = sub.add_parser("allan")
    a.add_argument("--hours", type=float, default=2.0)
    a.add_argument("--figures", type=Path, default=None)
    c = sub.add_parser("consistency")
    c.add_argument("--runs", type=int, default=100)
    c.add_argument("--duration", type=float, default=600.0)
    args = ap.parse_args()
    if args.what == "accuracy":
        accuracy()
    elif args.what == "allan":
        allan(args.hours, args.figures)
    else:
        consistency(args.runs, args.duration)


if __name__ == "__main__":
    main()
