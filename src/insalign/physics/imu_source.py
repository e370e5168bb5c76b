"""What the engine reads of an IMU source: the :class:`ImuSource` protocol.

Two sources satisfy it: the simulator of a Monte Carlo batch
(:class:`insalign.physics.imu.ImuSimulator`, B runs) and a recorded log
(:class:`insalign.io.log_source.RecordedImu`, one run, ``align process``). The engine
(:func:`insalign.engine.setup.make_setup`, :meth:`insalign.engine.recorder.Recorder.initial` and
the driver of :mod:`insalign.engine.batch`) uses exactly these members and no others.

Conventions: B is the number of runs (:attr:`ImuSource.n_runs`), n a number of IMU samples;
SI units; body axes; every 6-vector is ``[gyro x, y, z | accel x, y, z]`` (rad/s | m/s², or
rad | m/s for increments, 1 for scale factors). The time loop (:mod:`insalign.filter.loop`, both
backends) forms each increment as ``(raw·σ + mean + var + motion)·T`` from
:meth:`ImuSource.draw`, :attr:`ImuSource.sigma`, :attr:`ImuSource.mean_rate`,
:meth:`ImuSource.variation` and :meth:`ImuSource.motion_delta`; :meth:`ImuSource.increments` is
the same sum in one call (the TRIAD window). Every call of ``draw``/``variation``/
``motion_delta``/``increments`` advances the source by n samples; the engine calls ``draw``,
``variation`` and ``motion_delta`` once each per chunk, with the same n, or ``increments`` alone.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ImuSource(Protocol):
    """An IMU source of :func:`insalign.engine.batch.run_batch` (see the module docstring)."""

    T: float
    """IMU sample period, s."""

    sigma: np.ndarray
    """(6,) white-noise σ per sample ``[gyro | accel]``, rad/s and m/s² (0: no simulated noise)."""

    n_runs: int
    """B, the number of runs (the leading axis of every per-run array)."""

    has_truth: bool
    """The source knows its true sensor errors and attitude: the engine records errors, truth
    and NEES (a simulator always; a recording only with a truth in the file)."""

    q_true_ned_from_body: np.ndarray | None
    """(4,) the true attitude quaternion ``q_ned_from_body`` of a recording with a truth (on a
    moving base the mean attitude: :meth:`true_motion` then gives each record's); None: the
    plan's true attitude (a simulator, :meth:`insalign.scenario.plan.Plan.true_attitude_q`), or
    no truth."""

    bias: np.ndarray | None
    """(B, 3) the true effective constant accelerometer bias ∇_b at rest, m/s², body axes
    (turn-on bias + scale factor ⊙ true specific force): what the bias states estimate; None: no truth."""

    drift: np.ndarray | None
    """(B, 3) the true effective constant gyro drift ε_b at rest, rad/s, body axes (turn-on
    drift + scale factor ⊙ true rate); None: no truth."""

    bias_turn_on: np.ndarray | None
    """(B, 3) the true turn-on accelerometer bias, m/s², body axes: the truth of the bias states
    when the filter also estimates scale factors; None: no truth."""

    drift_turn_on: np.ndarray | None
    """(B, 3) the true turn-on gyro drift, rad/s, body axes (as :attr:`bias_turn_on`); None: no truth."""

    scale_factor: np.ndarray | None
    """(B, 6) the true scale-factor errors ``[s_g | s_a]``, 1; None: none (zero)."""

    time_varying_errors: bool
    """The sensor errors vary in time (bias instability, rate random walk, or a recorded error
    history): the engine records them per step (:meth:`step_sensor_errors`,
    :meth:`current_sensor_errors`) instead of the constants :attr:`bias`, :attr:`drift`."""

    @property
    def mean_rate(self) -> np.ndarray:
        """(B, 6) the noise-free sensed ``[ω_b + ε_b | f_b + ∇_b]`` at the first attitude, rad/s and
        m/s², body axes: the kernel's ``mean`` (zeros for a recording: its rates are the ``var``)."""
        ...

    def draw(self, n: int) -> np.ndarray:
        """(B, n, 6) the standard normals of the next n samples ``[gyro | accel]`` (scaled by
        :attr:`sigma` in the kernel; zeros when there is no simulated noise); may be a view."""
        ...

    def variation(self, n: int) -> np.ndarray | None:
        """(B, n, 6) the time-varying sensed part of the next n samples ``[gyro | accel]``, rad/s
        and m/s² (a simulator's bias walk; a recording's recorded rates ``[α/T | Δβ/T]``); None:
        nothing varies."""
        ...

    def motion_delta(self, n: int) -> np.ndarray | None:
        """(n, 6) or (B, n, 6) what the IMU senses of a simulated motion over the next n samples
        beyond the first attitude ``[gyro | accel]``, rad/s and m/s²; None: static."""
        ...

    def true_motion(self, t_s) -> tuple[np.ndarray, np.ndarray] | None:
        """True ``q_ned_from_body`` (B, r, 4) and velocity (B, r, 3, m/s NED) at navigation times t
        (r,) s on a moving base — the simulator's motion, or a moving-base export's stored
        history — or None (the truth is then :attr:`q_true_ned_from_body` or the plan's)."""
        ...

    def increments(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next n increments: angular α (B, n, 3) rad and velocity Δβ (B, n, 3) m/s, body axes
        (``[dθ | dv]``)."""
        ...

    def step_sensor_errors(self, variation: np.ndarray | None, rows) -> np.ndarray | None:
        """(B, r, 6) the true total sensor errors ``[ε | ∇]`` (rad/s, m/s²) at the sample ``rows`` (r,)
        of the chunk of the last :meth:`variation` call, whose time-varying part is ``variation``
        (its return value); None when the errors are constant (or unknown)."""
        ...

    def step_instability(self, rows) -> np.ndarray | None:
        """(B, r, 6) the bias-instability (Gauss–Markov) part ``[ε_GM | ∇_GM]`` of
        :meth:`step_sensor_errors` at the same rows; None when unknown (a recording: the engine then
        counts the whole error as turn-on bias)."""
        ...

    def current_instability(self) -> np.ndarray:
        """(B, 6) the Gauss–Markov part of :meth:`current_sensor_errors` (zeros when unknown)."""
        ...

    def current_sensor_errors(self) -> np.ndarray:
        """(B, 6) the true total sensor errors ``[ε | ∇]`` (rad/s, m/s²) at the last sample drawn
        (before any: the initial state). The engine asks only when :attr:`has_truth` and
        :attr:`time_varying_errors`."""
        ...
