"""TRIAD against the inertial-frame alignment on a moving base, by window length (the report's
base-motion section): the coarse alignments alone, on the scenario's own simulated runs.

For each window the scenario is re-planned with that window (``ins.triad_window_s`` for TRIAD,
``ins.coarse_window_s`` for the inertial frame), the runs' increments drawn from their seed
streams, and the misalignment of each method's attitude at the window's end taken against the
true attitude there (the sway's, per run).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insalign.core.seeds import run_streams
from insalign.core.states import PSI
from insalign.physics.error_model import misalignment
from insalign.physics.imu import make_simulator
from insalign.physics.inertial_frame import inertial_frame_alignment
from insalign.physics.triad import triad_from_increments
from insalign.scenario.config import Scenario, scenario_from_dict
from insalign.scenario.plan import make_plan

#: Windows of the comparison, s.
WINDOWS_S = (30.0, 60.0, 120.0, 300.0)


@dataclass(frozen=True)
class CoarseComparison:
    """RMS over runs of the tilt (|ψ_N, ψ_E|) and heading (|ψ_D|) errors, rad, per window and method."""

    windows_s: tuple[float, ...]
    runs: int
    triad_tilt_rad: np.ndarray
    triad_heading_rad: np.ndarray
    inertial_tilt_rad: np.ndarray
    inertial_heading_rad: np.ndarray

    def to_dict(self) -> dict:
        return {"windows_s": list(self.windows_s), "runs": self.runs,
                **{k: getattr(self, k).tolist() for k in ("triad_tilt_rad", "triad_heading_rad", "inertial_tilt_rad",
                                                          "inertial_heading_rad")}}


def _run_coarse(scenario: Scenario, alignment: str, window_s: float, runs: int, p0_from: str = "diagonal"):
    """The misalignment ψ (runs, 3), rad NED, of ``alignment`` over ``window_s`` on the scenario's
    first ``runs`` runs, and the plan it ran (``filter.p0.from: p0_from``; the window is checked
    against the motion only for the error model, :func:`insalign.scenario.motion_window.check_coarse_window`)."""
    base = scenario.model_dump(mode="json", by_alias=True)
    key = "ins.coarse_window_s" if alignment == "inertial_frame" else "ins.triad_window_s"
    over = {"ins.alignment": alignment, key: window_s, "duration_s": 1.0 / scenario.ins.output_rate_hz,
            "filter.p0.from": p0_from}
    plan = make_plan(scenario_from_dict(base, over, source="coarse comparison"), check_window=p0_from != "diagonal")
    streams = [run_streams(plan.scenario.monte_carlo.seed, r) for r in range(runs)]
    imu = make_simulator(plan.imu_site, plan.imu_truth, plan.sensor_spec, streams, total_samples=plan.n_coarse)
    a, f = imu.increments(plan.n_coarse)
    align = inertial_frame_alignment if alignment == "inertial_frame" else triad_from_increments
    C = align(a, f, plan.imu_dt_s, plan.gravity_ned, plan.earth_rate_ned_rps)
    moving = imu.true_motion(np.zeros(1))
    q_true = plan.q_ned_from_body if moving is None else moving[0][:, 0]
    return misalignment(C, q_true), plan


def _errors(scenario: Scenario, alignment: str, window_s: float, runs: int) -> np.ndarray:
    return _run_coarse(scenario, alignment, window_s, runs)[0]


def inertial_frame_errors(scenario: Scenario, window_s: float, runs: int) -> tuple[np.ndarray, np.ndarray]:
    """The inertial-frame alignment's ψ over ``window_s`` and what its error model holds.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario (its motion, sensor and site; the alignment is set to ``inertial_frame``).
    window_s : float
        The window, s (``ins.coarse_window_s``).
    runs : int
        The scenario's first runs, each from its own seed streams.

    Returns
    -------
    psi : ndarray, shape (runs, 3)
        The misalignment at the window's end against each run's true attitude there, rad, NED.
    P_psi : ndarray, shape (3, 3)
        P(0)_ψψ of ``filter.p0.from: coarse`` (sensor errors, window noise and the base's motion), rad².

    Raises
    ------
    insalign.scenario.config.ConfigError
        The window is too short for the motion (:func:`insalign.scenario.motion_window.check_coarse_window`).
    """
    psi, plan = _run_coarse(scenario, "inertial_frame", float(window_s), int(runs), p0_from="coarse")
    return psi, plan.P0[PSI, PSI]


def compare_coarse(scenario: Scenario, runs: int = 20, windows_s=WINDOWS_S) -> CoarseComparison:
    """TRIAD and the inertial-frame alignment of ``runs`` runs of ``scenario`` for each window."""
    out = {m: ([], []) for m in ("triad", "inertial_frame")}
    for w in windows_s:
        for m in out:
            psi = _errors(scenario, m, float(w), runs)
            out[m][0].append(float(np.sqrt(np.mean(np.sum(psi[:, 0:2] ** 2, axis=1)))))
            out[m][1].append(float(np.sqrt(np.mean(psi[:, 2] ** 2))))
    return CoarseComparison(tuple(float(w) for w in windows_s), int(runs), np.array(out["triad"][0]),
                            np.array(out["triad"][1]), np.array(out["inertial_frame"][0]),
                            np.array(out["inertial_frame"][1]))
