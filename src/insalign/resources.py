"""Machine resources: workers, batch size, tasks in flight, memory budget. Nothing physical.

None of these choices changes a number in a results file (a run's arithmetic does not depend
on its batch, lane or chunk); they only set speed and peak memory.
"""

from __future__ import annotations

import math
import os

from .plan import Plan
from .schema import axis_lengths, recorded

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


def effective_n_jobs(n_jobs: int) -> int:
    """Worker processes for ``n_jobs`` (−1: one per CPU), never more than the CPUs."""
    cpus = os.cpu_count() or 1
    return cpus if n_jobs == -1 else max(1, min(int(n_jobs), cpus))


def tasks_in_flight(n_workers: int) -> int:
    """Tasks submitted but not yet written: each worker busy with one and holding one finished,
    plus one being written by the parent — what bounds the parent's memory at any record rate."""
    return 2 * n_workers + 1


def bytes_per_run(plan: Plan) -> int:
    """Bytes of the recorded histories of one run (what a task returns per run)."""
    lengths = axis_lengths(plan.n_records, plan.n_meas)
    total = 0
    for a in recorded(plan.kind):
        total += math.prod(lengths[ax] for ax in a.axes)
    return 8 * total


def available_memory() -> int:
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 4 * 2**30


def choose_batch_size(plan: Plan, n_workers: int, requested: int | None = None, lanes: int = 16) -> int:
    """Runs per task from the memory budget, the number of workers and the lane block.

    * memory: :func:`tasks_in_flight` task results can be alive at once (being built,
      pickled, written); each may take what RSS_BUDGET_BYTES leaves after the base RSS (at
      least MIN_TASK_BYTES), and at most that share of the available memory;
    * tasks: about TASKS_PER_WORKER tasks per worker (overlap with the parent's writing and
      balance), with at least one full lane block per task;
    * the same size for every task, in whole lane blocks when large enough.
    """
    runs = plan.scenario.monte_carlo.runs
    if requested:
        return max(1, min(int(requested), runs))
    in_flight = tasks_in_flight(n_workers)
    room = RSS_BUDGET_BYTES - BASE_RSS_BYTES["parent"] - n_workers * BASE_RSS_BYTES["worker"]
    budget = min(max(MIN_TASK_BYTES, room // in_flight), available_memory() // in_flight)
    by_memory = max(1, budget // bytes_per_run(plan))
    by_tasks = max(lanes, math.ceil(runs / (TASKS_PER_WORKER * n_workers)))
    cap = int(max(1, min(by_memory, MAX_BATCH, runs)))
    bs = min(cap, by_tasks)
    bs = math.ceil(runs / math.ceil(runs / bs))           # the same size for every task
    if lanes <= bs < runs:                                # whole lane blocks, within the cap
        up = math.ceil(bs / lanes) * lanes
        bs = up if up <= cap else max(lanes, bs // lanes * lanes)
    return int(max(1, bs))
