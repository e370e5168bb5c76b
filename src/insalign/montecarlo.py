"""Monte Carlo runner: seeded batches of realisations on a joblib pool, streamed to HDF5.

Determinism: run r draws only from ``SeedSequence(seed).spawn(runs)[r]`` and the per-run
arithmetic does not depend on which other runs share its batch, so the stored datasets are
bit-identical whatever ``n_jobs`` and ``batch_size``.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from .alignment import run_batch
from .config import Scenario
from .health import check_batch
from .plan import Plan, make_plan
from .store import ResultsWriter

#: Memory budget for the histories one task returns (bytes); bounds the batch size. About
#: 3 × n_jobs + 2 such results can be alive at once (being built, pickled, queued, written).
BATCH_MEMORY_BYTES = 32 * 2**20
#: Peak RSS of a whole run (parent + workers) to stay within; per-task histories may exceed
#: BATCH_MEMORY_BYTES while the base RSS below leaves room for them.
RSS_BUDGET_BYTES = 768 * 2**20
#: Measured base RSS of the parent and of one worker per engine (numba adds ~100 MiB).
BASE_RSS_BYTES = {"parent": 150 * 2**20, "numpy": 80 * 2**20, "numba": 200 * 2**20}
#: Largest batch: beyond this the lock-step arrays stop gaining from vectorisation.
MAX_BATCH = 1024
#: Smallest batch worth vectorising (numpy: per-call overhead; numba: one full lane block).
MIN_BATCH = {"numpy": 256, "numba": 64}
#: Tasks per worker to aim for, so that the parent's HDF5 writing overlaps the computation.
TASKS_PER_WORKER = 4


def effective_n_jobs(n_jobs: int) -> int:
    return (os.cpu_count() or 1) if n_jobs == -1 else max(1, n_jobs)


def bytes_per_run(plan: Plan) -> int:
    """Bytes of the recorded histories of one run (what a task returns per run)."""
    per_record = 5 * 12 + 2 * plan.n_meas + 2 + (6 if plan.kind == "ekf" else 0)
    return 8 * per_record * plan.n_records


def choose_batch_size(plan: Plan, n_workers: int, requested: int | None = None) -> int:
    """Runs per task, from the machine (cache, memory) and the engine; never changes the results.

    * cache: the numpy engine wants the batch's working set (:func:`~insalign.alignment.working_bytes_per_run`)
      in its share of the last-level cache (≥ MIN_BATCH for the per-call overhead); the numba
      engine works in lane blocks and only needs whole blocks;
    * memory: about 3·n_workers + 2 task results can be alive at once; each may take what
      RSS_BUDGET_BYTES leaves after the engine's base RSS (at least BATCH_MEMORY_BYTES), and at
      most that share of the available memory — peak RSS does not grow with the number of runs;
    * tasks: about TASKS_PER_WORKER tasks per worker when the runs allow it (overlap with the
      parent's writing, balance), but not below MIN_BATCH;
    * rounded to whole lane blocks (numba) or HDF5 run chunks (numpy) when large enough.
    """
    from .alignment import engine_name, machine_caches, working_bytes_per_run

    runs = plan.scenario.monte_carlo.runs
    if requested:
        return min(requested, runs)
    engine = engine_name()
    caches = machine_caches()
    if engine == "numba":
        from .alignment import NUMBA_LANES as quantum
        by_cache = MAX_BATCH
    else:
        from .store import RUN_CHUNK as quantum
        llc_share = caches["L3"] // max(1, min(caches["L3_shared_by"], n_workers))
        by_cache = max(MIN_BATCH[engine], llc_share // working_bytes_per_run(plan, engine))
    try:
        available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        available = 4 * 2**30
    in_flight = 3 * n_workers + 2
    room = RSS_BUDGET_BYTES - BASE_RSS_BYTES["parent"] - n_workers * BASE_RSS_BYTES[engine]
    budget = min(max(BATCH_MEMORY_BYTES, room // in_flight), available // in_flight)
    by_memory = max(1, budget // bytes_per_run(plan))
    by_tasks = max(MIN_BATCH[engine], math.ceil(runs / (TASKS_PER_WORKER * n_workers)))
    cap = int(max(1, min(by_cache, by_memory, MAX_BATCH, runs)))
    bs = min(cap, by_tasks)
    bs = math.ceil(runs / math.ceil(runs / bs))           # the same size for every task
    if quantum <= bs < runs:                              # whole blocks, within the caps
        up = math.ceil(bs / quantum) * quantum
        bs = up if up <= cap else max(quantum, bs // quantum * quantum)
    return int(max(1, bs))


def batches(runs: int, batch_size: int) -> list[np.ndarray]:
    return [np.arange(r0, min(runs, r0 + batch_size)) for r0 in range(0, runs, batch_size)]


@dataclass
class RunReport:
    path: Path
    runs: int
    n_jobs: int
    batch_size: int
    wall_s: float
    realisation_steps: int

    @property
    def steps_per_s(self) -> float:
        return self.realisation_steps / self.wall_s if self.wall_s > 0 else float("nan")


class Interrupted(Exception):
    """The run stopped early (SIGINT/SIGTERM); the finished runs are kept in ``partial``."""

    def __init__(self, partial: Path, done: int, total: int):
        super().__init__(f"interrupted: {done} of {total} runs kept in {partial}")
        self.partial, self.done, self.total = partial, done, total


_STOP = threading.Event()


@contextlib.contextmanager
def _stop_on_signals():
    """SIGINT and SIGTERM in the parent stop the run and keep the finished runs.

    The handler raises KeyboardInterrupt where the main thread is; should that land in a place
    that swallows it (a finaliser), the flag still stops the loop after the current batch.
    """
    _STOP.clear()
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        _STOP.set()
        raise KeyboardInterrupt

    def unraisable(u, default=sys.unraisablehook):
        # an interrupt that lands in a finaliser is already recorded in _STOP: no traceback
        if not isinstance(u.exc_value, KeyboardInterrupt):
            default(u)

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    old_hook, sys.unraisablehook = sys.unraisablehook, unraisable
    try:
        yield
    finally:
        sys.unraisablehook = old_hook
        for sig, h in old.items():
            signal.signal(sig, h)


@contextlib.contextmanager
def _pool(backend: str, n_jobs: int, scheduler: str | None):
    """A joblib Parallel over loky processes, or over an existing Dask distributed cluster."""
    if backend == "dask":
        try:
            from dask.distributed import Client
        except ImportError:
            from .config import ConfigError

            raise ConfigError("monte_carlo.backend: dask needs the optional extra: "
                              "pip install 'insalign[dask]'") from None
        from joblib import parallel_config

        with Client(scheduler, set_as_default=False) if scheduler else Client(processes=True) as client, \
                parallel_config(backend="dask", client=client):
            yield Parallel(n_jobs=-1, return_as="generator_unordered")
    else:
        yield Parallel(n_jobs=n_jobs, return_as="generator_unordered", backend="loky")


def warn(message: str) -> None:
    """One warning line on stderr."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


def run_monte_carlo(scenario: Scenario, path: str | Path | None = None, *, n_jobs: int | None = None,
                    batch_size: int | None = None, progress: bool = True, compression: str | None = "gzip",
                    resume: bool = False, backend: str | None = None, scheduler: str | None = None) -> RunReport:
    """Run every realisation of ``scenario`` and write the results file.

    Parameters
    ----------
    scenario : Scenario
    path : path, optional
        Target file; default ``scenario.output.path``. Written under ``<path>.partial`` and
        renamed on success.
    n_jobs, batch_size, backend, scheduler : optional
        Override ``scenario.monte_carlo``.
    resume : bool
        Continue ``<path>.partial`` (same scenario and insalign version): only the missing runs
        are computed; the datasets equal those of an uninterrupted run.

    Raises
    ------
    Interrupted
        On SIGINT/SIGTERM, after closing the partial file with every finished run in it.
    """
    plan = make_plan(scenario)
    mc = scenario.monte_carlo
    target = Path(path or scenario.output.path)
    backend = backend or mc.backend
    scheduler = scheduler or mc.scheduler
    workers = effective_n_jobs(mc.n_jobs if n_jobs is None else n_jobs)
    bs = choose_batch_size(plan, workers, batch_size or mc.batch_size)
    t0 = time.perf_counter()
    with ResultsWriter(target, plan, compression=compression, resume=resume) as writer:
        todo = writer.pending_runs()
        tasks = [todo[i:i + bs] for i in range(0, len(todo), bs)]
        try:
            with _stop_on_signals(), _Progress(mc.runs, progress, mc.runs - len(todo)) as bar, \
                    _pool(backend, workers, scheduler) as pool:
                for res in pool(delayed(run_batch)(plan, idx) for idx in tasks):
                    failures = check_batch(res, plan.record_steps, plan.step_dt_s)
                    for fl in failures:
                        warn(fl.message())
                    writer.write_batch(res, failures)
                    bar.advance(len(res.runs))
                    if _STOP.is_set():
                        raise KeyboardInterrupt
        except KeyboardInterrupt:
            done = int(np.count_nonzero(writer.f["runs/done"][...]))
            raise Interrupted(writer.tmp, done, mc.runs) from None
        writer.commit()
    wall = time.perf_counter() - t0
    return RunReport(target, mc.runs, workers, bs, wall, len(todo) * plan.n_steps)


class _Progress:
    """A rich progress bar on stderr: runs done and time left (silent when disabled)."""

    def __init__(self, total: int, enabled: bool, completed: int = 0):
        self.total, self.enabled, self.completed = total, enabled, completed
        self._p = None

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._p = Progress(TextColumn("runs"), BarColumn(), MofNCompleteColumn(),
                               TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                               console=Console(stderr=True), transient=False)
            self._p.__enter__()
            self._task = self._p.add_task("runs", total=self.total, completed=self.completed)
        return self

    def advance(self, n: int) -> None:
        if self._p is not None:
            self._p.advance(self._task, n)

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.__exit__(*exc)
        return False
