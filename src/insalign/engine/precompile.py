"""Compile every variant of the time loop that the shipped scenarios use, once per machine.

The loop is compiled per :class:`~insalign.filter.loop.Variant` (its flags are constants of the
compiled code) and cached on disk (:mod:`insalign.core.jit`). Without this step each variant
compiles on its first use — 8 to 20 s of waiting the first time a user turns on the EKF, the
magnetometer, a sway or a turntable profile. :func:`precompile` finds the distinct variants of the
scenario files shipped with the package (``align examples``) — as ``align run`` and ``align process``
run them, and, for a calibration sequence with priors, as ``align calibrate --filter`` (with and
without ``--k2``) does — and compiles each once, spread over worker processes; a variant already in
the cache only loads. ``make run`` calls it
(``align precompile``) right after installing.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

from insalign.core.errors import BadInputError
from insalign.engine.batch import plan_variant, warm_up
from insalign.engine.calibrate_log import check_priors, stage_plan
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan


def _shipped_paths() -> list[Path]:
    from importlib import resources

    root = resources.files("insalign") / "configs"
    if not isinstance(root, Path) or not root.is_dir():
        return []
    return sorted(p for p in root.rglob("*.yaml") if p.name != "base.yaml")


#: how a shipped scenario is run: ``align run`` (and ``process``), and, for a calibration
#: sequence with priors, the filter stage of ``align calibrate --filter`` without and with ``--k2``
MODES = ("run", "calibrate", "calibrate-k2")


def _plan(path: str | Path, mode: str):
    """The plan a command builds from the shipped scenario at ``path`` in ``mode`` (:data:`MODES`);
    None where the command runs no filter: a calibrate mode the scenario cannot run (not a turntable
    sequence, no priors), and ``motion.kind: poses`` (a log for ``align imu``, which the filter
    commands refuse)."""
    scenario = load_scenario(path)
    if scenario.motion.kind == "poses":
        return None
    if mode == "run":
        return make_plan(scenario)
    k2 = mode == "calibrate-k2"
    if scenario.motion.kind != "positions":
        return None
    try:
        check_priors(scenario, k2)
    except BadInputError:
        return None
    a = scenario.attitude
    return stage_plan(scenario, k2=k2, attitude_deg=(a.roll_deg, a.pitch_deg, a.yaw_deg),
                      duration_s=60 * make_plan(scenario).step_dt_s)


def _compile(item: tuple[str, str]) -> str:
    """Compile (or load) the loop of one (scenario path, mode) in this process."""
    path, mode = item
    warm_up(_plan(path, mode), engine="compiled")
    return path


def shipped_variants() -> dict:
    """Variant → the first (shipped scenario file, mode) that runs it (:data:`MODES`)."""
    out: dict = {}
    for path in _shipped_paths():
        for mode in MODES:
            plan = _plan(path, mode)
            if plan is not None:
                out.setdefault(plan_variant(plan), (str(path), mode))
    return out


def precompile(jobs: int | None = None, progress: Callable[[int, int, str], None] | None = None) -> int:
    """Compile the loop of every variant the shipped scenarios use (cached per machine).

    Parameters
    ----------
    jobs : int, optional
        Worker processes (default: the CPUs, at most the variants).
    progress : callable, optional
        ``progress(done, total, scenario_name)`` after each variant.

    Returns
    -------
    int
        The number of distinct variants (each compiled, or loaded when it was cached).
    """
    items = list(shipped_variants().values())
    if not items:
        return 0
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(items)))
    done = 0
    if jobs == 1:
        for item in items:
            _compile(item)
            done += 1
            if progress:
                progress(done, len(items), Path(item[0]).stem)
        return len(items)
    # spawn: a fresh interpreter per worker (no forked numba or thread state)
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
        for fut in as_completed([pool.submit(_compile, item) for item in items]):
            done += 1
            if progress:
                progress(done, len(items), Path(fut.result()).stem)
    return len(items)
