"""``align design``: the inverse question — which IMU, how long, which procedure, for a target.

For every IMU × latitude × procedure of a search space this module builds the scenario of that
case (the base scenario with the IMU, the site latitude and the procedure put in), runs the
filter's covariance recursion over the time budget (:func:`insalign.engine.covariance.sigma_history`,
the recursion of ``align covariance`` compiled, every 25 Hz step recorded) and reads off the
time at which every target is met and stays met to the end of the budget.

Quantities (posterior σ, linearised at the true attitude, SI inside):

* heading σ = σ(ψ_D);
* tilt σ = √((σ(ψ_N)² + σ(ψ_E)²)/2), the per-axis RMS of the two levelling errors (the
  README's "Which IMU aligns how well" table uses the same).

Procedures:

* ``static``: the scenario attitude for the whole budget, velocity aiding;
* ``two-position``: the scenario attitude for ``switch_s``, a slew of ``turn_deg`` in yaw at the
  scenario's ``motion.slew_rate_dps``, then the second attitude to the end of the budget;
* ``magnetometer``: static with the magnetometer on (the scenario's ``magnetometer`` keys).

An IMU given as ``preset:<name>`` or as a YAML file (its ``imu:`` block, or the whole mapping)
replaces the scenario's ``imu`` block whole (its ``rate_hz`` kept) and tunes the filter to it:
``filter.qd: from_imu`` and ``filter.p0: {from: triad, biases: from_imu}``. No ``--imu``: the
scenario's own IMU and filter.

A case that never meets its targets within the budget is reported with the one-attitude floor
of the closed-form steady state (:func:`steady_state_sigma`): tilt −∇/g, heading
ε_E/(Ω cos λ) + tan λ ∇_E/g (docs/observability.md), and why it stops there.

Times are after the TRIAD window, on the time axis of ``align covariance``; ``total_s`` adds
the window. The search space and each case's scenario: :mod:`insalign.engine.design_space`;
the table and figure: :mod:`insalign.report.design`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from insalign.core import units
from insalign.core.states import BIAS, DRIFT, PSI
from insalign.engine.batch import engine_name
from insalign.engine.covariance import sigma_history
from insalign.engine.design_space import (
    END_UNITS,
    Space,
    Target,
    case_overrides,
    case_scenario,
    command_line,
    fold_scale_factors,
)
from insalign.physics.geomag import declination_sigma_deg
from insalign.physics.triad import steady_state_sigma as triad_floor
from insalign.scenario.config import ConfigError, Scenario
from insalign.scenario.plan import Plan, make_plan

#: points kept per σ history for the figure (the search itself reads every step)
PLOT_POINTS = 1500
#: a heading σ beyond this means no gyrocompassing: the small-angle error model (and so the
#: number) says nothing more (the same limit as the README's preset table)
HEADING_LIMIT_DEG = 30.0


# --------------------------------------------------------------------------------------------- floors

def steady_state_sigma(plan: Plan, P: np.ndarray | None = None) -> np.ndarray:
    """σ (3,) (rad, NED) of the one-attitude floor Ψ_ss (:func:`insalign.physics.triad.steady_state_sigma`)
    with the [∇, ε] covariance of P (default the plan's P(0); a later posterior holds the growth
    of the bias σ by the filter's Q_d, which the floor follows)."""
    idx = np.r_[np.arange(plan.layout.n)[BIAS], np.arange(plan.layout.n)[DRIFT]]
    P_b = (plan.P0 if P is None else P)[np.ix_(idx, idx)]
    return triad_floor(plan.C_body_from_ned, P_b, plan.gravity_mps2, plan.latitude_rad, plan.earth_rate_ned_rps)


def tilt_of(sig_psi: np.ndarray) -> np.ndarray:
    """Tilt σ √((σ_N² + σ_E²)/2) of ψ σ rows (..., 3)."""
    return np.sqrt(0.5 * (sig_psi[..., 0] ** 2 + sig_psi[..., 1] ** 2))


def met_from(sigma: np.ndarray, target: float, dt: float) -> tuple[int, float] | None:
    """First step k from which ``sigma[k:] ≤ target`` (to the end), and the time at which the
    straight line between steps k−1 and k crosses the target; None if the last step is above."""
    above = sigma > target
    if above[-1]:
        return None
    hit = np.flatnonzero(above)
    if hit.size == 0:
        return 0, 0.0
    k = int(hit[-1]) + 1
    a, b = float(sigma[k - 1]), float(sigma[k])
    frac = (a - target) / (a - b) if a > b else 1.0
    return k, (k - 1 + frac) * dt


# --------------------------------------------------------------------------------------------- results

@dataclass
class CaseResult:
    """One IMU × latitude × procedure."""

    imu: str
    latitude_deg: float
    procedure: str
    overrides: dict
    command: str
    switch_s: float | None = None           #: two-position: time in the first position, s
    label: str = ""                         #: the procedure as shown (``two-position 30 s``)
    triad_window_s: float = 0.0
    step_dt_s: float = 0.04
    #: per target name: {"step", "time_s"} or None (never within the budget)
    per_target: dict = field(default_factory=dict)
    time_s: float | None = None            #: every target met (interpolated), after the TRIAD window
    step: int | None = None                #: the step it came from (the latest of the targets')
    sigma_end: dict = field(default_factory=dict)       #: heading_deg, tilt_arcmin at the budget's end
    floor: dict | None = None               #: static: the one-attitude floors, heading_deg, tilt_arcmin, terms
    reason: str = ""                        #: why never (or why the case could not be computed)
    short: str = ""                         #: the same in a few words (the table's column)
    error: str | None = None                #: the case's scenario is invalid (e.g. magnetometer blackout)
    extra: dict = field(default_factory=dict)
    rank: int | None = None
    #: the targets a hand-typed P(0) (``filter.p0.from: diagonal``) already meets (σ at step 0 ≤ target):
    #: the filter starts there, no time is measured (TRIAD's P(0) is the coarse alignment's result: timed)
    p0_meets: dict = field(default_factory=dict)       #: target name → (its sigma_end key, the words)
    #: σ of P(0), heading_deg and tilt_arcmin
    sigma_p0: dict = field(default_factory=dict)
    #: decimated histories for the figure (s, rad): not in the JSON
    t_plot: np.ndarray | None = None
    heading_plot: np.ndarray | None = None
    tilt_plot: np.ndarray | None = None

    @property
    def met(self) -> bool:
        return self.time_s is not None

    @property
    def met_by_p0(self) -> bool:
        """Every target is met by P(0) itself: there is no time to target to report."""
        return bool(self.p0_meets) and set(self.p0_meets) == set(self.per_target)

    def p0_text(self) -> str:
        """``P(0) already meets heading_deg=0.1 (σ(0) 0.1°)``, or "" (the table's and the JSON's words)."""
        if not self.p0_meets:
            return ""
        shown = ", ".join(words for _key, words in self.p0_meets.values())
        return (f"P(0) already meets {shown}: the filter starts there, so no time to target is measured "
                "(P(0) is typed in the scenario's filter.p0, not a result of the alignment)")

    def to_dict(self) -> dict:
        per_target = {name: (hit if name not in self.p0_meets else
                             {"step": None, "time_s": None, "p0_meets": True,
                              "sigma_p0": self.sigma_p0[self.p0_meets[name][0]]})
                      for name, hit in self.per_target.items()}
        time_s = None if self.met_by_p0 else self.time_s
        return {"rank": self.rank, "imu": self.imu, "latitude_deg": self.latitude_deg, "procedure": self.procedure,
                "label": self.label or self.procedure, "switch_s": self.switch_s,
                "met": self.met, "time_s": time_s, "step": None if self.met_by_p0 else self.step,
                "total_s": None if time_s is None else time_s + self.triad_window_s,
                "p0_meets_target": self.met_by_p0, "p0_note": self.p0_text() or None, "sigma_p0": self.sigma_p0,
                "per_target": per_target, "sigma_end": self.sigma_end, "floor": self.floor,
                "reason": self.reason or None, "short_reason": self.short or None, "error": self.error, **self.extra,
                "overrides": self.overrides, "command": self.command}


@dataclass
class Design:
    space: Space
    scenario_name: str
    scenario_path: str
    scenario_yaml: str
    cases: list[CaseResult]
    step_dt_s: float
    triad_window_s: float
    scenario_latitude_deg: float = 0.0

    def ranked(self) -> list[CaseResult]:
        return sorted(self.cases, key=lambda c: (c.rank is None, c.rank or 0))

    def to_dict(self) -> dict:
        s = self.space
        return {
            "inputs": {"scenario": self.scenario_path, "scenario_name": self.scenario_name,
                       "scenario_yaml": self.scenario_yaml,
                       "targets": {t.name: t.value for t in s.targets},
                       "imus": [{"label": i.label, "source": i.source} for i in s.imus],
                       "latitudes_deg": list(s.latitudes_deg), "procedures": list(s.procedures),
                       "variants": [v.label for v in s.variants],
                       "max_time_s": s.max_time_s, "switch_s": list(s.switch_s), "turn_deg": s.turn_deg,
                       "step_dt_s": self.step_dt_s, "triad_window_s": self.triad_window_s},
            "definitions": {"heading": "posterior σ(ψ_D)", "tilt": "posterior √((σ(ψ_N)² + σ(ψ_E)²)/2)",
                            "time_s": "first time from which every target holds to the end of the budget, "
                                      "after the TRIAD window, linear between the two steps around it",
                            "total_s": "time_s + the TRIAD window",
                            "floor": "one-attitude closed-form steady state: tilt ∇/g, heading "
                                     "ε_E/(Ω cos λ) − tan λ ∇_E/g, with the filter's bias σ at the end of the "
                                     "budget (*_turn_on: with those of P(0))",
                            "heading_limit_deg": f"a heading σ above {HEADING_LIMIT_DEG:g}° is outside the "
                                                 "small-angle error model: no gyrocompassing"},
            "cases": [c.to_dict() for c in self.ranked()],
        }


def _floor(plan: Plan, P_end: np.ndarray) -> dict:
    """The one-attitude floors (display units) with the bias σ at the end of the budget, and
    with those of P(0) (``*_turn_on``: the turn-on biases alone)."""
    ss, ss0 = steady_state_sigma(plan, P_end), steady_state_sigma(plan)
    omega_h = float(np.linalg.norm(plan.earth_rate_ned_rps)) * math.cos(plan.latitude_rad)
    terms = steady_state_sigma_terms(plan, P_end)
    return {"heading_deg": float(ss[2] / units.DEG), "tilt_arcmin": float(tilt_of(ss) / units.ARCMIN),
            "heading_turn_on_deg": float(ss0[2] / units.DEG), "tilt_turn_on_arcmin": float(tilt_of(ss0) / units.ARCMIN),
            "drift_term_deg": float(terms["drift"] / units.DEG), "bias_term_deg": float(terms["bias"] / units.DEG),
            "omega_cos_lat_dph": omega_h / units.DEG_PER_HOUR}


def steady_state_sigma_terms(plan: Plan, P: np.ndarray) -> dict:
    """The two parts of the heading floor apart (rad): ``drift`` σ(ε_E)/(Ω cos λ) and
    ``bias`` |tan λ| σ(∇_E)/g, with the bias σ of P."""
    C_nb = plan.C_body_from_ned.T
    Pb = C_nb @ P[BIAS, BIAS] @ C_nb.T
    Pe = C_nb @ P[DRIFT, DRIFT] @ C_nb.T
    lat = plan.latitude_rad
    omega_h = float(np.linalg.norm(plan.earth_rate_ned_rps)) * math.cos(lat)
    return {"drift": math.sqrt(Pe[1, 1]) / omega_h,
            "bias": abs(math.tan(lat)) * math.sqrt(Pb[1, 1]) / plan.gravity_mps2}


def _reason(case: CaseResult, space: Space) -> tuple[str, str]:
    """Why the targets are not met within the budget: the sentence, and a few words."""
    bits, short = [], []
    for t in space.targets:
        if case.per_target.get(t.name) is not None:
            continue
        key = t.end_key
        end = case.sigma_end[key]
        unit = "°" if t.quantity == "heading" else "′"
        fl = case.floor
        if case.procedure == "static" and fl is not None:
            if fl[key] * END_UNITS[key] > t.si:
                if t.quantity == "heading":
                    bits.append(f"heading floor {fl['heading_deg']:.3g}° > {t.shown}: east drift "
                                f"{fl['drift_term_deg']:.3g}° (ε_E/(Ω cos λ), Ω cos λ = "
                                f"{fl['omega_cos_lat_dph']:.3g}°/h) ⊕ accelerometer {fl['bias_term_deg']:.3g}° "
                                "(tan λ ∇_E/g), unobservable at one attitude"
                                + (f" (beyond the small-angle model's {HEADING_LIMIT_DEG:g}°: no gyrocompassing)"
                                   if fl["heading_deg"] > HEADING_LIMIT_DEG else ""))
                    short.append(f"heading floor {fl['heading_deg']:.3g}°" if fl["heading_deg"] <= HEADING_LIMIT_DEG
                                 else "no gyrocompassing")
                else:
                    bits.append(f"tilt floor {fl['tilt_arcmin']:.3g}′ > {t.shown}: horizontal "
                                "accelerometer bias (∇/g), unobservable at one attitude")
                    short.append(f"tilt floor {fl['tilt_arcmin']:.3g}′")
                continue
            bits.append(f"{t.quantity} {end:.3g}{unit} at {space.max_time_s:g} s, above {t.shown} (floor "
                        f"{fl[key]:.3g}{unit}: more time)")
            short.append(f"{t.quantity} needs more time")
            continue
        if case.procedure == "magnetometer" and t.quantity == "heading" and "field_inclination_deg" in case.extra:
            ex = case.extra
            sd = ex.get("declination_sigma_deg", 0.0)
            if sd > 0 and end >= 0.9 * sd:         # the field model's declination, not the noise, is the limit
                bits.append(f"heading {end:.3g}° at {space.max_time_s:g} s, above {t.shown}: the field model's "
                            f"declination σ {sd:.3g}° (the magnetometer sees ψ_D − δD; only gyrocompassing "
                            "observes δD, and this IMU's drift does not)")
                short.append(f"declination σ {sd:.3g}°")
                continue
            bits.append(f"heading {end:.3g}° at {space.max_time_s:g} s, above {t.shown} (magnetometer σ "
                        f"{ex['mag_heading_sigma_deg']:.3g}° per sample on H = {ex['field_horizontal_nT']:.0f} nT, "
                        f"inclination {ex['field_inclination_deg']:.1f}°)")
            short.append(_at_end(t.quantity, end))
            continue
        bits.append(f"{t.quantity} {end:.3g}{unit} at {space.max_time_s:g} s, above {t.shown}")
        short.append(_at_end(t.quantity, end))
    return "; ".join(bits), ", ".join(short)


def _at_end(quantity: str, end: float) -> str:
    """``heading 1.9° at T``; beyond the small-angle model: ``heading > 30° at T``."""
    if quantity == "heading":
        return f"heading {end:.3g}° at T" if end <= HEADING_LIMIT_DEG else f"heading > {HEADING_LIMIT_DEG:g}° at T"
    return f"tilt {end:.3g}′ at T"


def _decimate(t: np.ndarray, *ys: np.ndarray) -> list[np.ndarray]:
    k = max(1, len(t) // PLOT_POINTS)
    idx = np.unique(np.r_[np.arange(0, len(t), k), len(t) - 1])
    return [t[idx], *(y[idx] for y in ys)]


def evaluate(case: CaseResult, plan: Plan, space: Space, backend: str = "compiled") -> CaseResult:
    """Run the recursion of one case and read off its times, σ at the end, floor and reason."""
    t, sig, P_end = sigma_history(plan, PSI, backend=backend)
    heading, tilt = sig[:, 2], tilt_of(sig)
    dt = plan.step_dt_s
    case.step_dt_s = dt
    case.triad_window_s = plan.n_coarse * plan.imu_dt_s if plan.scenario.ins.alignment != "given" else 0.0
    hits = []
    for tg in space.targets:
        hit = met_from(heading if tg.quantity == "heading" else tilt, tg.si, dt)
        case.per_target[tg.name] = None if hit is None else {"step": hit[0], "time_s": hit[1]}
        hits.append(hit)
    case.sigma_p0 = {"heading_deg": float(heading[0] / units.DEG), "tilt_arcmin": float(tilt[0] / units.ARCMIN)}
    typed = plan.scenario.filter.p0.from_ == "diagonal"   # triad, coarse: the coarse alignment's own result
    for tg in space.targets:
        if typed and (heading[0] if tg.quantity == "heading" else tilt[0]) <= tg.si:
            sig0 = case.sigma_p0[tg.end_key]
            case.p0_meets[tg.name] = (tg.end_key, f"the target {tg.quantity} σ ≤ {tg.shown} "
                                                  f"(σ(0) {sig0:.3g}{'°' if tg.quantity == 'heading' else '′'})")
    if all(h is not None for h in hits):
        case.step, case.time_s = max(hits)            # the latest step (its own interpolated time)
    case.sigma_end = {"heading_deg": float(heading[-1] / units.DEG), "tilt_arcmin": float(tilt[-1] / units.ARCMIN)}
    case.floor = _floor(plan, P_end) if case.procedure == "static" else None   # a one-attitude limit
    if plan.magnetometer:
        B = plan.mag_field_ned_nT
        h = float(np.hypot(B[0], B[1]))
        me = plan.mag_errors
        case.extra |= {"field_horizontal_nT": h, "field_inclination_deg": math.degrees(math.atan2(B[2], h)),
                      "mag_heading_sigma_deg": math.degrees(plan.mag_sigma_nT / h),
                      "declination_sigma_deg": 0.0 if me is None else math.degrees(me.declination_sigma_rad)}
        if me is None and "note" not in case.extra and plan.mag_info.get("model") != "user":
            # the white-noise magnetometer promises what no field model allows: say what it leaves out
            sd = declination_sigma_deg(h, plan.mag_info["model"]) if plan.mag_info["model"] != "WMM2010" else math.nan
            case.extra["note"] = (f"magnetometer white noise only (model_errors: assignment): no field-model "
                                  f"declination error (the {plan.mag_info['model']} error model gives σ_D = {sd:.2g}° "
                                  "here), no hard or soft iron; --set magnetometer.model_errors=realistic for them")
    if not case.met:
        case.reason, case.short = _reason(case, space)
    case.t_plot, case.heading_plot, case.tilt_plot = _decimate(t, heading, tilt)
    return case


def _rank(cases: list[CaseResult], space: Space) -> None:
    def key(c: CaseResult):
        if c.met:
            return (0, c.time_s)
        if c.error:
            return (2, 0.0)
        return (1, max(c.sigma_end[t.end_key] * END_UNITS[t.end_key] / t.si for t in space.targets))
    for i, c in enumerate(sorted(cases, key=key)):
        c.rank = i + 1


def plan_cases(base: Scenario, space: Space,
               scenario_path: str = "<defaults>") -> list[tuple[CaseResult, Scenario | None]]:
    """Every case of ``space`` with its validated scenario (None: a magnetometer case the site
    cannot have, e.g. the blackout zone; the case says why). Any other invalid case is a
    :class:`ConfigError` naming the option that chose it."""
    out: list[tuple[CaseResult, Scenario | None]] = []
    for imu in space.imus:
        for lat in space.latitudes_deg:
            for var in space.variants:
                proc = var.procedure
                o = case_overrides(base, imu, lat, proc, space, var.switch_s)
                origins = {"site.latitude_deg": f"--latitude-deg {lat:g}", "imu": f"--imu {imu.source}",
                           "filter.qd": f"--imu {imu.source}", "filter.p0.biases": f"--imu {imu.source}",
                           "motion": f"--procedure {proc}", "magnetometer.enabled": f"--procedure {proc}"}
                case = CaseResult(imu.label, lat, proc, o, command_line(scenario_path, o), var.switch_s, var.label)
                try:
                    if proc == "two-position" and not base.filter.estimate_scale_factors:
                        static = case_overrides(base, imu, lat, "static", space)
                        folded = fold_scale_factors(base, case_scenario(base, static, origins), space.turn_deg)
                        if folded is not None:
                            o["imu"], case.extra["note"] = folded
                            case.command = command_line(scenario_path, o)
                    out.append((case, case_scenario(base, o, origins)))
                except ConfigError as err:
                    if proc != "magnetometer":
                        raise
                    case.error = case.reason = _case_error(base, o, err)   # e.g. the blackout zone: no heading
                    head = case.reason.split(" (", 1)[0]
                    case.short = "not computed: " + (head if len(head) <= 90 else head[:89] + "…")
                    out.append((case, None))
    return out


def _case_error(base: Scenario, overrides: dict, err: ConfigError) -> str:
    """The message of an invalid case without the options that made it (a rule across keys
    names them all)."""
    try:
        case_scenario(base, overrides, {})
    except ConfigError as plain:
        return str(plain).removeprefix(f"scenario {base.name}: ")
    return str(err)                                             # pragma: no cover - it failed once


def run_design(base: Scenario, space: Space, *, scenario_path: str = "<defaults>", n_jobs: int = -1,
               progress: Callable[[int, int, str], None] | None = None, backend: str | None = None) -> Design:
    """Every case of ``space`` on ``base``: the scenarios validated first (:func:`plan_cases`:
    a bad latitude or IMU is a :class:`ConfigError` before anything runs and before the first
    ``progress(done, total, what)``), then planned, then the recursions on ``n_jobs`` threads
    (the compiled kernel releases the GIL). ``backend``: ``compiled`` or ``reference`` (the plain
    twin), default ``$INSALIGN_ENGINE`` or ``compiled``."""
    backend = engine_name(backend)
    cases = plan_cases(base, space, scenario_path)
    tick = progress or (lambda done, total, what: None)
    total = len(cases)
    planned = []
    for i, (c, sc) in enumerate(cases):
        tick(i, total, "planning")
        planned.append((c, None if sc is None else make_plan(sc)))
    todo = [(c, p) for c, p in planned if p is not None]
    workers = max(1, min(os.cpu_count() or 1, len(todo) or 1) if n_jobs == -1 else int(n_jobs))
    done = total - len(todo)
    tick(done, total, "cases")
    if todo and backend == "compiled":
        evaluate(*todo[0], space, backend)                      # compiles (or loads) the kernel once
        todo = todo[1:]
        done += 1
        tick(done, total, "cases")
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for _ in pool.map(lambda cp: evaluate(cp[0], cp[1], space, backend), todo):
            done += 1
            tick(done, total, "cases")
    results = [c for c, _ in planned]
    _rank(results, space)
    any_plan = next((p for _, p in planned if p is not None), None)
    return Design(space, base.name, scenario_path, base.to_yaml(), results,
                  any_plan.step_dt_s if any_plan else 1.0 / base.ins.output_rate_hz,
                  base.ins.triad_window_s if base.ins.alignment != "given" else 0.0, base.site.latitude_deg)


def unreachable(design: Design) -> list[Target]:
    """Targets no case meets within the budget (``--strict`` refuses them)."""
    return [t for t in design.space.targets
            if not any(c.per_target.get(t.name) is not None for c in design.cases)]
