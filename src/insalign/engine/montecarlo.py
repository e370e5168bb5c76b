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
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from insalign.core.files import partial_path
from insalign.core.interrupts import stop_on_signals
from insalign.core.text import human_bytes
from insalign.engine.batch import engine_id, run_batch, warm_up
from insalign.engine.health import NoUsableRuns, check_batch
from insalign.engine.resources import (
    choose_batch_size,
    effective_n_jobs,
    estimate_file_bytes,
    free_bytes,
    tasks_in_flight,
)
from insalign.filter.loop import LANES
from insalign.io.store import RUN_CHUNK, NoSpace, ResultsWriter, chunk_moments, encode_batch, fletcher32
from insalign.scenario.config import ConfigError, Scenario, run_options
from insalign.scenario.plan import make_plan


def compute_batch(plan, runs, compression):
    """One task, run in a worker: simulate and filter the runs, cut numerically failed ones
    (:func:`insalign.engine.health.check_batch`), filter the file's chunks and take each chunk's
    across-run moments — compression and statistics happen here, in parallel, not in the parent.
    Returns ``(batch, failures, moments)`` (for a batch off the chunk grid: the plain arrays and
    no moments; the parent writes and reads it back)."""
    res = run_batch(plan, runs)
    failures = check_batch(res, plan.record_steps, plan.step_dt_s, plan.layout.names)
    encoded = encode_batch(res, plan, compression)
    if encoded is None:
        return res, failures, None
    return encoded, failures, chunk_moments(res, failures)


def batches(runs: int, batch_size: int) -> list[np.ndarray]:
    return [np.arange(r0, min(runs, r0 + batch_size)) for r0 in range(0, runs, batch_size)]


@dataclass
class RunReport:
    """What a run did: ``runs`` the file holds, ``computed`` of them in this call (fewer after
    ``--resume``), ``realisation_steps`` = computed × ``n_steps`` (what the speed counts)."""

    path: Path
    runs: int
    n_jobs: int
    batch_size: int
    wall_s: float
    realisation_steps: int
    engine: str = ""
    computed: int = 0
    n_steps: int = 0

    @property
    def steps_per_s(self) -> float:
        return self.realisation_steps / self.wall_s if self.wall_s > 0 else float("nan")


class Interrupted(Exception):
    """The run stopped early (SIGINT/SIGTERM); the finished runs are kept in ``partial``."""

    def __init__(self, partial: Path, done: int, total: int):
        super().__init__(f"interrupted: {done} of {total} runs kept in {partial}")
        self.partial, self.done, self.total = partial, done, total


_STOP = threading.Event()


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


def _die_with_parent(parent: int) -> None:
    """Worker initializer: end this worker when the parent dies, however it dies (SIGKILL
    included: no handler runs then, and loky's workers ran on for minutes). On Linux the kernel
    sends the SIGKILL (PR_SET_PDEATHSIG: works even while a numba kernel holds the GIL);
    elsewhere a daemon thread polls the parent's pid."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            PR_SET_PDEATHSIG = 1
            if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL) == 0:
                if os.getppid() != parent:           # it died before the prctl took effect
                    os._exit(1)
                return
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl: poll instead
            pass

    def watch():  # pragma: no cover - non-Linux fallback
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="insalign-parent-watch", daemon=True).start()


class _Loky:
    """Local worker processes (loky, as joblib uses them)."""

    def __init__(self, n_workers: int):
        from joblib.externals.loky import get_reusable_executor

        self.ex = get_reusable_executor(max_workers=n_workers, timeout=60, initializer=_die_with_parent,
                                        initargs=(os.getpid(),))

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
            raise ConfigError("monte_carlo.backend: dask needs the optional extra: "
                              "pip install 'insalign[dask]'") from None

        try:        # an unreachable scheduler: one line after 10 s, not dask's 30 s
            client = Client(scheduler, set_as_default=False, timeout="10s") if scheduler else Client(processes=True)
        except OSError as e:
            raise ConfigError(f"monte_carlo.scheduler {scheduler}: cannot reach the Dask scheduler ({e})") from None
        with client:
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
                    resume: bool = False, backend: str | None = None, scheduler: str | None = None,
                    check_space: bool = True) -> RunReport:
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
    check_space : bool
        Refuse (:class:`insalign.io.store.NoSpace`) a file estimated larger than the free space of
        the target's file system (:func:`insalign.engine.resources.estimate_file_bytes`), before any
        computation.

    Raises
    ------
    ConfigError
        If an option breaks the rule of its ``monte_carlo`` key (before any file is opened).
    Interrupted
        On SIGINT/SIGTERM, after closing the partial file with every finished run in it.
    InUse
        If another run writes to the same target (its ``<target>.lock``); nothing is touched.
    NoUsableRuns
        If every run failed numerically: no file is written, the partial file is removed.
    """
    # the options follow the rules of the monte_carlo keys, but stay out of the scenario stored
    # in the file: they change no number, and --resume compares that scenario
    opts = run_options(scenario.monte_carlo, n_jobs=n_jobs, batch_size=batch_size, backend=backend,
                       scheduler=scheduler)
    plan = make_plan(scenario)
    mc = scenario.monte_carlo
    target = Path(path or scenario.output.path)
    size, free = _room(plan, target, compression, resume)
    if check_space and size > free:
        raise NoSpace(f"{target}: the results file would take about {human_bytes(size)} ({mc.runs} runs × "
                      f"{plan.n_records} records), {human_bytes(free)} are free there; fewer runs, a larger "
                      "output.record_every or --yes to try anyway")
    warm_up(plan)                                 # compile (or load the cache) once, here, not per worker
    fletcher32(np.zeros(2, np.uint8))             # likewise the workers' chunk checksum
    backend, scheduler = opts.backend, opts.scheduler
    workers = effective_n_jobs(opts.n_jobs, plan)
    if backend == "dask":
        workers = max(workers, 1)
    bs = choose_batch_size(plan, workers, opts.batch_size, quantum=math.lcm(LANES, RUN_CHUNK), chunk=RUN_CHUNK)
    t0 = time.perf_counter()
    no_usable = None
    with ResultsWriter(target, plan, compression=compression, resume=resume, engine=engine_id()) as writer:
        todo = writer.pending_runs()
        if progress:                     # the start line: what is computed and how big it gets
            print(f"{target}: {len(todo)}" + (f" of {mc.runs}" if len(todo) < mc.runs else "")
                  + (" run" if mc.runs == 1 else " runs")
                  + f" × {plan.n_steps} steps, about {human_bytes(size)} to write ({human_bytes(free)} free)",
                  file=sys.stderr, flush=True)
        tasks = [todo[i:i + bs] for i in range(0, len(todo), bs)]
        # failures are announced once a healthy run exists; if none ever does, the one error line
        # of NoUsableRuns replaces them all
        usable = int(np.count_nonzero(writer.f["runs/done"][...] & (writer.f["runs/failed_record"][...] < 0)))
        held = []
        try:
            _STOP.clear()                    # SIGINT/SIGTERM stop the run after the batch, keeping what is done
            with stop_on_signals(also=_STOP), _Progress(mc.runs, progress, mc.runs - len(todo)) as bar, \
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
            writer.discard()                 # only failed runs in it: a resume would fail alike
    if no_usable is not None:
        raise no_usable
    wall = time.perf_counter() - t0
    return RunReport(target, mc.runs, workers, bs, wall, len(todo) * plan.n_steps, engine_id(),
                     computed=len(todo), n_steps=plan.n_steps)


def _room(plan, target: Path, compression: str | None, resume: bool) -> tuple[int, int]:
    """(estimated bytes still to be written, free bytes) for the target's file system; a resumed
    partial file already holds part of the estimate."""
    size = estimate_file_bytes(plan, compression)
    partial = partial_path(target)
    if resume and partial.is_file():
        size = max(0, size - partial.stat().st_size)
    return size, free_bytes(target)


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
