"""Monte Carlo runner: seeded batches of realisations on a joblib pool, streamed to HDF5.

Determinism: run r draws only from ``SeedSequence(seed).spawn(runs)[r]`` and the per-run
arithmetic does not depend on which other runs share its batch, so the stored datasets are
bit-identical whatever ``n_jobs`` and ``batch_size``.
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import Scenario, run_options
from .engine import LANES, engine_id, run_batch, warm_up
from .health import NoUsableRuns, check_batch
from .plan import make_plan
from .resources import choose_batch_size, effective_n_jobs, tasks_in_flight
from .store import RUN_CHUNK, ResultsWriter, chunk_moments, encode_batch, fletcher32, partial_path


def compute_batch(plan, runs, compression):
    """One task, run in a worker: simulate and filter the runs, cut numerically failed ones
    (:func:`insalign.health.check_batch`), filter the file's chunks and take each chunk's
    across-run moments — compression and statistics happen here, in parallel, not in the parent.
    Returns ``(batch, failures, moments)`` (for a batch off the chunk grid: the plain arrays and
    no moments; the parent writes and reads it back)."""
    res = run_batch(plan, runs)
    failures = check_batch(res, plan.record_steps, plan.step_dt_s)
    encoded = encode_batch(res, plan, compression)
    if encoded is None:
        return res, failures, None
    return encoded, failures, chunk_moments(res, failures)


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
    engine: str = ""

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


class _InProcess:
    """One worker: the tasks run in this process, one at a time, when their result is asked for."""

    def submit(self, fn, *args):
        return _Deferred(fn, args)

    @staticmethod
    def wait_any(pending):
        return [pending[0]]


class _Deferred:
    def __init__(self, fn, args):
        self.fn, self.args = fn, args

    def result(self):
        return self.fn(*self.args)

    def cancel(self):
        return True


class _Loky:
    """Local worker processes (loky, as joblib uses them)."""

    def __init__(self, n_workers: int):
        from joblib.externals.loky import get_reusable_executor

        self.ex = get_reusable_executor(max_workers=n_workers, timeout=60)

    def submit(self, fn, *args):
        return self.ex.submit(fn, *args)

    @staticmethod
    def wait_any(pending):
        from concurrent.futures import FIRST_COMPLETED, wait

        return list(wait(pending, return_when=FIRST_COMPLETED).done)


class _Dask:
    """An existing Dask distributed cluster (``--scheduler``) or a local one."""

    def __init__(self, client):
        self.client = client

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    @staticmethod
    def wait_any(pending):
        # distributed.wait needs a default client; ours is private (set_as_default=False)
        while True:
            done = [f for f in pending if f.done()]
            if done:
                return done
            time.sleep(0.01)


@contextlib.contextmanager
def _pool(backend: str, n_workers: int, scheduler: str | None):
    if backend == "dask":
        try:
            from dask.distributed import Client
        except ImportError:
            from .config import ConfigError

            raise ConfigError("monte_carlo.backend: dask needs the optional extra: "
                              "pip install 'insalign[dask]'") from None
        with Client(scheduler, set_as_default=False) if scheduler else Client(processes=True) as client:
            yield _Dask(client)
    elif n_workers == 1:
        yield _InProcess()
    else:
        pool = _Loky(n_workers)
        try:
            yield pool
        except BaseException:
            pool.ex.shutdown(wait=False, kill_workers=True)     # no worker outlives an interrupt
            raise


def bounded_map(pool, fn, tasks, window: int):
    """Results of ``fn(*task)`` in completion order, with at most ``window`` tasks submitted and
    not yet consumed: finished results never pile up in the parent, whatever the record rate."""
    todo = iter(tasks)
    pending = deque()
    try:
        for task in todo:
            pending.append(pool.submit(fn, *task))
            if len(pending) >= window:
                break
        while pending:
            for fut in pool.wait_any(list(pending)):
                pending.remove(fut)
                res = fut.result()
                for task in todo:                 # refill before handing the result out
                    pending.append(pool.submit(fn, *task))
                    break
                yield res
    finally:
        for fut in pending:
            fut.cancel()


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
    ConfigError
        If an option breaks the rule of its ``monte_carlo`` key (before any file is opened).
    Interrupted
        On SIGINT/SIGTERM, after closing the partial file with every finished run in it.
    NoUsableRuns
        If every run failed numerically: no file is written, the partial file is removed.
    """
    # the options follow the rules of the monte_carlo keys, but stay out of the scenario stored
    # in the file: they change no number, and --resume compares that scenario
    opts = run_options(scenario.monte_carlo, n_jobs=n_jobs, batch_size=batch_size, backend=backend,
                       scheduler=scheduler)
    plan = make_plan(scenario)
    warm_up(plan)                                 # compile (or load the cache) once, here, not per worker
    fletcher32(np.zeros(2, np.uint8))             # likewise the workers' chunk checksum
    mc = scenario.monte_carlo
    target = Path(path or scenario.output.path)
    backend, scheduler = opts.backend, opts.scheduler
    workers = effective_n_jobs(opts.n_jobs, plan)
    if backend == "dask":
        workers = max(workers, 1)
    bs = choose_batch_size(plan, workers, opts.batch_size, quantum=math.lcm(LANES, RUN_CHUNK), chunk=RUN_CHUNK)
    t0 = time.perf_counter()
    no_usable = None
    with ResultsWriter(target, plan, compression=compression, resume=resume, engine=engine_id()) as writer:
        todo = writer.pending_runs()
        tasks = [todo[i:i + bs] for i in range(0, len(todo), bs)]
        # failures are announced once a healthy run exists; if none ever does, the one error line
        # of NoUsableRuns replaces them all
        usable = int(np.count_nonzero(writer.f["runs/done"][...] & (writer.f["runs/failed_record"][...] < 0)))
        held = []
        try:
            with _stop_on_signals(), _Progress(mc.runs, progress, mc.runs - len(todo)) as bar, \
                    _pool(backend, workers, scheduler) as pool:
                work = ((plan, idx, compression) for idx in tasks)
                for res, failures, moments in bounded_map(pool, compute_batch, work, tasks_in_flight(workers)):
                    usable += len(res.runs) - len(failures)
                    held.extend(failures)
                    if usable:
                        for fl in held:
                            warn(fl.message())
                        held.clear()
                    writer.write_batch(res, failures, moments)
                    bar.advance(len(res.runs))
                    if _STOP.is_set():
                        raise KeyboardInterrupt
        except KeyboardInterrupt:
            for fl in held:
                warn(fl.message())
            done = int(np.count_nonzero(writer.f["runs/done"][...]))
            raise Interrupted(writer.tmp, done, mc.runs) from None
        if usable:
            writer.commit()
        else:
            first = (min(held, key=lambda fl: fl.run).where() if held
                     else str(writer.f.attrs.get("failures", "")).split("\n")[0].split("; the run")[0])
            no_usable = NoUsableRuns(target, mc.runs, first)
    if no_usable is not None:
        partial_path(target).unlink(missing_ok=True)    # only failed runs in it: a resume would fail alike
        raise no_usable
    wall = time.perf_counter() - t0
    return RunReport(target, mc.runs, workers, bs, wall, len(todo) * plan.n_steps, engine_id())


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
