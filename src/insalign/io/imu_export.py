"""``align imu``: one run's raw IMU increments as a self-describing HDF5 file (and CSV), and the
Allan-deviation figure of the exported data against the spec's theory.

File layout (``format = "insalign-imu"``, ``docs/imu-model.md``), every array SI, body axes::

    /                    attrs: format, format_version, insalign_version, scenario (YAML), seed, run,
                                rate_hz, dt_s, n_samples, duration_s, time_convention, frames
    /imu/time_s          (T,)   end time of each increment interval, (j + 1) T
    /imu/dtheta_rad      (T, 3) angular increments α_j
    /imu/dv_mps          (T, 3) velocity increments Δβ_j
    /site                attrs: latitude_deg, longitude_deg, height_m, gravity_mps2;
                         datasets gravity_ned_mps2 (3,), earth_rate_ned_rps (3,)
    /truth               attrs: roll_deg, pitch_deg, yaw_deg, varies (bool), moving (bool);
                         C_ned_from_body (3, 3), q_ned_from_body (4,): the true attitude of a
                         still base, the mean attitude a moving one sways about;
                         true_rate_body_rps (3,), true_specific_force_body_mps2 (3,) at that attitude,
                         gyro_turn_on_bias_rps (3,), accel_turn_on_bias_mps2 (3,),
                         gyro_scale_factor (3,), accel_scale_factor (3,),
                         gyro_bias_rps (3,), accel_bias_mps2 (3,)   effective constant errors at rest
                         [when varies] gyro_bias_history_rps (T, 3), accel_bias_history_mps2 (T, 3):
                         the total effective bias of each sample (constant + Gauss–Markov + random walk)
                         [when moving: motion.sway / motion.disturbance] q_ned_from_body_history (T, 4):
                         the true attitude quaternion [w, x, y, z] (v_ned = C(q) v_body, w ≥ 0) at
                         imu/time_s[j], the end of sample j; velocity_ned_history_mps (T, 3): the
                         true velocity of the IMU over the ground there, m/s, NED (lever arm included)
    /spec                the SI error model (imu_spec.SensorSpec), arrays (6,) [gyro xyz | accel xyz]

The noise-free model of each sample is ``α_j = (ω + ε_j) T``, ``Δβ_j = (f + ∇_j) T`` with the
history's ε_j, ∇_j; the white noise is the rest.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from insalign import __version__
from insalign.core import units
from insalign.core.files import atomic_write
from insalign.core.seeds import run_streams
from insalign.physics.allan import (  # noqa: F401  (names of this module's API)
    ALLAN_MIN_SAMPLES,
    adev_interval,
    octave_taus,
    overlapping_adev,
)
from insalign.physics.imu import make_simulator, true_angular_rate_body, true_specific_force_body
from insalign.physics.imu_spec import SensorSpec, gm_allan_variance
from insalign.scenario.plan import Plan

FORMAT = "insalign-imu"
FORMAT_VERSION = 1
#: samples simulated per block (bounds the memory of a long export)
BLOCK = 1 << 16
#: longest export, s: 24 h at 100 Hz is 8.6 M samples, ≈ 0.4 GB of increments and truth (a moving base's
#: attitude and velocity history ≈ 0.5 GB more)
MAX_DURATION_S = 86400.0


@dataclass
class ImuRecording:
    """One run's increments and its truth (SI, body axes)."""

    plan: Plan
    run: int
    time_s: np.ndarray            #: (T,)
    dtheta_rad: np.ndarray        #: (T, 3)
    dv_mps: np.ndarray            #: (T, 3)
    gyro_bias_rps: np.ndarray     #: (3,) effective constant gyro error at rest
    accel_bias_mps2: np.ndarray   #: (3,)
    scale_factor: np.ndarray      #: (6,) [gyro | accel]
    bias_history: np.ndarray | None   #: (T, 6) [ε | ∇] total effective bias per sample, or None
    #: (T, 4) true ``q_ned_from_body`` at the end of each sample on a moving base, or None (still)
    q_history: np.ndarray | None = None
    #: (T, 3) true IMU velocity over the ground at the end of each sample, m/s NED, or None (still)
    velocity_history_mps: np.ndarray | None = None
    #: (9,) the misalignments ``[M_g xy … zy | M_a yx, zx, zy]`` (1) and (3,) k₂ (1/(m/s²)); None: none
    misalignment: np.ndarray | None = None
    k2: np.ndarray | None = None
    #: (6,) ``[ε | ∇]`` the misalignments' and k₂'s part of the effective bias at rest (0 without them)
    calibration_bias: np.ndarray | None = None

    @property
    def rate(self) -> np.ndarray:
        """Sensed rate and specific force (T, 6) ``[α/T | Δβ/T]`` (rad/s, m/s²)."""
        T = self.plan.imu_dt_s
        return np.concatenate([self.dtheta_rad, self.dv_mps], axis=1) / T


def simulate_recording(plan: Plan, duration_s: float, run: int = 0) -> ImuRecording:
    """Simulate run ``run`` of the scenario's seed for ``duration_s`` from t = 0 (no TRIAD window
    or filter: the raw sensor output), block by block.

    On a moving base (``motion.sway`` / ``motion.disturbance``) the truth history is the
    simulator's own :meth:`~insalign.physics.imu.ImuSimulator.true_motion` at the end of every
    sample: ``imu/time_s[j]`` is navigation time ``time_s[j] − window`` (the simulator's clock
    starts the coarse window, ``plan.imu_site.samples_before_navigation`` samples, at power-on)."""
    n = int(round(duration_s / plan.imu_dt_s))
    streams = [run_streams(plan.scenario.monte_carlo.seed, int(run))]
    imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, streams, total_samples=n)
    dth, dv = np.empty((n, 3)), np.empty((n, 3))
    hist = np.empty((n, 6)) if imu.time_varying_errors else None
    time_s = np.arange(1, n + 1) * plan.imu_dt_s
    nav0_s = plan.imu_site.samples_before_navigation * plan.imu_dt_s     # power-on → navigation time 0
    q_hist = v_hist = None
    for j0 in range(0, n, BLOCK):
        m = min(BLOCK, n - j0)
        a, f = imu.increments(m)
        dth[j0:j0 + m], dv[j0:j0 + m] = a[0], f[0]
        if hist is not None:
            hist[j0:j0 + m] = imu.sensor_errors(imu.last_variation)[0]
        moving = imu.true_motion(time_s[j0:j0 + m] - nav0_s)
        if moving is not None:
            if q_hist is None:
                q_hist, v_hist = np.empty((n, 4)), np.empty((n, 3))
            q_hist[j0:j0 + m], v_hist[j0:j0 + m] = moving[0][0], moving[1][0]
    _quantise(plan.scenario.imu, plan.imu_dt_s, dth, dv)
    const = imu.sensor_errors()[0]
    scale = np.zeros(6) if imu.scale_factor is None else np.asarray(imu.scale_factor, float)[0]
    extra = {}
    if imu.gain is not None:                  # misalignments, k₂: their constants at rest are no turn-on bias
        extra = {"misalignment": imu.misalignment[0] if imu.misalignment is not None else np.zeros(9),
                 "k2": imu.k2[0] if imu.k2 is not None else np.zeros(3),
                 "calibration_bias": np.concatenate([imu.drift_misalignment[0],
                                                     imu.bias_misalignment[0] + imu.bias_k2[0]])}
    return ImuRecording(plan=plan, run=int(run), time_s=time_s,
                        dtheta_rad=dth, dv_mps=dv, gyro_bias_rps=const[0:3], accel_bias_mps2=const[3:6],
                        scale_factor=scale, bias_history=hist, q_history=q_hist, velocity_history_mps=v_hist,
                        **extra)


def _quantise(imu, T: float, dth: np.ndarray, dv: np.ndarray) -> None:
    """Raw counts (``imu.gyro_lsb_dps``, ``imu.accel_lsb_mg``): each sample's mean rate rounded to a
    whole number of counts, in place (the increments stay SI: counts × LSB × T)."""
    for inc, lsb in ((dth, imu.gyro_lsb_dps and imu.gyro_lsb_dps * units.DEG),
                     (dv, imu.accel_lsb_mg and imu.accel_lsb_mg * units.MILLI_G)):
        if lsb:
            inc[...] = np.round(inc / (lsb * T)) * (lsb * T)


def write_recording(path: str | Path, rec: ImuRecording, csv: bool = False) -> list[Path]:
    """Write the HDF5 file of the module docstring (and, with ``csv``, ``<path>.csv`` with the
    columns ``time_s, dtheta_x_rad … dv_z_mps``). Returns the files written."""
    import h5py

    p, s = rec.plan, rec.plan.scenario
    path = Path(path)
    with atomic_write(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update({
            "format": FORMAT, "format_version": FORMAT_VERSION, "insalign_version": __version__,
            "scenario": s.to_yaml(), "scenario_name": s.name, "seed": np.uint64(s.monte_carlo.seed),
            "run": rec.run, "rate_hz": 1.0 / p.imu_dt_s, "dt_s": p.imu_dt_s, "n_samples": len(rec.time_s),
            "duration_s": len(rec.time_s) * p.imu_dt_s,
            "time_convention": "time_s[j] = (j + 1) dt_s, the end of increment j's interval; t = 0 at power-on",
            "frames": "increments in body axes; site vectors in the true local-level NED frame; "
                      "C_ned_from_body is the true attitude (v_ned = C v_body)",
        })
        g = f.create_group("imu")
        for name, data, unit in (("time_s", rec.time_s, "s"), ("dtheta_rad", rec.dtheta_rad, "rad"),
                                 ("dv_mps", rec.dv_mps, "m/s")):
            d = g.create_dataset(name, data=data, chunks=True)
            d.attrs["unit"] = unit
        g["dtheta_rad"].attrs["axes"] = g["dv_mps"].attrs["axes"] = "sample, body axis x/y/z"
        site = f.create_group("site")
        site.attrs.update({"latitude_deg": s.site.latitude_deg, "longitude_deg": s.site.longitude_deg,
                           "height_m": s.site.height_m, "gravity_mps2": p.gravity_mps2})
        site["gravity_ned_mps2"] = p.gravity_ned
        site["earth_rate_ned_rps"] = p.earth_rate_ned_rps
        t = f.create_group("truth")
        t.attrs.update({"roll_deg": s.attitude.roll_deg, "pitch_deg": s.attitude.pitch_deg,
                        "yaw_deg": s.attitude.yaw_deg, "varies": rec.bias_history is not None,
                        "moving": rec.q_history is not None})
        sp = p.sensor_spec
        t["C_ned_from_body"] = p.C_body_from_ned.T
        t["q_ned_from_body"] = p.q_ned_from_body
        w_true, f_true = true_angular_rate_body(p.imu_site), true_specific_force_body(p.imu_site)
        t["true_rate_body_rps"] = w_true
        t["true_specific_force_body_mps2"] = f_true
        t["gyro_bias_rps"] = rec.gyro_bias_rps
        t["accel_bias_mps2"] = rec.accel_bias_mps2
        t["gyro_scale_factor"] = rec.scale_factor[0:3]
        t["accel_scale_factor"] = rec.scale_factor[3:6]
        t["gyro_turn_on_bias_rps"] = rec.gyro_bias_rps - rec.scale_factor[0:3] * w_true
        t["accel_turn_on_bias_mps2"] = rec.accel_bias_mps2 - rec.scale_factor[3:6] * f_true
        if rec.misalignment is not None:      # docs/imu-model.md §1a: [M_g xy … zy | M_a yx, zx, zy], k₂
            t["gyro_turn_on_bias_rps"][...] = t["gyro_turn_on_bias_rps"][...] - rec.calibration_bias[0:3]
            t["accel_turn_on_bias_mps2"][...] = t["accel_turn_on_bias_mps2"][...] - rec.calibration_bias[3:6]
            t["gyro_misalignment"] = rec.misalignment[0:6]
            t["accel_misalignment"] = rec.misalignment[6:9]
            t["accel_k2_per_mps2"] = rec.k2
        if rec.bias_history is not None:
            t.create_dataset("gyro_bias_history_rps", data=rec.bias_history[:, 0:3], chunks=True)
            t.create_dataset("accel_bias_history_mps2", data=rec.bias_history[:, 3:6], chunks=True)
        if rec.q_history is not None:           # a moving base: the truth at the end of every sample
            d = t.create_dataset("q_ned_from_body_history", data=rec.q_history, chunks=True)
            d.attrs.update({"unit": "1", "order": "w, x, y, z (w >= 0)",
                            "meaning": "true attitude at imu/time_s[j]: v_ned = C(q) v_body"})
            d = t.create_dataset("velocity_ned_history_mps", data=rec.velocity_history_mps, chunks=True)
            d.attrs.update({"unit": "m/s", "meaning": "true velocity of the IMU over the ground at imu/time_s[j], "
                                                      "NED (the centre's motion and the lever arm)"})
        spec = f.create_group("spec")
        spec.attrs["order"] = "gyro x, y, z (rad/s) | accel x, y, z (m/s^2)"
        spec.attrs["units"] = ("white: rad/s^0.5 | (m/s)/s^0.5; gm_sigma: rad/s | m/s^2; gm_tau_s: s (inf: none); "
                               "rrw: rad/s^1.5 | m/s^2.5; turn_on_*: rad/s | m/s^2; scale_factor*: 1")
        for fld in fields(SensorSpec):
            spec[fld.name] = getattr(sp, fld.name)
        _label(f)
    written = [path]
    if csv:
        cpath = path.with_suffix(".csv")
        data = np.column_stack([rec.time_s, rec.dtheta_rad, rec.dv_mps])
        header = "time_s,dtheta_x_rad,dtheta_y_rad,dtheta_z_rad,dv_x_mps,dv_y_mps,dv_z_mps"
        with atomic_write(cpath) as tmp:         # never a truncated CSV under its name
            np.savetxt(tmp, data, delimiter=",", header=header, comments="", fmt="%.17g")
        written.append(cpath)
    return written


#: The schema axes of the log's datasets, per group (:mod:`insalign.io.dims` attaches them).
LOG_AXES = {
    "imu": {"time_s": ("sample",), "dtheta_rad": ("sample", "body"), "dv_mps": ("sample", "body")},
    "site": {"gravity_ned_mps2": ("ned",), "earth_rate_ned_rps": ("ned",)},
    "truth": {"C_ned_from_body": ("ned", "body"), "q_ned_from_body": ("quat",),
              **{name: ("body",) for name in ("true_rate_body_rps", "true_specific_force_body_mps2", "gyro_bias_rps",
                                              "accel_bias_mps2", "gyro_scale_factor", "accel_scale_factor",
                                              "gyro_turn_on_bias_rps", "accel_turn_on_bias_mps2")},
              "gyro_bias_history_rps": ("sample", "body"), "accel_bias_history_mps2": ("sample", "body"),
              "q_ned_from_body_history": ("sample", "quat"), "velocity_ned_history_mps": ("sample", "ned")},
    "spec": {fld.name: ("channel",) for fld in fields(SensorSpec)} | {
        "misalignment": ("misalignment_term",), "misalignment_sigma": ("misalignment_term",),
        "k2": ("body",), "k2_sigma": ("body",)},
}
LOG_AXES["truth"] |= {"gyro_misalignment": ("gyro_misalignment_term",),
                      "accel_misalignment": ("accel_misalignment_term",), "accel_k2_per_mps2": ("body",)}


def _label(f) -> None:
    """Dimension scales of the log (netCDF readers see ``time_s``, ``body``, … as coordinates)."""
    from insalign.core.schema import AXES  # start-up: with io.dims, only when a log is written
    from insalign.io.dims import Coordinate, fixed_coordinate, label_group  # start-up: h5py only when written

    coords = {"time_s": Coordinate(f["imu/time_s"][...], "s", AXES["sample"].description),
              **{axis: fixed_coordinate(axis) for axis in ("body", "ned", "quat", "channel")}}
    for group, axes in LOG_AXES.items():
        label_group(f[group], axes, coords)


def read_spec(group) -> SensorSpec:
    """The :class:`SensorSpec` stored in a file's ``/spec`` group."""
    # a log written before the misalignments and k₂ has none of them: the spec's defaults (zero)
    return SensorSpec(**{fld.name: np.asarray(group[fld.name][...], float) for fld in fields(SensorSpec)
                         if fld.name in group})


# --- Allan deviation ---------------------------------------------------------------------------
# The estimator and its degrees of freedom are shared with ``align characterise``: they live in
# insalign.physics.allan (the lowest layer both import) and are named here for this module's callers.


def allan_figure(rec: ImuRecording, path: str | Path, dpi: int = 120) -> Path:
    """Overlapping ADEV per axis of the recording with the spec's theoretical curve (and each
    term) overlaid: gyros in deg/h, accelerometers in mg."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    p = rec.plan
    n = len(rec.time_s)
    taus, adev = overlapping_adev(rec.rate, p.imu_dt_s, octave_taus(p.imu_dt_s, n))
    sp = p.sensor_spec
    theory = sp.allan_deviation(taus)
    fig, axes = plt.subplots(2, 3, figsize=(12, 7), sharex=True, constrained_layout=True)
    for c in range(6):
        ax = axes[c // 3, c % 3]
        scale = 1.0 / units.DEG_PER_HOUR if c < 3 else 1.0 / units.MILLI_G
        unit = "deg/h" if c < 3 else "mg"
        ax.loglog(taus, adev[:, c] * scale, "o", ms=3, label="simulated (overlapping ADEV)")
        ax.loglog(taus, theory[:, c] * scale, "k-", lw=1.2, label="spec: total")
        for term, val, style in (("white", sp.white[c] / np.sqrt(taus), ":"),
                                 ("Gauss–Markov", np.sqrt(gm_allan_variance(sp.gm_sigma[c], sp.gm_tau_s[c], taus)),
                                  "--"),
                                 ("rate random walk", sp.rrw[c] * np.sqrt(taus / 3.0), "-.")):
            if np.any(val > 0):
                ax.loglog(taus, val * scale, style, lw=0.9, label=f"spec: {term}")
        name = ("gyro " if c < 3 else "accel ") + "xyz"[c % 3]
        ax.set_title(name)
        ax.set_ylabel(f"Allan deviation, {unit}")
        ax.grid(True, which="both", alpha=0.3)
        if c >= 3:
            ax.set_xlabel("averaging time τ, s")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{p.scenario.name}: {n * p.imu_dt_s:g} s at {1 / p.imu_dt_s:g} Hz, run {rec.run}")
    path = Path(path)
    try:
        with atomic_write(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".").lower())
    finally:
        plt.close(fig)
    return path
