"""Shared fixtures: scenarios built in code, small and fast."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from insalign.scenario.config import scenario_from_dict

#: The repository root (configs/, docs/).
ROOT = Path(__file__).resolve().parents[1]


def make_scenario(**sections):
    """A scenario from the defaults with nested overrides, e.g. imu={"accel_noise_mg": 0}."""
    data: dict = {"monte_carlo": {"runs": 2, "n_jobs": 1}, "duration_s": 10.0,
                  "output": {"path": "unused.h5"}}
    for key, value in sections.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        else:
            data[key] = value
    return scenario_from_dict(data)


PERFECT_IMU = {"gyro_noise_dph": 0.0, "accel_noise_mg": 0.0, "gyro_drift_dph": 0.0, "accel_bias_mg": 0.0}


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


#: The longest test files, longest first (measured, `pytest --durations=0`): pytest-xdist's
#: ``--dist loadfile`` hands whole files to the workers in collection order, so the long ones start
#: first and the short ones fill in behind them, instead of one long file running alone at the end.
LONGEST_FIRST = ("test_readme.py", "test_bad_inputs.py", "test_report.py", "test_reliability.py",
                 "test_real_imu_filters.py", "test_characterise.py", "test_process_rocking.py",
                 "test_process.py", "test_kernels.py", "test_interrupts.py", "test_precompile.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: the rest in file order
