"""Seed streams: every random number of run r comes from ``SeedSequence(seed).spawn(runs)[r]``.

The run's sequence is split into independent child streams (IMU noise, magnetometer noise,
truth draws, velocity-measurement noise, the IMU spec's per-run constants — scale factors and
the Gauss–Markov initial states — its bias random walks, the base motion's phases, and the axis
misalignments and k₂), so switching the magnetometer
on does not change the IMU noise of a run, and a run's numbers never depend on its batch.
Child i of a SeedSequence does not depend on how many children are spawned: streams appended
here leave the draws of the earlier ones unchanged.
"""

from __future__ import annotations

import numpy as np

#: The child streams of a run, in the order of their spawn index.
STREAMS = ("imu", "mag", "truth", "velocity", "sensor", "bias_walk", "motion",
           # the magnetometer's per-run constants (``model_errors: realistic``), one stream each
           "mag_declination", "mag_hard_iron", "mag_soft_iron",
           # the IMU's axis misalignments and k2, drawn per run
           "calibration")


def run_seed_sequence(seed: int, run: int) -> np.random.SeedSequence:
    """``SeedSequence(seed).spawn(runs)[run]``, built directly (identical object state)."""
    return np.random.SeedSequence(seed, spawn_key=(run,))


def run_streams(seed: int, run: int) -> dict[str, np.random.Generator]:
    """Independent generators of one run, child i of its SeedSequence for ``STREAMS[i]``."""
    children = run_seed_sequence(seed, run).spawn(len(STREAMS))
    return {name: np.random.Generator(np.random.PCG64(c)) for name, c in zip(STREAMS, children, strict=True)}
