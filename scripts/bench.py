#!/usr/bin/env python
"""Benchmark: realisation-steps per second and peak RSS of `align run`, end to end, with a roofline.

One realisation-step = 4 IMU increments + INS step + KF predict/update + error computation +
recording + HDF5 writing (gzip, as `align run`). Each configuration runs in a fresh subprocess
(`run_monte_carlo`, the function behind `align run`), so that its peak RSS is its own: the peak
of the summed RSS of the whole process tree (parent + loky workers), sampled every 20 ms.

Roofline (--roofline): the unavoidable work alone, on the same runs, batch size and number of
worker processes — drawing the IMU's Gaussian numbers from each run's own stream (TRIAD window
included) and one batched dense N×N ``Φ P Φᵀ + Q`` per step at the variant's own state count N, in
the fastest numpy form (stacked ``np.matmul`` with preallocated outputs; the fastest of the
candidate forms is picked and named); a variant with more than the velocity's 3 measurement rows
(the magnetometer's 6) adds one batched dense m-row update per step (``S = H P Hᵀ + R``,
``K = P Hᵀ S⁻¹`` by a Cholesky solve, ``P −= K (H P)``), the work its extra rows cannot avoid.
"ratio" = end-to-end wall time / roofline wall time.

    python scripts/bench.py                      # the fixed scenario, 1 and 2 jobs
    python scripts/bench.py --roofline --variants   # + roofline, + EKF / magnetometer rows
    python scripts/bench.py --target             # issue 8: 1000 runs × 3600 s, record_every 250
    python scripts/bench.py --runs 10000 --duration 3600 --record-every 250 --jobs 2
    python scripts/bench.py --start --runs 100 --jobs 2   # + default scenario wall, warm and with an empty JIT cache
    python scripts/bench.py --design --runs 0    # issue 27: align design, 4 IMUs × 5 latitudes × 3 procedures
    python scripts/bench.py --commands --runs 0  # align process / characterise / precompile: wall, peak RSS
    python scripts/bench.py --commands --day --runs 0   # … and a 24 h 200 Hz characterise (its memory bound)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import textwrap
import time

CHILD = textwrap.dedent("""
    import json, os, resource, sys, threading, time
    cfg = json.loads(sys.argv[1])
    os.environ["INSALIGN_ENGINE"] = cfg["engine"]
    peak = {"total": 0, "parent": 0}
    try:
        import psutil
        me = psutil.Process()
        def sample():
            while not stop.is_set():
                try:
                    procs = [me] + me.children(recursive=True)
                    rss = 0
                    for p in procs:
                        try:
                            rss += p.memory_info().rss
                        except psutil.Error:
                            pass
                    peak["total"] = max(peak["total"], rss)
                    peak["parent"] = max(peak["parent"], me.memory_info().rss)
                except psutil.Error:
                    pass
                stop.wait(0.02)
        stop = threading.Event()
        th = threading.Thread(target=sample, daemon=True)
        th.start()
    except ImportError:
        th = None
    from insalign.scenario.config import scenario_from_dict
    from insalign.engine.montecarlo import run_monte_carlo
    from insalign.engine.batch import engine_id as engine_name
    s = scenario_from_dict(cfg["scenario"])
    t = time.perf_counter()
    rep = run_monte_carlo(s, cfg["path"], n_jobs=cfg["n_jobs"], progress=False)
    wall = time.perf_counter() - t
    if th is not None:
        stop.set(); th.join()
    else:
        peak["parent"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        peak["total"] = peak["parent"] + resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    print(json.dumps({"wall_s": wall, "steps": rep.realisation_steps, "batch": rep.batch_size,
                      "engine": engine_name(), "rss_total_mib": peak["total"] / 2**20,
                      "rss_parent_mib": peak["parent"] / 2**20,
                      "file_mib": os.path.getsize(cfg["path"]) / 2**20}))
""")

ROOF = textwrap.dedent("""
    import json, math, os, sys, time
    import multiprocessing as mp
    import numpy as np

    def best_predict(B, N):
        rng = np.random.default_rng(0)
        Phi = np.eye(N) + 1e-3 * rng.standard_normal((B, N, N))
        PhiT = np.ascontiguousarray(np.swapaxes(Phi, 1, 2))
        P = np.broadcast_to(np.eye(N), (B, N, N)).copy()
        tmp, out = np.empty_like(P), np.empty_like(P)
        forms = {
            "matmul(matmul(Φ,P),Φᵀ contiguous)": lambda: (np.matmul(Phi, P, out=tmp), np.matmul(tmp, PhiT, out=out)),
            "matmul(Φ,matmul(P,Φᵀ contiguous))": lambda: (np.matmul(P, PhiT, out=tmp), np.matmul(Phi, tmp, out=out)),
            "matmul(matmul(Φ,P),swapaxes(Φ))": lambda: (np.matmul(Phi, P, out=tmp),
                                                         np.matmul(tmp, np.swapaxes(Phi, 1, 2), out=out)),
            "einsum(optimize)": lambda: np.einsum("bij,bjk,blk->bil", Phi, P, Phi, optimize=True, out=out),
        }
        best, name = None, None
        for k, f in forms.items():
            f()
            t = time.perf_counter()
            for _ in range(20):
                f()
            dt = time.perf_counter() - t
            if best is None or dt < best:
                best, name = dt, k
        return name

    def worker(cfg, batches, form, q):
        from insalign.core.seeds import run_streams
        from insalign.scenario.config import scenario_from_dict
        from insalign.physics.error_model import Discretisation
        from insalign.scenario.plan import make_plan
        plan = make_plan(scenario_from_dict(cfg["scenario"]))
        disc = Discretisation.build(plan.earth_rate_ned_rps, plan.gravity_ned, plan.step_dt_s)
        N, rows = plan.layout.n, plan.n_meas
        Phi0 = np.eye(N)
        Phi0[:12, :12] = disc.transition(plan.C_body_from_ned.T)
        seed = plan.scenario.monte_carlo.seed
        samples = plan.n_coarse + plan.n_sub * plan.n_steps
        Qd = np.resize(np.asarray(plan.qd_sigma, float) ** 2, N)
        H0 = np.zeros((rows, N))
        H0[:, :rows] = np.eye(rows)
        H0[3:, 6:9] = 0.1                               # rows that read the attitude as well
        t0 = time.perf_counter()
        for runs in batches:
            B = len(runs)
            gens = [run_streams(seed, int(r))["imu"] for r in runs]
            Phi = np.broadcast_to(Phi0, (B, N, N)).copy()
            PhiT = np.ascontiguousarray(np.swapaxes(Phi, 1, 2))
            P = np.broadcast_to(plan.P0, (B, N, N)).copy()
            tmp = np.empty_like(P)
            diag = P.reshape(B, N * N)[:, ::N + 1]
            H = np.broadcast_to(H0, (B, rows, N)).copy()
            HT = np.ascontiguousarray(np.swapaxes(H, 1, 2))
            PHT, HP, S = np.empty((B, N, rows)), np.empty((B, rows, N)), np.empty((B, rows, rows))
            KHP = np.empty_like(P)
            Rm = np.eye(rows) * 1e-4
            buf = np.empty((B, 512, 6))
            done_s, k = 0, 0
            while done_s < samples or k < plan.n_steps:
                if done_s < samples:
                    m = min(512, samples - done_s)
                    for b, g in enumerate(gens):
                        g.standard_normal((m, 6), out=buf[b, :m])
                    done_s += m
                for _ in range(min(128, plan.n_steps - k)):
                    if form.startswith("matmul(Φ,matmul"):
                        np.matmul(P, PhiT, out=tmp); np.matmul(Phi, tmp, out=P)
                    elif form.startswith("einsum"):
                        np.einsum("bij,bjk,blk->bil", Phi, P, Phi, optimize=True, out=tmp); P, tmp = tmp, P
                        diag = P.reshape(B, N * N)[:, ::N + 1]
                    elif "swapaxes" in form:
                        np.matmul(Phi, P, out=tmp); np.matmul(tmp, np.swapaxes(Phi, 1, 2), out=P)
                    else:
                        np.matmul(Phi, P, out=tmp); np.matmul(tmp, PhiT, out=P)
                    diag += Qd
                    if rows > 3:                        # the update its extra rows need
                        np.matmul(P, HT, out=PHT); np.matmul(H, P, out=HP)
                        np.matmul(H, PHT, out=S); S += Rm
                        L = np.linalg.cholesky(S)
                        K = np.swapaxes(np.linalg.solve(np.swapaxes(L, 1, 2), np.linalg.solve(L, HP)), 1, 2)
                        np.matmul(K, HP, out=KHP); P -= KHP
                k += min(128, plan.n_steps - k)
        q.put(time.perf_counter() - t0)

    if __name__ == "__main__":
        cfg = json.loads(sys.argv[1])
        from insalign.scenario.config import scenario_from_dict
        from insalign.filter.loop import LANES
        from insalign.io.store import RUN_CHUNK
        from insalign.engine.montecarlo import batches
        from insalign.scenario.plan import make_plan
        from insalign.engine.resources import choose_batch_size, effective_n_jobs
        os.environ["INSALIGN_ENGINE"] = cfg["engine"]
        plan = make_plan(scenario_from_dict(cfg["scenario"]))
        jobs = effective_n_jobs(cfg["n_jobs"])
        bs = choose_batch_size(plan, jobs, quantum=math.lcm(LANES, RUN_CHUNK), chunk=RUN_CHUNK)
        tasks = batches(plan.scenario.monte_carlo.runs, bs)
        form = best_predict(bs, plan.layout.n)
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        procs = [ctx.Process(target=worker, args=(cfg, tasks[w::jobs], form, q)) for w in range(jobs)]
        for p in procs:
            p.start()
        times = []
        while len(times) < len(procs):             # a worker that dies must not leave us waiting
            try:
                times.append(q.get(timeout=5))
            except Exception:
                dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
                if dead:
                    sys.exit(f"roofline worker failed (exit {dead[0]})")
        for p in procs:
            p.join()
        print(json.dumps({"wall_s": max(times), "batch": bs, "form": form,
                          "steps": plan.scenario.monte_carlo.runs * plan.n_steps,
                          "n_states": plan.layout.n, "n_meas": plan.n_meas}))
""")

VARIANTS = {"lkf": ("lkf", False), "lkf+mag": ("lkf", True), "ekf": ("ekf", False), "ekf+mag": ("ekf", True)}


def scenario(kind: str, mag: bool, runs: int, duration: float, record_every: int, path: str) -> dict:
    return {"name": "bench", "duration_s": duration, "filter": {"kind": kind},
            "magnetometer": {"enabled": mag}, "monte_carlo": {"runs": runs, "seed": 1},
            "output": {"path": path, "record_every": record_every}}


def measure(script: str, cfg: dict, timeout: float = 7200.0) -> dict:
    """Run ``script`` as a file (spawned multiprocessing children must be able to import it)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench_child.py")
        with open(path, "w") as fh:
            fh.write(script)
        out = subprocess.run([sys.executable, path, json.dumps(cfg)], check=True, capture_output=True,
                             text=True, timeout=timeout).stdout
    return json.loads(out.strip().splitlines()[-1])


def versions() -> str:
    import numba
    import numpy
    parts = [f"python {sys.version.split()[0]}", f"numpy {numpy.__version__}", f"numba {numba.__version__}"]
    try:
        from threadpoolctl import threadpool_info
        parts.append("BLAS: " + (", ".join(f"{i['internal_api']} {i['version']} ({i.get('architecture', '?')}, "
                                           f"{i['num_threads']} threads)" for i in threadpool_info()
                                           if i.get("user_api") == "blas") or "none"))
    except ImportError:
        pass
    import insalign
    parts.append(f"insalign {insalign.__version__}; CPUs {os.cpu_count()}")
    return "; ".join(parts)


def start_times(repeats: int = 3) -> None:
    """Wall time of `align run configs/default.yaml` (the README's main job) with a warm JIT cache
    and with an empty one (NUMBA_CACHE_DIR pointing at a new folder), best of ``repeats``."""
    align = os.path.join(os.path.dirname(sys.executable), "align")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cfg = os.path.join(root, "configs", "default.yaml")

    def once(env) -> float:
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            subprocess.run([align, "run", cfg, "--out", f"{tmp}/d.h5", "-q", "--force"], check=True, env=env,
                           capture_output=True)
            return time.perf_counter() - t

    base = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    once(base)                                                    # fill the user cache
    warm = min(once(base) for _ in range(repeats))
    cold = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as cache:
            cold.append(once(dict(base, NUMBA_CACHE_DIR=cache)))
    print(f"default scenario (align run configs/default.yaml, 50 runs × 600 s): warm {warm:.2f} s, "
          f"empty JIT cache {min(cold):.2f} s (best of {repeats})", flush=True)


#: issue 27's search: 4 IMUs × 5 latitudes × 3 procedures, 1800 s each
DESIGN_ARGS = ["--target", "heading_deg=0.1", "--target", "tilt_arcmin=1",
               "--imu", "preset:consumer-mems,preset:industrial-mems,preset:tactical,preset:navigation",
               "--latitude-deg", "-60,-23.2,0,45,70", "--procedure", "static,two-position,magnetometer",
               "--max-time-s", "1800", "--json", "-q"]


def design_time(repeats: int = 2) -> None:
    """Wall and CPU time of issue 27's `align design` search (warm JIT cache), best of ``repeats``,
    with the load average of the machine (other processes slow a wall time down)."""
    align = os.path.join(os.path.dirname(sys.executable), "align")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cfg = os.path.join(root, "configs", "default.yaml")

    def once() -> tuple[float, float, int]:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        r = subprocess.run([align, "design", "--scenario", cfg, *DESIGN_ARGS], check=True, capture_output=True,
                           text=True)
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return wall, cpu, len(json.loads(r.stdout)["cases"])

    once()                                                        # fills the JIT cache
    wall, cpu, n = min(once() for _ in range(repeats))
    print(f"align design ({n} cases × 1800 s, every 25 Hz step): wall {wall:.1f} s, CPU {cpu:.1f} s "
          f"(best of {repeats}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs)", flush=True)


#: the child that runs one console command and reports its wall time and peak RSS (its own process
#: tree's largest process: the getrusage of the children it waited for)
RUSAGE_CHILD = """import json, resource, subprocess, sys, time
t = time.perf_counter()
r = subprocess.run(sys.argv[1:], capture_output=True, text=True)
wall = time.perf_counter() - t
print(json.dumps({"code": r.returncode, "wall_s": wall, "err": r.stderr[-500:],
                  "rss_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""


def _timed(argv: list[str], cwd: str) -> dict:
    out = subprocess.run([sys.executable, "-c", RUSAGE_CHILD, *argv], capture_output=True, text=True, cwd=cwd,
                         check=True).stdout
    r = json.loads(out.strip().splitlines()[-1])
    if r["code"] != 0:
        raise SystemExit(f"bench: {' '.join(argv)} failed: {r['err']}")
    return r


def command_times(day: bool = False) -> None:
    """Wall time and peak RSS of the log commands on generated logs (warm JIT cache): `align process`
    of a 30-min 100 Hz static log, `align characterise` of a 1 h 200 Hz log (and of a 24 h 200 Hz log
    with ``day``: the memory bound), the cold `align precompile` (empty cache) and a warm one."""
    bindir = os.path.dirname(sys.executable)
    align = os.path.join(bindir, "align")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cfg = os.path.join(root, "configs", "default.yaml")
    mems = os.path.join(root, "configs", "imu", "industrial-mems.yaml")
    print(f"{'command':60} {'wall s':>8} {'peak RSS MiB':>13}", flush=True)

    def row(label: str, argv: list[str], cwd: str, env=None) -> None:
        if env is not None:
            argv = ["env", *[f"{k}={v}" for k, v in env.items()], *argv]
        r = _timed(argv, cwd)
        print(f"{label:60} {r['wall_s']:>8.2f} {r['rss_mib']:>13.0f}", flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([align, "imu", cfg, "--duration-s", "1800", "--out", "log30.h5", "--csv", "--force"],
                       cwd=tmp, check=True, capture_output=True)
        subprocess.run([align, "process", "log30.csv", "--scenario", cfg, "-o", "warm.h5", "-q", "--force"],
                       cwd=tmp, check=True, capture_output=True)                  # JIT cache
        row("align process (30 min, 100 Hz CSV, default scenario)",
            [align, "process", "log30.csv", "--scenario", cfg, "-o", "p.h5", "-q", "--force"], tmp)
        lengths = [(3600, "1 h")] + ([(86400, "24 h")] if day else [])
        for seconds, name in lengths:
            subprocess.run([align, "imu", mems, "--duration-s", str(seconds), "--set", "imu.rate_hz=200",
                            "--set", "ins.output_rate_hz=50", "--out", f"c{seconds}.h5", "--force"],
                           cwd=tmp, check=True, capture_output=True)
            row(f"align characterise ({name}, 200 Hz HDF5, industrial MEMS)",
                [align, "characterise", f"c{seconds}.h5", "-q", "--out", "c.h5", "--force"], tmp)
            os.remove(os.path.join(tmp, f"c{seconds}.h5"))
        with tempfile.TemporaryDirectory() as cache:
            row("align precompile (empty JIT cache: every shipped variant)", [align, "precompile", "-q"], tmp,
                env={"NUMBA_CACHE_DIR": cache})
        row("align precompile (warm: only loads)", [align, "precompile", "-q"], tmp)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--duration", type=float, default=600.0, help="navigation seconds per run")
    ap.add_argument("--record-every", type=int, default=25)
    ap.add_argument("--jobs", default="1,2")
    ap.add_argument("--engines", default="compiled", help="compiled and/or reference (slow: tests only)")
    ap.add_argument("--start", action="store_true", help="also the default scenario's warm and cold start times")
    ap.add_argument("--variants", action="store_true", help="also LKF+mag, EKF and EKF+mag (2 jobs)")
    ap.add_argument("--roofline", action="store_true", help="time the unavoidable work alone and print the ratio")
    ap.add_argument("--target", action="store_true", help="issue 8: 1000 runs × 3600 s, record_every 250, 2 jobs")
    ap.add_argument("--design", action="store_true", help="issue 27: the align design search's wall time")
    ap.add_argument("--commands", action="store_true",
                    help="align process (30 min log), characterise (1 h 200 Hz), precompile: wall and peak RSS")
    ap.add_argument("--day", action="store_true", help="with --commands: also a 24 h 200 Hz characterise (memory)")
    a = ap.parse_args()
    if a.target:
        a.runs, a.duration, a.record_every, a.jobs, a.roofline = 1000, 3600.0, 250, "2", True
    engines = a.engines.split(",")
    print(versions())
    if a.start:
        start_times()
    if a.design:
        design_time()
    if a.commands:
        command_times(a.day)
    if a.runs == 0 and (a.start or a.design or a.commands):
        return
    print(f"scenario: default site/IMU, {a.runs} runs × {a.duration:g} s ({int(a.duration * 25)} steps/run), "
          f"record_every {a.record_every}, HDF5 gzip; peak RSS = whole process tree")
    head = (f"{'filter':8} {'engine':12} {'jobs':>4} {'batch':>5} {'wall s':>8} {'real.-steps/s':>14} "
            f"{'per core':>11} {'RSS MiB':>8} {'file MiB':>8}")
    if a.roofline:
        head += f" {'roofline/s':>12} {'ratio':>6}"
    print(head, flush=True)
    rows = [("lkf", e, int(j)) for e in engines for j in a.jobs.split(",")]
    if a.variants:
        rows += [(v, e, int(a.jobs.split(",")[-1])) for v in ("lkf+mag", "ekf", "ekf+mag") for e in engines]
    forms = set()
    for variant, engine, jobs in rows:
        kind, mag = VARIANTS[variant]
        with tempfile.TemporaryDirectory() as tmp:
            cfg = {"scenario": scenario(kind, mag, a.runs, a.duration, a.record_every, f"{tmp}/b.h5"),
                   "path": f"{tmp}/b.h5", "n_jobs": jobs, "engine": engine}
            r = measure(CHILD, cfg)
        rate = r["steps"] / r["wall_s"]
        line = (f"{variant:8} {r['engine']:12} {jobs:>4} {r['batch']:>5} {r['wall_s']:>8.2f} {rate:>14,.0f} "
                f"{rate / jobs:>11,.0f} {r['rss_total_mib']:>8.0f} {r['file_mib']:>8.1f}")
        if a.roofline:
            cfg = {"scenario": scenario(kind, mag, a.runs, a.duration, a.record_every, "unused.h5"),
                   "n_jobs": jobs, "engine": engine}
            rf = measure(ROOF, cfg)
            forms.add(rf["form"])
            line += f" {rf['steps'] / rf['wall_s']:>12,.0f} {r['wall_s'] / rf['wall_s']:>6.2f}"
        print(line, flush=True)
    if forms:
        print("roofline predict form:", ", ".join(sorted(forms)))


if __name__ == "__main__":
    main()
