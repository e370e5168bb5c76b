"""A recorded log as an IMU source of the engine (:class:`RecordedImu`).

The engine's IMU kernel computes each increment as ``(raw·σ + mean + var)·T``; a recording is
exactly ``σ = 0``, ``mean = 0``, ``var`` = the recorded rates ``α/T, Δβ/T``.
"""

from __future__ import annotations

import numpy as np

from insalign.io.logs import ImuLog
from insalign.physics.imu_source import ImuSource


class RecordedImu(ImuSource):
    """A recorded log as an :class:`~insalign.physics.imu_source.ImuSource` for
    :func:`insalign.engine.batch.run_batch` (one run, B = 1).

    :meth:`draw` gives zeros and ``sigma`` is 0 (no simulated noise), ``mean_rate`` is 0, and
    :meth:`variation` hands out the recorded rates ``[α/T | Δβ/T]`` of the next samples, so the
    compiled kernel's ``(raw·σ + mean + var)·T`` is the recorded increment (to rounding);
    :meth:`increments` gives the recorded increments themselves (TRIAD, the reference engine).
    With a truth, ``bias``/``drift`` and :meth:`step_sensor_errors` are the recorded ones.

    The turn-on values and scale factors of a recording are not known apart: with a truth,
    ``bias_turn_on``/``drift_turn_on`` are the truth's effective constants and ``scale_factor``
    is None (zero) — the same sensed values at rest, so the truth of scale-factor states is 0;
    without a truth all of them are None.

    A moving-base export (``truth/q_ned_from_body_history``, ``align imu`` of ``motion.sway`` /
    ``motion.disturbance``) has the true attitude and IMU velocity at the end of every sample:
    :meth:`true_motion` hands them to the engine exactly as the simulator's, so the errors are
    taken against the attitude of each record's time, not the mean.

    Parameters
    ----------
    log : ImuLog
        The recording (SI, body axes).
    T : float
        IMU sample period, s.
    samples_before_navigation : int
        Samples of the coarse window before navigation time 0 (``plan.n_coarse``): navigation
        time t is the end of the log's sample ``samples_before_navigation − 1 + t/T``.
    """

    def __init__(self, log: ImuLog, T: float, samples_before_navigation: int = 0):
        self.T = float(T)
        self.samples_before_navigation = int(samples_before_navigation)
        self.n_runs = 1
        self.sigma = np.zeros(6)
        self.scale_factor = None
        self._dtheta, self._dv = log.dtheta_rad[None], log.dv_mps[None]
        self._rate = np.concatenate([log.dtheta_rad, log.dv_mps], axis=1)[None] / self.T
        self._pos = 0
        self._chunk0 = 0
        #: the rates of the last chunk taken, (1, n, 6) (as ImuSimulator.last_variation)
        self.last_variation = None
        t = log.truth
        self.has_truth = t is not None
        self.q_true_ned_from_body = None if t is None else t.q_ned_from_body
        self.bias = None if t is None else t.accel_bias_mps2[None]
        self.drift = None if t is None else t.gyro_bias_rps[None]
        self.bias_turn_on = None if t is None else self.bias.copy()
        self.drift_turn_on = None if t is None else self.drift.copy()
        self._history = None if t is None else t.history
        #: (n, 4) true q_ned_from_body and (n, 3) IMU velocity (m/s NED) per sample; None: still base
        self._q_history = None if t is None else t.q_history
        self._v_history = None if t is None else t.velocity_history_mps
        #: the truth has a per-sample history of the sensor errors: record them per step
        self.time_varying_errors = self._history is not None

    @property
    def mean_rate(self) -> np.ndarray:
        return np.zeros((1, 6))

    def draw(self, n: int) -> np.ndarray:
        return np.zeros((1, n, 6))

    def true_motion(self, t_s) -> tuple[np.ndarray, np.ndarray] | None:
        """True ``q_ned_from_body`` (1, r, 4) and IMU velocity (1, r, 3, m/s NED) at navigation
        times t (r,) s, the stored history of a moving-base export at the end of the samples
        ``samples_before_navigation − 1 + t/T``; None without one (a still base: the truth is
        :attr:`q_true_ned_from_body`)."""
        if self._q_history is None:
            return None
        k = np.asarray(t_s, float) / self.T
        idx = np.rint(k).astype(np.int64) + self.samples_before_navigation - 1
        if np.any(np.abs(k - np.rint(k)) > 1e-6) or np.any(idx < 0) or np.any(idx >= len(self._q_history)):
            raise IndexError(f"the truth history holds the ends of samples 0 … {len(self._q_history) - 1}; asked "
                             f"for navigation times {np.min(t_s):g} … {np.max(t_s):g} s with "
                             f"{self.samples_before_navigation} samples before navigation")
        return self._q_history[None, idx], self._v_history[None, idx]

    def motion_delta(self, n: int) -> None:
        """No simulated motion: whatever the vehicle did is in the recording."""
        return None

    def _take(self, n: int) -> slice:
        if self._pos + n > self._rate.shape[1]:
            raise IndexError(f"the log has {self._rate.shape[1]} samples; asked for {self._pos + n}")
        sl = slice(self._pos, self._pos + n)
        self._chunk0 = self._pos
        self._pos += n
        self.last_variation = self._rate[:, sl]
        return sl

    def variation(self, n: int) -> np.ndarray:
        """The recorded rates of the next ``n`` samples (1, n, 6), rad/s and m/s²."""
        return self._rate[:, self._take(n)]

    def increments(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        sl = self._take(n)
        return self._dtheta[:, sl], self._dv[:, sl]

    def sensor_errors(self, variation=None) -> np.ndarray:
        return np.concatenate([self.drift, self.bias], axis=1)

    def step_sensor_errors(self, variation, rows) -> np.ndarray | None:
        """The recorded sensor errors (1, r, 6) at ``rows`` of the last chunk, None if constant."""
        if self._history is None or variation is None:
            return None
        idx = self._chunk0 + np.asarray(rows) % variation.shape[1]
        return self._history[None, np.atleast_1d(idx)]

    def step_instability(self, rows) -> np.ndarray | None:
        """A recording does not split its errors into turn-on bias and instability."""
        return None

    def current_instability(self) -> np.ndarray:
        return np.zeros((1, 6))

    def current_sensor_errors(self) -> np.ndarray:
        if self._history is None:
            return self.sensor_errors()
        return self._history[None, max(self._pos - 1, 0)]
