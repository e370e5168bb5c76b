"""The results schema: the one list of per-run arrays the engine records and the store writes.

Every array of a run lives in the file's ``runs/`` group with the run index first; the engine
fills a :class:`BatchResult` (the same arrays for a batch of runs), :mod:`insalign.io.store`
creates and writes the datasets from :data:`RUN_ARRAYS`, :mod:`insalign.engine.health` checks them.
``docs/results-schema.md`` describes the file as a whole.

Axes: ``run``; ``record`` (``time_s``, every ``record_every``-th step, record 0 = end of the
TRIAD window); ``state`` (:data:`insalign.core.states.LAYOUT`, SI units of each state);
``meas`` (the stacked aiding measurements of :class:`insalign.physics.measurements.Aiding`);
``calib`` (the EKF's accumulated accelerometer-bias and gyro-drift estimates, and with the scale-factor
states the scale factors; SI);
``euler`` (roll, pitch, yaw of ``C_ned_from_body``, 3-2-1).

Each axis is also an HDF5 dimension scale (:data:`AXES`: its netCDF dimension name, e.g. ``record``
→ ``time_s``), so netCDF readers (``xarray.open_dataset(path, group="runs", engine="h5netcdf")``)
see named dimensions with coordinates; :func:`dimensions` turns an array's axes into them.

Files of ``align process`` (root ``mode = "recorded"``, one run) also hold the ``recorded_only``
arrays (the estimates themselves); without a truth in the input they have no ``needs_truth`` array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.core.states import LAYOUT

#: The unit string of an array whose numbers are in each state's own SI unit (``state`` axis, the
#: unit of each state is its group's :attr:`insalign.core.states.StateGroup.si_unit`).
PER_STATE = "SI per state"
#: The unit of a covariance (``state`` × ``state``): the product of its row's and its column's units.
PER_STATE_PAIR = "SI"
#: The unit of the stacked aiding measurements (``meas`` axis): each component's own, the ``meas_unit``
#: coordinate (:data:`insalign.physics.measurements.MEASUREMENTS`).
PER_MEAS = "m/s; nT"
#: The unit of the EKF calibration (``calib`` axis): each component's :data:`CALIB_LABELS` unit.
PER_CALIB = "m/s^2; rad/s; 1"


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
    RunArray("truth", ("record", "state"), PER_STATE,
             "true error state [V_INS, Ψ, ∇_b, ε_b (, c)] (EKF: bias and drift left after the calibration; "
             "V_INS before the step's reset, so −V_INS is the assignment's EKF velocity error)", needs_truth=True),
    RunArray("error_prior", ("record", "state"), PER_STATE, "estimate minus truth before the update",
             needs_truth=True),
    RunArray("error_post", ("record", "state"), PER_STATE,
             "estimate minus truth after the update (EKF: ΔV̂⁺ − V_INS before the reset; ψ, ∇, ε after it)",
             needs_truth=True),
    RunArray("sigma_prior", ("record", "state"), PER_STATE, "√diag P before the update"),
    RunArray("sigma_post", ("record", "state"), PER_STATE, "√diag P after the update"),
    RunArray("innovation", ("record", "meas"), PER_MEAS, "ν = z − H x̂⁻ (NaN at record 0)"),
    RunArray("innovation_sigma", ("record", "meas"), PER_MEAS, "√diag S (NaN at record 0)"),
    RunArray("nees_prior", ("record",), "1", "eᵀ P⁻¹ e before the update (full P)", needs_truth=True),
    RunArray("nees_post", ("record",), "1", "eᵀ P⁻¹ e after the update (full P)", needs_truth=True),
    RunArray("nees_hidden_prior", ("record",), "1",
             "eᵀ P⁻¹ e over the states the velocity does not measure directly (ψ, ∇, ε and any later "
             "group; their marginal P), before the update", needs_truth=True),
    RunArray("nees_hidden_post", ("record",), "1", "the same after the update", needs_truth=True),
    RunArray("calibration", ("record", "calib"), PER_CALIB,
             "EKF: accumulated [Σ∇̂, Σε̂ (, Σŝ_a, Σŝ_g)] after the step's reset", ekf_only=True),
    RunArray("P0", ("state", "state"), PER_STATE_PAIR,
             "the run's P(0) (filter.p0: triad evaluates TRIAD's error map at the run's own TRIAD attitude)"),
    RunArray("P_post_final", ("state", "state"), PER_STATE_PAIR, "posterior covariance after the last step"),
    RunArray("estimate_prior", ("record", "state"), PER_STATE,
             "x̂ before the update: ΔV̂ and ψ̂ as the filter holds them (relative to the INS), the sensor states "
             "as the total estimate (EKF: the accumulated calibration plus x̂)", recorded_only=True),
    RunArray("estimate_post", ("record", "state"), PER_STATE,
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
#: Length of the EKF calibration axis: accelerometer bias and gyro drift (12 with the scale factors,
#: :attr:`insalign.core.states.StateLayout.n_calibration`).
N_CALIB = 6

#: ``stats/``: per record, the across-run mean ``<name>_mean`` of these run arrays and (True)
#: their std ``<name>_std`` (ddof 1); the NEES means are stored as ``anees_prior``/``anees_post``.
STATS_MOMENTS = {"error_prior": True, "error_post": True, "truth": True, "sigma_prior": False,
                 "sigma_post": False, "nees_prior": False, "nees_post": False, "nees_hidden_prior": False,
                 "nees_hidden_post": False}
#: The per-state moment datasets of ``stats/`` (K, n).
STATS_STATE_MOMENTS = tuple(f"{n}_{m}" for n, with_std in STATS_MOMENTS.items() if not n.startswith("nees")
                            for m in (("mean", "std") if with_std else ("mean",)))


@dataclass(frozen=True)
class Axis:
    """One axis of the file's arrays: its name in the ``axes`` attribute, its netCDF dimension (the
    dimension scale and coordinate of that name in each group), the coordinate's unit and meaning."""

    name: str
    dim: str
    unit: str
    description: str


AXES = {a.name: a for a in (
    Axis("run", "run", "1", "run index 0 … N−1 (the run's random streams, core/seeds.py)"),
    Axis("record", "time_s", "s", "navigation time of the record (time_s), 0 at the end of the TRIAD window"),
    Axis("state", "state", "", "error-state name (attrs state_names); coordinates state_unit (SI), "
                               "state_group, state_label"),
    Axis("meas", "meas", "", "aiding measurement component (velocity_N … magnetometer_D); coordinate meas_unit"),
    Axis("calib", "calib", "", "EKF calibration component (bias_x … drift_z, with scale factors also sfa_x … "
                               "sfg_z, with misalignments and k₂ also mis_g_xy … mis_a_zy, k2a_x … k2a_z); "
                               "coordinate calib_unit"),
    Axis("euler", "euler", "", "roll, pitch, yaw (3-2-1 Euler angles of C_ned_from_body)"),
    Axis("group", "group", "", "state group name (attrs state_groups)"),
    Axis("ned", "ned", "", "component in the local-level NED frame: N, E, D"),
    Axis("body", "body", "", "component in body axes: x, y, z"),
    # the IMU log of align imu (insalign.io.imu_export)
    Axis("sample", "time_s", "s", "end time of the IMU increment's interval, t = 0 at power-on"),
    Axis("quat", "quat", "", "quaternion component: q0 (scalar), q1, q2, q3"),
    Axis("channel", "channel", "", "IMU channel: gyro_x, gyro_y, gyro_z, accel_x, accel_y, accel_z"),
)}
#: Suffix of the second dimension of a square array (P: ``state`` × ``state_col``).
REPEATED_SUFFIX = "_col"
#: Components of the EKF calibration axis and their SI units.
CALIB_LABELS = (("bias_x", "m/s^2"), ("bias_y", "m/s^2"), ("bias_z", "m/s^2"),
                ("drift_x", "rad/s"), ("drift_y", "rad/s"), ("drift_z", "rad/s"),
                ("sfa_x", "1"), ("sfa_y", "1"), ("sfa_z", "1"), ("sfg_x", "1"), ("sfg_y", "1"), ("sfg_z", "1"))
EULER_LABELS = ("roll", "pitch", "yaw")
#: The coordinate values of the axes whose components do not depend on the file.
FIXED_LABELS = {"euler": EULER_LABELS, "ned": ("N", "E", "D"), "body": ("x", "y", "z"),
                "quat": ("q0", "q1", "q2", "q3"),
                "channel": ("gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")}


def dimensions(axes: tuple[str, ...]) -> tuple[str, ...]:
    """The netCDF dimension names of an array's axes (a repeated axis gets :data:`REPEATED_SUFFIX`:
    xarray cannot hold a dimension twice). An axis not in :data:`AXES` is its own dimension (its
    coordinate is then the index)."""
    out: list[str] = []
    for ax in axes:
        d = AXES[ax].dim if ax in AXES else ax
        out.append(d + REPEATED_SUFFIX if d in out else d)
    return tuple(out)


#: The ``site/`` datasets: name, axes, meaning (SI; scalars have no axes).
SITE_ARRAYS = (
    ("P0", ("state", "state"), "the nominal P(0) at the scenario's true attitude, SI (what `align covariance` uses); "
                               "each run's own is `runs/P0`"),
    ("gravity_mps2", (), "normal gravity γ (WGS-84 Somigliana with height)"),
    ("earth_rate_ned_rps", ("ned",), "Ω_NED = Ω_ie (cos λ, 0, −sin λ)"),
    ("C_body_from_ned", ("body", "ned"), "true attitude D_b^t"),
    ("latitude_rad", (), "known position: latitude"),
    ("longitude_rad", (), "known position: longitude"),
    ("height_m", (), "known position: height"),
    ("accel_bias_body_mps2", ("body",), "the scenario's fixed ∇_b"),
    ("gyro_drift_body_rps", ("body",), "the scenario's fixed ε_b"),
    ("mag_field_ned_nT", ("ned",), "magnetometer only: true field (attrs `mag_model`, `mag_epoch`)"),
    ("mag_sigma_nT", (), "magnetometer only: σ per axis"),
)
#: Axes of the ``site/`` datasets.
SITE_AXES = {name: axes for name, axes, _ in SITE_ARRAYS}
#: The unit of each ``site/`` dataset (``P0``: that of a covariance, :data:`PER_STATE_PAIR`).
SITE_UNITS = {"P0": PER_STATE_PAIR, "gravity_mps2": "m/s^2", "earth_rate_ned_rps": "rad/s", "C_body_from_ned": "1",
              "latitude_rad": "rad", "longitude_rad": "rad", "height_m": "m", "accel_bias_body_mps2": "m/s^2",
              "gyro_drift_body_rps": "rad/s", "mag_field_ned_nT": "nT", "mag_sigma_nT": "nT"}
#: The root attributes of a results file: names, type, meaning.
ROOT_ATTRS = (
    ("format, format_version", "str, int", '`"insalign-results"`, `1`'),
    ("mode", "str", '`"monte_carlo"` (`align run`), `"recorded"` (`align process`: one run from a recorded log, '
                    'estimate arrays added, no truth arrays unless the log has a truth: [process.md](process.md)) or '
                    '`"covariance"` (`align covariance`: no `runs/`, `runs_planned = 0`, `stats/n_runs = 0`, only '
                    '`stats/sigma_prior_mean`, `stats/sigma_post_mean` and `stats/P_post_final` (n,n))'),
    ("config_yaml", "str", "the validated scenario, every default filled in (re-loadable)"),
    ("insalign_version, created_utc", "str", "package version, ISO-8601 UTC creation time"),
    ("engine", "str", "the engine that computed the runs: `numba-<version>` (compiled, the default) or "
                      "`reference-numpy-<version>` (`INSALIGN_ENGINE=reference`); `--resume` refuses another engine"),
    ("name, filter_kind, magnetometer", "str, str, bool", 'scenario name, `"lkf"`/`"ekf"`, magnetometer aiding '
     '(readers: the `meas` coordinate names every aiding measurement)'),
    ("runs_planned, runs_done, seed", "int", "planned runs, runs stored, root seed"),
    ("state_names, state_groups", "bytes[n], bytes[n/3]", "the state order, and its groups (`velocity`, "
                                                         "`misalignment`, `accel_bias`, `gyro_drift`, `second_order`)"),
    ("jacobian, second_order", "str, bool", "`filter.jacobian` (`current`/`first_estimate`), `filter.second_order`"),
    ("units", "str", "reminder of the SI units of every dataset"),
    ("truth_mode, p0_mode", "str", "`fixed`/`drawn` bias and drift per run; `diagonal`/`triad` P(0)"),
)
#: The writer's own ``runs/`` datasets beside :data:`RUN_ARRAYS`: name, type, meaning.
RUN_FLAGS = (
    ("done", "bool", "run stored (a file may hold fewer finished runs than planned)"),
    ("failed_record", "int64", "the record where the run's numbers stopped being finite, −1 for a healthy run "
                               "(failed runs are left out of `stats/`)"),
)
#: The datasets ``align summary --write`` puts in ``stats/consistency``: name, axes, meaning.
CONSISTENCY_ARRAYS = (
    ("nees_states_post", ("record", "state"), "per-state posterior ANEES: the mean over runs of (e_i/σ_i)²"),
    ("anees_post", ("record",), "diagonal posterior ANEES over all states (the sum of nees_states_post)"),
    ("anees_post_groups", ("record", "group"), "diagonal posterior ANEES per state group"),
    ("inside_3sigma_fraction", ("state",), "fraction of the samples (runs × records from record 1) with |e| ≤ 3σ"),
    ("anees_post_full", ("record",),
     "all-state ANEES of the full-covariance NEES eᵀP⁻¹e (when the file has `runs/nees_post`)"),
)
CONSISTENCY_AXES = {name: axes for name, axes, _ in CONSISTENCY_ARRAYS}


def axis_lengths(n_records: int, n_meas: int, n_states: int = LAYOUT.n, n_calib: int = N_CALIB) -> dict[str, int]:
    return {"record": n_records, "state": n_states, "meas": n_meas, "calib": n_calib, "euler": 3}


def run_axes() -> dict[str, tuple[str, ...]]:
    """Axes of every ``runs/`` dataset: the run arrays and the writer's :data:`RUN_FLAGS`."""
    return {**{a.name: ("run",) + a.axes for a in RUN_ARRAYS}, **{name: ("run",) for name, _, _ in RUN_FLAGS}}


def stats_axes() -> dict[str, tuple[str, ...]]:
    """Axes of every dataset ``stats/`` can hold: the moments of :data:`STATS_MOMENTS` (a run
    array's axes without ``run``) and the covariance file's ``P_post_final``."""
    out = {}
    for name, with_std in STATS_MOMENTS.items():
        axes = BY_NAME[name].axes
        if name.startswith("nees"):
            out[f"a{name}"] = axes
        else:
            out.update({f"{name}_{m}": axes for m in (("mean", "std") if with_std else ("mean",))})
    out["sigma_prior_mean"] = out["sigma_post_mean"] = BY_NAME["sigma_post"].axes
    out["P_post_final"] = BY_NAME["P_post_final"].axes
    return out


def stats_description(name: str) -> str:
    """What the ``stats/`` dataset ``name`` holds (:func:`stats_axes`)."""
    if name == "P_post_final":
        return "`mode = \"covariance\"` only: the posterior covariance after the last step (SI)"
    if name.startswith("anees"):
        return f"mean over the finished runs of `runs/{name[1:]}` (ANEES)"
    base, moment = name.rsplit("_", 1)
    what = "mean" if moment == "mean" else "standard deviation (ddof 1; 0 for one run)"
    return f"across-run {what} of `runs/{base}` (covariance files: the Riccati σ itself)" if base.startswith(
        "sigma") else f"across-run {what} of `runs/{base}` over the finished, healthy runs"


def recorded(kind: str, mode: str = "monte_carlo", truth: bool = True) -> tuple[RunArray, ...]:
    """The arrays a filter of this kind ('lkf' | 'ekf') records in a file of this ``mode``
    ('monte_carlo' | 'recorded'), with or without a truth to compare with."""
    return tuple(a for a in RUN_ARRAYS if (kind == "ekf" or not a.ekf_only) and (truth or not a.needs_truth)
                 and (mode == "recorded" or not a.recorded_only))


def shape(a: RunArray, runs: int, n_records: int, n_meas: int, n_states: int = LAYOUT.n,
          n_calib: int = N_CALIB) -> tuple[int, ...]:
    lengths = axis_lengths(n_records, n_meas, n_states, n_calib)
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
                 n_states: int = LAYOUT.n, mode: str = "monte_carlo", truth: bool = True,
                 n_calib: int = N_CALIB) -> BatchResult:
        """NaN-filled arrays for every array the kind records (:func:`recorded`)."""
        B = len(runs)
        return cls(runs, {a.name: np.full(shape(a, B, n_records, n_meas, n_states, n_calib), np.nan)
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
