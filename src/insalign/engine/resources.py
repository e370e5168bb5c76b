"""Machine resources: workers, batch size, tasks in flight, memory budget. Nothing physical.

None of these choices changes a number in a results file (a run's arithmetic does not depend
on its batch, lane or chunk); they only set speed and peak memory.
"""

from __future__ import annotations

import math
import os
import shutil

from insalign.core.schema import axis_lengths, recorded
from insalign.scenario.plan import Plan

#: Peak RSS of a whole run (parent + workers) to stay within.
RSS_BUDGET_BYTES = 768 * 2**20
#: Measured base RSS of the parent and of one worker (numpy, numba, h5py and the loaded kernels).
BASE_RSS_BYTES = {"parent": 200 * 2**20, "worker": 200 * 2**20}
#: Smallest memory budget for one task's histories.
MIN_TASK_BYTES = 16 * 2**20
#: Largest batch: beyond it nothing is gained (the kernel works a lane block at a time).
MAX_BATCH = 1024
#: Tasks per worker to aim for, so that the parent's writing overlaps the computation.
TASKS_PER_WORKER = 4


#: A worker process takes about a second to start (interpreter, numpy, numba, h5py, the cached
#: kernels): with ``n_jobs: -1`` a further worker is started only for at least this many
#: realisation-steps (≈ 1.5 s of work at ~1 M steps/s per core), so small jobs run in-process.
MIN_STEPS_PER_WORKER = 1_500_000


def effective_n_jobs(n_jobs: int, plan: Plan | None = None) -> int:
    """Worker processes for ``n_jobs``, never more than the CPUs. −1: as many as pay for their
    start-up (:data:`MIN_STEPS_PER_WORKER`, when the plan is given), up to one per CPU."""
    cpus = os.cpu_count() or 1
    if n_jobs != -1:
        return max(1, min(int(n_jobs), cpus))
    if plan is None:
        return cpus
    steps = plan.scenario.monte_carlo.runs * plan.n_steps
    return int(max(1, min(cpus, steps // MIN_STEPS_PER_WORKER)))


def tasks_in_flight(n_workers: int) -> int:
    """Tasks submitted but not yet written: each worker busy with one and holding one finished,
    plus one being written by the parent — what bounds the parent's memory at any record rate."""
    return 2 * n_workers + 1


def bytes_per_run(plan: Plan) -> int:
    """Bytes of the recorded histories of one run (what a task returns per run)."""
    lengths = axis_lengths(plan.n_records, plan.n_meas, plan.layout.n, plan.layout.n_calibration)
    total = 0
    for a in recorded(plan.kind):
        total += math.prod(lengths[ax] for ax in a.axes)
    return 8 * total


#: Typical ratio of gzip (shuffle + deflate 1) on the recorded histories (typically about 1.5×).
GZIP_RATIO = 1.5


def estimate_file_bytes(plan: Plan, compression: str | None = "gzip") -> int:
    """Expected size of the results file: the runs' histories (compressed by :data:`GZIP_RATIO`)
    plus the statistics (a few arrays per record, not compressed); an estimate, not a bound."""
    runs = plan.scenario.monte_carlo.runs
    histories = runs * bytes_per_run(plan) / (GZIP_RATIO if compression == "gzip" else 1.0)
    return int(histories + 4 * bytes_per_run(plan) + 2**20)


def free_bytes(path) -> int:
    """Free space for a user on the file system that ``path`` (or its nearest existing parent) is on."""
    from pathlib import Path

    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def available_memory() -> int:
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 4 * 2**30


def choose_batch_size(plan: Plan, n_workers: int, requested: int | None = None, quantum: int = 16,
                      chunk: int = 8) -> int:
    """Runs per task from the memory budget, the number of workers and the quantum (a multiple of
    the kernel's lane block and of the file's run chunk); when the memory budget allows less
    than a quantum, whole run chunks (``chunk``): a task of whole chunks is compressed in its
    worker (:func:`insalign.io.store.encode_batch`).

    * memory: :func:`tasks_in_flight` task results can be alive at once (being built,
      pickled, written); each may take what RSS_BUDGET_BYTES leaves after the base RSS (at
      least MIN_TASK_BYTES), and at most that share of the available memory;
    * tasks: about TASKS_PER_WORKER tasks per worker (overlap with the parent's writing and
      balance), with at least one quantum per task;
    * a whole number of quanta, or of chunks under a tight budget (the last task takes the rest).
    """
    runs = plan.scenario.monte_carlo.runs
    if requested:
        return max(1, min(int(requested), runs))
    in_flight = tasks_in_flight(n_workers)
    room = RSS_BUDGET_BYTES - BASE_RSS_BYTES["parent"] - n_workers * BASE_RSS_BYTES["worker"]
    budget = min(max(MIN_TASK_BYTES, room // in_flight), available_memory() // in_flight)
    by_memory = max(1, budget // bytes_per_run(plan))
    cap = int(max(1, min(by_memory, MAX_BATCH, runs)))
    q = quantum if cap >= quantum else chunk
    by_tasks = max(q, math.ceil(runs / (TASKS_PER_WORKER * n_workers)))
    bs = min(cap, by_tasks)
    if bs < runs:                                         # whole quanta, within the cap
        up = math.ceil(bs / q) * q
        bs = up if up <= cap else max(q, bs // q * q)
    return int(max(1, min(bs, runs)))
