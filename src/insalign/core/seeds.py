"""Seed streams: every random number of run r comes from ``SeedSequence(seed).spawn(runs)[r]``.

The run's sequence is split into independent child streams (IMU noise, magnetometer noise,
truth draws, velocity-measurement noise, the IMU spec's per-run constants — scale factors and
the Gauss–Markov initial states — its bias random walks, the base motion's phases, the axis
misalignments and k₂, a swaying base's random centre and the hand-placed pose sequence), so switching the magnetometer
on does not change the IMU noise of a run, and a run's numbers never depend on its batch.
Child i of a SeedSequence does not depend on how many children are spawned: streams appended
here leave the draws of the earlier ones unchanged.

A stream not in :data:`STREAMS` (a new measurement's, named in its row of
:data:`insalign.physics.measurements.MEASUREMENTS`) is made on first use from its name
(:func:`named_stream`): its spawn key ``(run, NAMED, *name bytes)`` is longer than any spawned
child's ``(run, i)``, so it is independent of them and of every other name, and adding one
changes no existing draw.
"""

from __future__ import annotations

import numpy as np

#: The child streams of a run, in the order of their spawn index.
STREAMS = ("imu", "mag", "truth", "velocity", "sensor", "bias_walk", "motion",
           # the magnetometer's per-run constants (``model_errors: realistic``), one stream each
           "mag_declination", "mag_hard_iron", "mag_soft_iron",
           # the IMU's axis misalignments and k2, drawn per run
           "calibration",
           # a swaying base's random centre (``motion.sway.linear_damping_ratio`` > 0)
           "centre_motion",
           # motion.kind: poses — the hand-placed sequence, drawn once per seed from run 0's
           "poses")


def run_seed_sequence(seed: int, run: int) -> np.random.SeedSequence:
    """``SeedSequence(seed).spawn(runs)[run]``, built directly (identical object state)."""
    return np.random.SeedSequence(seed, spawn_key=(run,))


#: The spawn-key word that marks a named stream (beyond :data:`STREAMS`).
NAMED = 0xFFFFFFFF


def named_stream(seed: int, run: int, name: str) -> np.random.Generator:
    """Run ``run``'s generator of the stream called ``name`` that is not one of :data:`STREAMS`."""
    key = (run, NAMED, *name.encode())
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


class RunStreams(dict):
    """A run's generators by name: :data:`STREAMS` made up front, any other name on first use
    (:func:`named_stream`)."""

    def __init__(self, seed: int, run: int, streams: dict):
        super().__init__(streams)
        self.seed, self.run = seed, run

    def __missing__(self, name: str) -> np.random.Generator:
        g = self[name] = named_stream(self.seed, self.run, name)
        return g


def run_streams(seed: int, run: int) -> RunStreams:
    """Independent generators of one run, child i of its SeedSequence for ``STREAMS[i]`` (and a
    named stream for any other name asked for)."""
    children = run_seed_sequence(seed, run).spawn(len(STREAMS))
    return RunStreams(seed, run, {name: np.random.Generator(np.random.PCG64(c))
                                  for name, c in zip(STREAMS, children, strict=True)})
