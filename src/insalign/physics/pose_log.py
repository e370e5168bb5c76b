"""A hand-placed multi-pose IMU log with a known calibration truth (pure numpy): static poses of
random orientation joined by smooth rotations, what ``align calibrate`` is made for (the tests'
quick log; ``align imu`` of ``motion.kind: poses`` writes the same physics through the simulator).

The rotations are :mod:`insalign.physics.motion`'s hand rotations (one sample per step): about
one axis fixed in the body by the relative rotation of the two poses, θ(t) = Θ (τ − sin 2πτ / 2π),
each sample's gyro output the *mean* rate over its interval, the specific force gravity's
reaction −g_n seen in the body at the middle of the sample (the IMU at the centre of rotation;
no Earth rate by default, as for a MEMS part). The truth's error model is
:func:`insalign.physics.calibration.sense`; white noise (ARW, VRW) and optional quantisation
follow.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from insalign.core import units
from insalign.core.files import atomic_write
from insalign.core.rotations import C_from_quat
from insalign.physics.calibration import Calibration, sense
from insalign.physics.motion import Profile, sensed_rates

#: the CSV header :func:`write_pose_csv` writes (rates and specific force, SI: ``docs/process.md``)
CSV_HEADER = "time_s,gyro_x_rps,gyro_y_rps,gyro_z_rps,accel_x_mps2,accel_y_mps2,accel_z_mps2"


@dataclass
class PoseLog:
    """A simulated pose log (SI, body axes of the accelerometer triad).

    Attributes
    ----------
    time_s : (n,) end of each sample's interval, s.
    rate_rps : (n, 3) sensed angular rate, rad/s.
    specific_force_mps2 : (n, 3) sensed specific force, m/s².
    poses : (P, 2) first and last+1 sample index of each static pose (the truth of the segmentation).
    C_ned_from_body : (P, 3, 3) the attitude of each pose.
    truth : Calibration
    """

    time_s: np.ndarray
    rate_rps: np.ndarray
    specific_force_mps2: np.ndarray
    poses: np.ndarray
    C_ned_from_body: np.ndarray
    truth: Calibration


def random_attitudes(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` attitudes drawn uniformly on SO(3) (normalised Gaussian quaternions), (n, 3, 3)."""
    q = rng.standard_normal((n, 4))
    return C_from_quat(q / np.linalg.norm(q, axis=1, keepdims=True))


def simulate_pose_log(n_poses: int, pose_s: tuple[float, float], rotation_s: float, rate_hz: float,
                      truth: Calibration, *, noise: tuple[float, float] = (0.0, 0.0),
                      seed: int | np.random.Generator = 0, counts: tuple[float, float] | None = None,
                      gravity_mps2: float = units.STANDARD_GRAVITY, attitudes: np.ndarray | None = None,
                      earth_rate_ned: np.ndarray | None = None) -> PoseLog:
    """Simulate a hand-placed pose log.

    Parameters
    ----------
    n_poses : int
        Number of static poses (random attitudes, uniform on SO(3)).
    pose_s : (float, float)
        Shortest and longest dwell of a pose, s (each drawn uniformly between them).
    rotation_s : float
        Duration of each rotation between consecutive poses, s.
    rate_hz : float
        Sample rate, Hz.
    truth : Calibration
        The sensor errors (SI, :mod:`insalign.physics.calibration`).
    noise : (float, float)
        White-noise densities: gyro angle random walk, rad/√s, and accelerometer velocity random
        walk, (m/s)/√s (per-sample σ = density · √rate_hz).
    seed : int or numpy.random.Generator
        The randomness (attitudes, dwells, noise): one Generator.
    counts : (float, float), optional
        Quantisation steps of the outputs, rad/s and m/s² (raw counts × LSB): each sample is
        rounded to a multiple.
    gravity_mps2 : float
        Magnitude of gravity, m/s².
    attitudes : (n_poses, 3, 3), optional
        The poses' attitudes C_ned_from_body instead of random ones.
    earth_rate_ned : (3,), optional
        The Earth rate in NED, rad/s (:func:`insalign.core.earth.earth_rate_ned`): added to the
        true body rate (at rest C_kᵀ Ω, during a rotation at the mid-sample attitude); none by
        default (a MEMS part does not see it).

    Returns
    -------
    PoseLog
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    dt = 1.0 / float(rate_hz)
    C = random_attitudes(int(n_poses), rng) if attitudes is None else np.asarray(attitudes, float)
    dwell = np.rint(rng.uniform(pose_s[0], pose_s[1], n_poses) / dt).astype(int)
    # the motion's own hand rotations (physics.motion), one sample per step
    profile = Profile.build(C, dwell, 1.0, dt, rotation_steps=int(round(rotation_s / dt)))
    omega = np.zeros(3) if earth_rate_ned is None else np.asarray(earth_rate_ned, float)
    true = sensed_rates(profile, 0, profile.n_steps, dt, omega, np.array([0.0, 0.0, gravity_mps2]))
    poses = np.array([(seg.start_step, seg.end_step) for seg in profile.segments if seg.rate_rps == 0])
    w, f = sense(truth, true[:, 0:3], true[:, 3:6])
    w = w + rng.standard_normal(w.shape) * noise[0] / np.sqrt(dt)
    f = f + rng.standard_normal(f.shape) * noise[1] / np.sqrt(dt)
    if counts is not None:
        w = np.round(w / counts[0]) * counts[0]
        f = np.round(f / counts[1]) * counts[1]
    return PoseLog(np.arange(1, len(w) + 1) * dt, w, f, np.array(poses), C, truth)


def write_pose_csv(path: str | Path, log: PoseLog) -> Path:
    """Write ``log`` as a CSV that ``align process`` / ``align calibrate`` read (:data:`CSV_HEADER`:
    rates in rad/s, specific force in m/s²), atomically. Returns the path."""
    path = Path(path)
    data = np.column_stack([log.time_s, log.rate_rps, log.specific_force_mps2])
    with atomic_write(path) as tmp:
        np.savetxt(tmp, data, delimiter=",", header=CSV_HEADER, comments="", fmt="%.10g")
    return path


def mems_truth(rng: np.random.Generator, scale: float = 0.05, misalignment_deg: tuple[float, float] = (1.0, 2.0),
               accel_bias_mg: float = 30.0, gyro_bias_dps: float = 0.5) -> Calibration:
    """A MEMS-like truth drawn from ``rng``: scale factors uniform in ±``scale`` (1), misalignments
    of 1–2° in magnitude with random sign (deg), biases uniform in ±``accel_bias_mg`` (mg) and
    ±``gyro_bias_dps`` (°/s)."""
    def mis(n):
        return rng.uniform(*misalignment_deg, n) * units.DEG * rng.choice([-1.0, 1.0], n)
    return Calibration(accel_scale=rng.uniform(-scale, scale, 3), accel_misalignment=mis(3),
                       accel_bias=rng.uniform(-1, 1, 3) * accel_bias_mg * units.MILLI_G,
                       gyro_scale=rng.uniform(-scale, scale, 3), gyro_misalignment=mis(6),
                       gyro_bias=rng.uniform(-1, 1, 3) * gyro_bias_dps * units.DEG)
