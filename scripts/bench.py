#!/usr/bin/env python
"""Benchmark: realisation-steps per second and peak RSS of `align run`, end to end.

One realisation-step = 4 IMU increments + INS step + KF predict/update + error computation +
recording + HDF5 writing. Each configuration runs in a fresh subprocess so that its peak RSS
(parent + workers, from getrusage) is its own.

    python scripts/bench.py [--runs 200] [--duration 120] [--jobs 1,2] [--kind lkf,ekf] [--mag]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap

CHILD = textwrap.dedent("""
    import json, resource, sys, time
    from insalign.config import scenario_from_dict
    from insalign.montecarlo import run_monte_carlo
    cfg = json.loads(sys.argv[1])
    s = scenario_from_dict(cfg["scenario"])
    t = time.perf_counter()
    rep = run_monte_carlo(s, cfg["path"], n_jobs=cfg["n_jobs"], progress=False)
    wall = time.perf_counter() - t
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(json.dumps({"wall_s": wall, "steps": rep.realisation_steps, "batch": rep.batch_size,
                      "rss_parent_mib": own, "rss_worker_mib": kids}))
""")


def measure(kind: str, mag: bool, runs: int, duration: float, n_jobs: int, record_every: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        scenario = {"name": "bench", "duration_s": duration, "filter": {"kind": kind},
                    "magnetometer": {"enabled": mag},
                    "monte_carlo": {"runs": runs, "seed": 1, "n_jobs": n_jobs},
                    "output": {"path": f"{tmp}/b.h5", "record_every": record_every}}
        out = subprocess.run([sys.executable, "-c", CHILD,
                              json.dumps({"scenario": scenario, "path": f"{tmp}/b.h5", "n_jobs": n_jobs})],
                             check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--duration", type=float, default=120.0, help="navigation seconds per run")
    ap.add_argument("--jobs", default="1,2")
    ap.add_argument("--kind", default="lkf")
    ap.add_argument("--mag", action="store_true", help="also with the magnetometer")
    ap.add_argument("--record-every", type=int, default=25)
    a = ap.parse_args()
    try:
        import numpy
        from threadpoolctl import threadpool_info

        blas = ", ".join(f"{i['internal_api']} {i['version']}" for i in threadpool_info()) or "none"
        print(f"numpy {numpy.__version__}; BLAS: {blas}")
    except ImportError:
        pass
    print(f"{'filter':6} {'mag':4} {'jobs':>4} {'runs':>6} {'steps/run':>9} {'batch':>5} {'wall s':>8} "
          f"{'real.-steps/s':>14} {'RSS parent MiB':>14} {'RSS worker MiB':>14}")
    for kind in a.kind.split(","):
        for mag in ([False, True] if a.mag else [False]):
            for j in (int(x) for x in a.jobs.split(",")):
                r = measure(kind, mag, a.runs, a.duration, j, a.record_every)
                print(f"{kind:6} {'on' if mag else 'off':4} {j:>4} {a.runs:>6} {r['steps'] // a.runs:>9} "
                      f"{r['batch']:>5} {r['wall_s']:>8.2f} {r['steps'] / r['wall_s']:>14,.0f} "
                      f"{r['rss_parent_mib']:>14.0f} {r['rss_worker_mib']:>14.0f}", flush=True)


if __name__ == "__main__":
    main()
