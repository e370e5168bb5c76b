"""Compile every variant of the time loop that the shipped scenarios use, once per machine.

The loop is compiled per :class:`~insalign.filter.loop.Variant` (its flags are constants of the
compiled code) and cached on disk (:mod:`insalign.core.jit`). Without this step each variant
compiles on its first use — 8 to 20 s of waiting the first time a user turns on the EKF, the
magnetometer, a sway or a turntable profile. :func:`precompile` finds the distinct variants of the
scenario files shipped with the package (``align examples``), and compiles each once, spread over
worker processes; a variant already in the cache only loads. ``make run`` calls it
(``align precompile``) right after installing.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

from insalign.engine.batch import plan_variant, warm_up
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan


def _shipped_paths() -> list[Path]:
    from importlib import resources

    root = resources.files("insalign") / "configs"
    if not isinstance(root, Path) or not root.is_dir():
        return []
    return sorted(p for p in root.rglob("*.yaml") if p.name != "base.yaml")


def _variant_key(path: Path):
    """(variant, path) of one shipped scenario: which compiled loop it runs (None: it runs none —
    ``motion.kind: poses`` is a log for ``align imu``, which the filter commands refuse)."""
    scenario = load_scenario(path)
    if scenario.motion.kind == "poses":
        return None, path
    return plan_variant(make_plan(scenario)), path


def _compile(path: str) -> str:
    """Compile (or load) the loop of the scenario at ``path`` in this process."""
    warm_up(make_plan(load_scenario(path)), engine="compiled")
    return path


def shipped_variants() -> dict:
    """Variant → the first shipped scenario file that runs it."""
    out: dict = {}
    for path in _shipped_paths():
        variant, p = _variant_key(path)
        if variant is not None:
            out.setdefault(variant, p)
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
    paths = [str(p) for p in shipped_variants().values()]
    if not paths:
        return 0
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(paths)))
    done = 0
    if jobs == 1:
        for p in paths:
            _compile(p)
            done += 1
            if progress:
                progress(done, len(paths), Path(p).stem)
        return len(paths)
    # spawn: a fresh interpreter per worker (no forked numba or thread state)
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
        for fut in as_completed([pool.submit(_compile, p) for p in paths]):
            done += 1
            if progress:
                progress(done, len(paths), Path(fut.result()).stem)
    return len(paths)
