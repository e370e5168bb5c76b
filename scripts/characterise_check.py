"""Full-size checks of ``align characterise`` (issue 36), too long for CI (tests/test_characterise.py
has the short versions). Prints one table per check; ``--check NAME`` runs one of them.

* ``recovery``: 2-hour logs of the tactical and navigation presets from the simulator itself
  (``simulate_recording``, seeds 0…39): N, B, τ_c per channel — median error, how often the 95 %
  interval covers the truth, the interval's width against the χ²(ν) width of the ADEV point at
  the bump (ν from Greenhall's EDF there), and whether an unresolved term's bound covers it.
* ``day``: a 24 h, 200 Hz industrial-MEMS log (generated block by block into the ``align imu``
  HDF5 layout) characterised by the console script: peak RSS, wall time, B and K against the truth.
* ``short``: 600-s industrial-MEMS logs: no "resolved" random walk, every bound covering the truth.
* ``loop``: characterise → the written ``imu:`` block → ``align imu`` again → its ADEV inside the
  first log's 95 % intervals (the fraction of τ).
* ``speed``: the Allan computation against ``allantools.oadev`` on 2 h and 24 h at 100 Hz.

Usage: ``.venv/bin/python scripts/characterise_check.py [--check recovery|day|loop|speed|short] [--seeds 40]
[--preset tactical|navigation]``
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.stats import binom

from insalign.analysis.allan import GM_PER_B, characterise
from insalign.io.imu_export import simulate_recording
from insalign.io.log_chunks import CHANNELS, StaticRecord
from insalign.physics.allan import chi2_ratio_interval, edf_overlapping, octave_taus, overlapping_adev
from insalign.physics.imu_spec import GM_PEAK_TAU_RATIO
from insalign.report import characterise as rc
from insalign.scenario.config import scenario_from_dict
from insalign.scenario.plan import make_plan

ALIGN = str(Path(sys.executable).with_name("align"))


def plan_of(preset: str, rate_hz: float = 100.0, seed: int = 2026):
    return make_plan(scenario_from_dict({"name": preset, "imu": {"preset": preset, "rate_hz": rate_hz},
                                         "ins": {"output_rate_hz": rate_hz / 4},
                                         "monte_carlo": {"seed": seed}}))


def recovery(seeds: int, presets=("tactical", "navigation"), hours: float = 2.0) -> None:
    for preset in presets:
        plan = plan_of(preset)
        sp, dt = plan.sensor_spec, plan.imu_dt_s
        n = int(round(hours * 3600 / dt))
        truth = {"white": sp.white, "gm_sigma": sp.gm_sigma, "gm_tau_s": sp.gm_tau_s, "rrw": sp.rrw}
        rows = {c: {k: [] for k in truth} for c in range(6)}
        t0 = time.perf_counter()
        for k in range(seeds):
            rec = simulate_recording(plan, n * dt, run=k)
            fits = characterise(StaticRecord.from_rates(rec.rate, dt))
            for c, f in enumerate(fits):
                for key in truth:
                    t = f.terms[key]
                    rows[c][key].append((t.value, t.low, t.high, t.resolved))
        print(f"\n{preset}, {hours:g} h at {1 / dt:g} Hz, {seeds} seeds ({time.perf_counter() - t0:.0f} s)")
        print(f"{'channel':8s} {'term':9s} {'median err':>10s} {'resolved':>8s} {'covered':>8s} "
              f"{'width −/+':>13s} {'χ²(ν) at bump −/+':>18s} {'bound covers (≥ Bin 1 %)':>24s}")
        for c in range(6):
            tau_b = GM_PEAK_TAU_RATIO * sp.gm_tau_s[c]
            m_b = int(round(tau_b / dt))
            edf = edf_overlapping(-1, m_b, n + 1)
            lo_r, hi_r = chi2_ratio_interval(edf)
            for key in truth:
                v = np.array(rows[c][key], dtype=float)
                tr = truth[key][c]
                res = v[:, 3] > 0
                err = np.median(v[res, 0] / tr - 1) if res.any() and tr > 0 else math.nan
                cov = int(np.sum(res & (v[:, 1] <= tr) & (tr <= v[:, 2])))
                bound = int(np.sum(~res & (v[:, 2] >= tr)))
                width = (f"−{(1 - np.median(v[res, 1] / v[res, 0])) * 100:.0f}/+"
                         f"{(np.median(v[res, 2] / v[res, 0]) - 1) * 100:.0f} %") if res.any() else "—"
                ref = f"−{(1 - lo_r) * 100:.0f}/+{(hi_r - 1) * 100:.0f} % (ν {edf:.0f})" if key.startswith("gm") else ""
                nres = int(res.sum())
                # the fewest covering bounds of Bin(unresolved, 0.95) but with probability 1 %
                need = int(binom.ppf(0.01, seeds - nres, 0.95)) if nres < seeds else 0
                print(f"{CHANNELS[c]:8s} {key:9s} {err * 100:9.1f}% {nres:5d}/{seeds} {cov:5d}/{nres} "
                      f"{width:>13s} {ref:>18s} {bound:5d}/{seeds - nres} (≥ {need})")


def short(seeds: int = 6, duration_s: float = 600.0) -> None:
    """600-s industrial-MEMS logs: the random walk K is never "resolved" (the bump at τ_c = 60 s peaks
    near the log's longest τ and rises there as a random walk does) and every bound covers the truth."""
    plan = plan_of("industrial-mems")
    sp, dt = plan.sensor_spec, plan.imu_dt_s
    truth = {"rrw": sp.rrw, "gm_sigma": sp.gm_sigma}
    count = {k: [0, 0, 0] for k in truth}                    # resolved, resolved and covering, bound covering
    for k in range(seeds):
        fits = characterise(StaticRecord.from_rates(simulate_recording(plan, duration_s, run=k).rate, dt))
        for c, f in enumerate(fits):
            for key, tr in truth.items():
                t = f.terms[key]
                count[key][0] += t.resolved
                count[key][1] += t.resolved and t.low <= tr[c] <= t.high
                count[key][2] += (not t.resolved) and t.high >= tr[c]
    print(f"\nindustrial-mems, {duration_s:g} s logs, {seeds} seeds × 6 channels")
    for key, (res, cov, bound) in count.items():
        print(f"  {key:9s} resolved {res:2d}/{6 * seeds} (covering {cov}), bound covers {bound}/{6 * seeds - res}")


def _write_day_log(path: Path, hours: float, rate_hz: float, seed: int):
    """An `align imu`-layout HDF5 of industrial-MEMS noise (white + AR(1) Gauss–Markov + random walk),
    generated in blocks (the generator holds one block)."""
    import h5py
    from scipy.signal import lfilter

    plan = plan_of("industrial-mems", rate_hz)
    sp, dt = plan.sensor_spec, 1.0 / rate_hz
    n = int(round(hours * 3600 * rate_hz))
    g = np.random.default_rng(np.random.SeedSequence(seed))
    mean = np.r_[np.zeros(3), 0.0, 0.0, -9.80665]
    phi = np.exp(-dt / sp.gm_tau_s)
    zi = g.standard_normal(6) * sp.gm_sigma * phi
    walk = np.zeros(6)
    block = 1 << 20
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "insalign-imu"
        t_ds = f.create_dataset("imu/time_s", (n,), "f8", chunks=(1 << 16,))
        a_ds = f.create_dataset("imu/dtheta_rad", (n, 3), "f8", chunks=(1 << 16, 3))
        v_ds = f.create_dataset("imu/dv_mps", (n, 3), "f8", chunks=(1 << 16, 3))
        for j0 in range(0, n, block):
            k = min(block, n - j0)
            y = g.standard_normal((k, 6)) * (sp.white / math.sqrt(dt)) + mean
            for c in range(6):
                w = g.standard_normal(k) * sp.gm_sigma[c] * math.sqrt(1 - phi[c] ** 2)
                gm, zf = lfilter([1.0], [1.0, -phi[c]], w, zi=[zi[c]])
                zi[c] = zf[0]
                rw = walk[c] + np.cumsum(g.standard_normal(k)) * sp.rrw[c] * math.sqrt(dt)
                walk[c] = rw[-1]
                y[:, c] += gm + rw
            t_ds[j0:j0 + k] = (np.arange(j0, j0 + k) + 1) * dt
            a_ds[j0:j0 + k] = y[:, 0:3] * dt
            v_ds[j0:j0 + k] = y[:, 3:6] * dt
    return sp, n


def day(hours: float = 24.0, rate_hz: float = 200.0) -> None:
    import h5py

    with tempfile.TemporaryDirectory(dir="/tmp") as tmp:
        log = Path(tmp) / "day.h5"
        t0 = time.perf_counter()
        sp, n = _write_day_log(log, hours, rate_hz, 36)
        print(f"\n{hours:g} h at {rate_hz:g} Hz: {n} rows, {log.stat().st_size / 1e9:.2f} GB written in "
              f"{time.perf_counter() - t0:.0f} s")
        probe = ("import resource, subprocess, sys, time; t = time.perf_counter(); "
                 "r = subprocess.run(sys.argv[1:]); "
                 "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, time.perf_counter() - t)")
        out = Path(tmp) / "char.h5"
        r = subprocess.run([sys.executable, "-c", probe, ALIGN, "characterise", str(log), "--out", str(out),
                            "--plot", str(Path(tmp) / "day.png")], capture_output=True, text=True)
        print(r.stderr[-2000:])
        code, kib, wall = r.stdout.strip().split("\n")[-1].split()
        print(r.stdout[:-1])
        print(f"exit {code}, peak RSS {int(kib) / 1024:.0f} MiB, wall {float(wall):.0f} s")
        with h5py.File(out) as f:
            for c, name in enumerate(CHANNELS):
                a = f[f"channels/{name.replace(' ', '_')}"].attrs
                sensor, table = ("gyro", rc.GYRO_UNITS) if c < 3 else ("accel", rc.ACCEL_UNITS)
                line = [name]
                for term, true_si in (("bias_instability", sp.gm_sigma[c] / GM_PER_B), ("rrw", sp.rrw[c])):
                    key, v = rc.field_name(sensor, term), a[rc.field_name(sensor, term)]
                    true = true_si * table[term][2]
                    line.append(f"{key} {v:.4g} (truth {true:.4g}: {v / true - 1:+.1%}, "
                                f"resolved {bool(a[key + '_resolved'])})")
                print("  ".join(line))


def loop(hours: float = 2.0) -> None:
    import h5py

    with tempfile.TemporaryDirectory(dir="/tmp") as tmp:
        tmp = Path(tmp)
        (tmp / "s.yaml").write_text("name: loop\nimu:\n  preset: tactical\n")
        run = [ALIGN, "imu", str(tmp / "s.yaml"), "--duration-s", str(hours * 3600), "--out", str(tmp / "a.h5")]
        subprocess.run(run, check=True, capture_output=True)
        subprocess.run([ALIGN, "characterise", str(tmp / "a.h5"), "-q", "--scenario", str(tmp / "s.yaml"),
                        "--spec-out", str(tmp / "imu.yaml"), "--out", str(tmp / "a_char.h5")], check=True)
        (tmp / "b.yaml").write_text("name: again\nbase: imu.yaml\nmonte_carlo:\n  seed: 7\n")
        subprocess.run([ALIGN, "imu", str(tmp / "b.yaml"), "--duration-s", str(hours * 3600), "--out",
                        str(tmp / "b.h5")], check=True, capture_output=True)
        subprocess.run([ALIGN, "characterise", str(tmp / "b.h5"), "-q", "--out", str(tmp / "b_char.h5")], check=True)
        print(f"\nloop: tactical {hours:g} h → imu block → align imu → ADEV inside the first log's 95 % intervals")
        with h5py.File(tmp / "a_char.h5") as a, h5py.File(tmp / "b_char.h5") as b:
            for name in CHANNELS:
                g1, g2 = a[f"channels/{name.replace(' ', '_')}"], b[f"channels/{name.replace(' ', '_')}"]
                adev = g2["adev_si"][...]
                inside = (adev >= g1["adev_low_si"][...]) & (adev <= g1["adev_high_si"][...])
                print(f"  {name}: {inside.mean():.0%} of {inside.size} τ")


def speed() -> None:
    import allantools

    print("\nADEV speed (one channel, 4 τ per octave to n/4)")
    for n in (720_000, 8_640_000):
        y = np.random.default_rng(1).standard_normal(n)
        taus = octave_taus(0.01, n, 4, 0.25)
        t = time.perf_counter()
        overlapping_adev(y[:, None], 0.01, taus)
        mine = time.perf_counter() - t
        t = time.perf_counter()
        allantools.oadev(y, rate=100.0, data_type="freq", taus=taus)
        ref = time.perf_counter() - t
        print(f"  n = {n}: insalign {mine:.2f} s, allantools {ref:.2f} s ({ref / mine:.1f}×)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", choices=("recovery", "day", "loop", "speed", "short"), action="append")
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--preset", action="append", help="recovery: tactical and/or navigation (default both)")
    args = ap.parse_args()
    for name in args.check or ("speed", "loop", "recovery", "day", "short"):
        if name == "recovery":
            recovery(args.seeds, tuple(args.preset or ("tactical", "navigation")))
        else:
            globals()[name]()


if __name__ == "__main__":
    main()
