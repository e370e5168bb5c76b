"""The results schema: the one list of per-run arrays the engine records and the store writes.

Every array of a run lives in the file's ``runs/`` group with the run index first; the engine
fills a :class:`BatchResult` (the same arrays for a batch of runs), :mod:`insalign.io.store`
creates and writes the datasets from :data:`RUN_ARRAYS`, :mod:`insalign.engine.health` checks them.
``docs/results-schema.md`` describes the file as a whole.

Axes: ``run``; ``record`` (``time_s``, every ``record_every``-th step, record 0 = end of the
TRIAD window); ``state`` (:data:`insalign.core.states.LAYOUT`, SI units of each state);
``meas`` (the stacked aiding measurements of :class:`insalign.physics.measurements.Aiding`);
``calib`` (the EKF's accumulated accelerometer-bias and gyro-drift estimates, SI);
``euler`` (roll, pitch, yaw of ``C_ned_from_body``, 3-2-1).

Files of ``align process`` (root ``mode = "recorded"``, one run) also hold the ``recorded_only``
arrays (the estimates themselves); without a truth in the input they have no ``needs_truth`` array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.core.states import LAYOUT


@dataclass(frozen=True)
class RunArray:
    """One recorded array: its name, its axes after ``run``, unit and meaning."""

    name: str
    axes: tuple[str, ...]
    unit: str
    description: str
    ekf_only: bool = False
    #: computed from the true state: absent from a recording without truth
    needs_truth: bool = False
    #: only in ``mode = "recorded"`` files (a Monte Carlo file gets the estimate as error + truth)
    recorded_only: bool = False

    @property
    def per_state(self) -> bool:
        """Recorded per record with the state on the last axis (checked for finiteness)."""
        return self.axes == ("record", "state")


RUN_ARRAYS = (
    RunArray("truth", ("record", "state"), "SI per state",
             "true error state [V_INS, Ψ, ∇_b, ε_b (, c)] (EKF: bias and drift left after the calibration; "
             "V_INS before the step's reset, so −V_INS is the assignment's EKF velocity error)", needs_truth=True),
    RunArray("error_prior", ("record", "state"), "SI per state", "estimate minus truth before the update",
             needs_truth=True),
    RunArray("error_post", ("record", "state"), "SI per state",
             "estimate minus truth after the update (EKF: ΔV̂⁺ − V_INS before the reset; ψ, ∇, ε after it)",
             needs_truth=True),
    RunArray("sigma_prior", ("record", "state"), "SI per state", "√diag P before the update"),
    RunArray("sigma_post", ("record", "state"), "SI per state", "√diag P after the update"),
    RunArray("innovation", ("record", "meas"), "m/s; nT", "ν = z − H x̂⁻ (NaN at record 0)"),
    RunArray("innovation_sigma", ("record", "meas"), "m/s; nT", "√diag S (NaN at record 0)"),
    RunArray("nees_prior", ("record",), "1", "eᵀ P⁻¹ e before the update (full P)", needs_truth=True),
    RunArray("nees_post", ("record",), "1", "eᵀ P⁻¹ e after the update (full P)", needs_truth=True),
    RunArray("nees_hidden_prior", ("record",), "1",
             "eᵀ P⁻¹ e over the states the velocity does not measure directly (ψ, ∇, ε and any later "
             "group; their marginal P), before the update", needs_truth=True),
    RunArray("nees_hidden_post", ("record",), "1", "the same after the update", needs_truth=True),
    RunArray("calibration", ("record", "calib"), "m/s^2; rad/s",
             "EKF: accumulated [Σ∇̂, Σε̂] after the step's reset", ekf_only=True),
    RunArray("P0", ("state", "state"), "SI",
             "the run's P(0) (filter.p0: triad evaluates TRIAD's error map at the run's own TRIAD attitude)"),
    RunArray("P_post_final", ("state", "state"), "SI", "posterior covariance after the last step"),
    RunArray("estimate_prior", ("record", "state"), "SI per state",
             "x̂ before the update: ΔV̂ and ψ̂ as the filter holds them (relative to the INS), the sensor states "
             "as the total estimate (EKF: the accumulated calibration plus x̂)", recorded_only=True),
    RunArray("estimate_post", ("record", "state"), "SI per state",
             "the same after the update (EKF: before the reset, so its sensor states are the calibration after it)",
             recorded_only=True),
    RunArray("attitude_post", ("record", "euler"), "rad",
             "roll, pitch, yaw (3-2-1) of the INS attitude corrected with ψ̂⁺: the attitude estimate",
             recorded_only=True),
    RunArray("attitude_sigma_post", ("record", "euler"), "rad",
             "σ of roll, pitch, yaw: J P_ψψ Jᵀ with J the Euler angles' Jacobian in ψ", recorded_only=True),
)
BY_NAME = {a.name: a for a in RUN_ARRAYS}
#: Arrays with a state axis per record (what the health check reads for non-finite values).
STATE_ARRAYS = tuple(a.name for a in RUN_ARRAYS if a.per_state)
#: Length of the EKF calibration axis: accelerometer bias and gyro drift.
N_CALIB = 6

#: ``stats/``: per record, the across-run mean ``<name>_mean`` of these run arrays and (True)
#: their std ``<name>_std`` (ddof 1); the NEES means are stored as ``anees_prior``/``anees_post``.
STATS_MOMENTS = {"error_prior": True, "error_post": True, "truth": True, "sigma_prior": False,
                 "sigma_post": False, "nees_prior": False, "nees_post": False, "nees_hidden_prior": False,
                 "nees_hidden_post": False}
#: The per-state moment datasets of ``stats/`` (K, n).
STATS_STATE_MOMENTS = tuple(f"{n}_{m}" for n, with_std in STATS_MOMENTS.items() if not n.startswith("nees")
                            for m in (("mean", "std") if with_std else ("mean",)))


def axis_lengths(n_records: int, n_meas: int, n_states: int = LAYOUT.n) -> dict[str, int]:
    return {"record": n_records, "state": n_states, "meas": n_meas, "calib": N_CALIB, "euler": 3}


def recorded(kind: str, mode: str = "monte_carlo", truth: bool = True) -> tuple[RunArray, ...]:
    """The arrays a filter of this kind ('lkf' | 'ekf') records in a file of this ``mode``
    ('monte_carlo' | 'recorded'), with or without a truth to compare with."""
    return tuple(a for a in RUN_ARRAYS if (kind == "ekf" or not a.ekf_only) and (truth or not a.needs_truth)
                 and (mode == "recorded" or not a.recorded_only))


def shape(a: RunArray, runs: int, n_records: int, n_meas: int, n_states: int = LAYOUT.n) -> tuple[int, ...]:
    lengths = axis_lengths(n_records, n_meas, n_states)
    return (runs,) + tuple(lengths[ax] for ax in a.axes)


class BatchResult:
    """The recorded arrays of a batch of runs (``runs`` global indices), shaped ``(B, …)``.

    Arrays are attributes by their schema name (``res.error_post``); an array the filter kind
    does not record is None.
    """

    def __init__(self, runs: np.ndarray, arrays: dict[str, np.ndarray]):
        self.runs = np.asarray(runs)
        unknown = set(arrays) - set(BY_NAME)
        if unknown:
            raise KeyError(f"not in the results schema: {sorted(unknown)}")
        self.arrays = dict(arrays)

    @classmethod
    def allocate(cls, runs: np.ndarray, kind: str, n_records: int, n_meas: int,
                 n_states: int = LAYOUT.n, mode: str = "monte_carlo", truth: bool = True) -> BatchResult:
        """NaN-filled arrays for every array the kind records (:func:`recorded`)."""
        B = len(runs)
        return cls(runs, {a.name: np.full(shape(a, B, n_records, n_meas, n_states), np.nan)
                          for a in recorded(kind, mode, truth)})

    def __getattr__(self, name: str):
        if name in BY_NAME:
            return self.__dict__["arrays"].get(name)
        raise AttributeError(name)

    def rows(self, idx) -> BatchResult:
        """The runs at positions ``idx`` of this batch."""
        return BatchResult(self.runs[idx], {k: v[idx] for k, v in self.arrays.items()})

    def equal(self, other: BatchResult) -> bool:
        """Bit-identical arrays (NaN equal to NaN) and the same runs."""
        return (np.array_equal(self.runs, other.runs) and self.arrays.keys() == other.arrays.keys()
                and all(np.array_equal(v, other.arrays[k], equal_nan=True) for k, v in self.arrays.items()))
