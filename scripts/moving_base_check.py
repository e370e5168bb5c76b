#!/usr/bin/env python
"""Issue 34's acceptance on recorded moving-base logs, through the console script: the shipped
rocking and sway scenarios exported by ``align imu`` (one log per seed), then ``align process``
with the default keys — the scenario as it is (its motion keys describe the base to the filter; or
``--drop-motion``: without them) — LKF and EKF; each result must be ``attitude_trust: consistent``
and within 3σ of the truth in attitude in at least 19 of 20 seeds (or be marked inconsistent: never
a confident wrong answer).

    python scripts/moving_base_check.py                      # 20 seeds, both scenarios, 34° N and 34° S
    python scripts/moving_base_check.py --seeds 5 --duration-s 300
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ALIGN = str(Path(sys.executable).with_name("align"))
CASES = {"rocking-inertial": "motion.disturbance=null", "sway-inertial": "motion.sway=null"}


def one(cfg: Path, drop: str, run: int, kind: str, duration_s: float, lat: float | None,
        d: Path) -> tuple[str, bool]:
    sets = [] if lat is None else ["--set", f"site.latitude_deg={lat:g}"]
    log = d / f"{cfg.stem}-{run}-{lat}.h5"
    if not log.exists():
        r = subprocess.run([ALIGN, "imu", str(cfg), "--duration-s", f"{duration_s:g}", "--run", str(run), "--out",
                            str(log), "--force", *sets], capture_output=True, text=True)
        if r.returncode != 0:
            return f"align imu exit {r.returncode}: {r.stderr.strip()[-200:]}", False
    out = d / "r.h5"
    drop_args = ["--set", drop] if drop else []
    r = subprocess.run([ALIGN, "process", str(log), "--scenario", str(cfg), *drop_args, "--set",
                        f"filter.kind={kind}", *sets, "--out", str(out), "--force", "-q"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        return f"exit {r.returncode}: {r.stderr.strip()[:120]}", False
    with h5py.File(out) as f:
        e = f["runs/error_post"][0, -1, :3]
        s = f["runs/sigma_post"][0, -1, :3]
        trust = str(f.attrs["attitude_trust"])
    inside = bool(np.all(np.abs(e) <= 3 * s))
    return trust, inside


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration-s", type=float, default=600.0, help="log length from power-on, s (≥ window + 300)")
    ap.add_argument("--latitudes", default="34,-34", help="site latitudes, deg ('' = the scenario's)")
    ap.add_argument("--cases", default=",".join(CASES), help="scenarios (comma-separated)")
    ap.add_argument("--drop-motion", action="store_true", help="process without the scenario's motion keys")
    a = ap.parse_args()
    lats = [float(x) for x in a.latitudes.split(",")] if a.latitudes else [None]
    need = int(np.ceil(0.95 * a.seeds))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name in a.cases.split(","):
            drop = CASES[name] if a.drop_motion else None
            cfg = ROOT / "configs" / "assignment" / f"{name}.yaml"
            for lat in lats:
                for kind in ("lkf", "ekf"):
                    rows = [one(cfg, drop, k, kind, a.duration_s, lat, d) for k in range(a.seeds)]
                    good = sum(t == "consistent" and ok for t, ok in rows)
                    confident_wrong = sum(t == "consistent" and not ok for t, ok in rows)
                    flagged = a.seeds - good - confident_wrong
                    verdict = "ok" if good >= need else "FAIL"
                    print(f"{name:17s} lat {lat!s:>5} {kind}: consistent and within 3σ {good}/{a.seeds} "
                          f"(need {need}); consistent but outside 3σ {confident_wrong}; flagged/other {flagged}: "
                          f"{verdict}", flush=True)
                    for t, _ in rows:
                        if t != "consistent":
                            print(f"    {t}", flush=True)


if __name__ == "__main__":
    main()
