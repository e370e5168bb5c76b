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
the window.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydantic import ValidationError

from insalign.core import units
from insalign.core.states import BIAS, DRIFT, PSI
from insalign.engine.covariance import sigma_history
from insalign.physics.imu_spec import PRESET_NAMES
from insalign.physics.triad import steady_state_misalignment
from insalign.scenario.config import ConfigError, Scenario, read_scenario_data, scenario_from_dict
from insalign.scenario.plan import Plan, make_plan

PROCEDURES = ("static", "two-position", "magnetometer")
#: target name → (quantity, SI per unit, unit label)
TARGETS = {
    "heading_deg": ("heading", units.DEG, "°"),
    "heading_arcmin": ("heading", units.ARCMIN, "′"),
    "heading_mrad": ("heading", 1e-3, "mrad"),
    "tilt_deg": ("tilt", units.DEG, "°"),
    "tilt_arcmin": ("tilt", units.ARCMIN, "′"),
    "tilt_mrad": ("tilt", 1e-3, "mrad"),
}
#: points kept per σ history for the figure (the search itself reads every step)
PLOT_POINTS = 1500
#: a heading σ beyond this means no gyrocompassing: the small-angle error model (and so the
#: number) says nothing more (the same limit as the README's preset table)
HEADING_LIMIT_DEG = 30.0


# --------------------------------------------------------------------------------------------- inputs

@dataclass(frozen=True)
class Target:
    """A requirement on a posterior σ: ``name=value`` in the unit of the name."""

    name: str
    value: float                      #: in the unit of the name
    quantity: str                     #: heading | tilt
    si: float                         #: rad

    @property
    def unit(self) -> str:
        return TARGETS[self.name][2]

    @property
    def text(self) -> str:
        return f"{self.name}={self.value:g}"

    @property
    def shown(self) -> str:
        """``0.1°``, ``1′``, ``2 mrad``."""
        return f"{self.value:g}{self.unit}" if self.unit in ("°", "′") else f"{self.value:g} {self.unit}"

    @property
    def end_key(self) -> str:
        """Key of this quantity in :attr:`CaseResult.sigma_end` (and ``floor``)."""
        return "heading_deg" if self.quantity == "heading" else "tilt_arcmin"


#: SI per unit of the :attr:`CaseResult.sigma_end` / ``floor`` keys
END_UNITS = {"heading_deg": units.DEG, "tilt_arcmin": units.ARCMIN}


def parse_target(text: str) -> Target:
    """``"heading_deg=0.1"`` → :class:`Target`; one-line :class:`ConfigError` otherwise."""
    if "=" not in text:
        raise ConfigError(f"--target {text}: expected NAME=VALUE (names: {', '.join(TARGETS)})")
    name, raw = (s.strip() for s in text.split("=", 1))
    if name not in TARGETS:
        raise ConfigError(f"--target {text}: unknown target {name!r} (one of {', '.join(TARGETS)})")
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(f"--target {text}: {raw!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"--target {text}: expects a finite σ > 0")
    quantity, si, _ = TARGETS[name]
    return Target(name, value, quantity, value * si)


def split_list(texts: Sequence[str], option: str) -> list[str]:
    """Comma-separated values of a repeatable option, in order, duplicates dropped; empty → error."""
    out = []
    for t in texts:
        for part in str(t).split(","):
            part = part.strip()
            if not part:
                raise ConfigError(f"{option} {t!r}: empty value in the list")
            if part not in out:
                out.append(part)
    return out


@dataclass(frozen=True)
class ImuChoice:
    """One IMU of the search: ``block`` replaces the scenario's ``imu`` (None: the scenario's own)."""

    label: str
    source: str
    block: dict | None


def parse_imu(text: str) -> ImuChoice:
    """``preset:<name>`` or a YAML file (its ``imu:`` block, or the whole mapping)."""
    if text.startswith("preset:"):
        name = text.split(":", 1)[1]
        if name not in PRESET_NAMES:
            raise ConfigError(f"--imu {text}: unknown preset {name!r} (one of {', '.join(PRESET_NAMES)})")
        return ImuChoice(name, text, {"preset": name})
    path = Path(text)
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise ConfigError(f"--imu {text}: expected preset:<name> ({', '.join(PRESET_NAMES)}) or a .yaml file")
    data = read_scenario_data(path)
    block = data.get("imu", data)
    if not isinstance(block, dict):
        raise ConfigError(f"--imu {text}: imu: must be a mapping of IMU keys")
    return ImuChoice(path.stem, text, dict(block))


def parse_latitude(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"--latitude-deg {text}: not a number") from None
    if not math.isfinite(value):
        raise ConfigError(f"--latitude-deg {text}: expects a finite latitude")
    return value


@dataclass(frozen=True)
class Space:
    """The search: targets, IMUs, latitudes (deg), procedures, time budget and two-position timing."""

    targets: tuple[Target, ...]
    imus: tuple[ImuChoice, ...]
    latitudes_deg: tuple[float, ...]
    procedures: tuple[str, ...]
    max_time_s: float
    switch_s: float = 60.0
    turn_deg: float = 90.0

    @property
    def n_cases(self) -> int:
        return len(self.imus) * len(self.latitudes_deg) * len(self.procedures)


def make_space(base: Scenario, *, targets: Sequence[str], imus: Sequence[str] = (), latitudes: Sequence[str] = (),
               procedures: Sequence[str] = (), max_time_s: float | None = None, switch_s: float = 60.0,
               turn_deg: float = 90.0) -> Space:
    """The validated search space from option texts; defaults from the scenario (its IMU, its
    latitude, ``static``, its ``duration_s``)."""
    tg = [parse_target(t) for t in split_list(targets, "--target")] if targets else []
    if not tg:
        raise ConfigError("--target: at least one target is needed (e.g. --target heading_deg=0.1)")
    if len({t.quantity for t in tg}) != len(tg):
        raise ConfigError(f"--target {' '.join(t.text for t in tg)}: one target per quantity (heading, tilt)")
    im = [parse_imu(t) for t in split_list(imus, "--imu")] if imus else [ImuChoice(base.name, "scenario", None)]
    if len({i.label for i in im}) != len(im):
        raise ConfigError(f"--imu {','.join(i.source for i in im)}: two IMUs with the same name")
    lat = [parse_latitude(t) for t in split_list(latitudes, "--latitude-deg")] if latitudes \
        else [base.site.latitude_deg]
    pr = split_list(procedures, "--procedure") if procedures else ["static"]
    for p in pr:
        if p not in PROCEDURES:
            raise ConfigError(f"--procedure {p}: unknown procedure (one of {', '.join(PROCEDURES)})")
    T = base.duration_s if max_time_s is None else float(max_time_s)
    if not (math.isfinite(T) and 0 < T <= 86400.0):
        raise ConfigError(f"--max-time-s {T:g}: expects 0 < T ≤ 86400 s")
    if "two-position" in pr and not (0 < switch_s < T):
        raise ConfigError(f"--switch-s {switch_s:g}: the first position must end inside the budget "
                          f"(0 < switch < --max-time-s {T:g})")
    if "two-position" in pr and not (0 < abs(turn_deg) <= 180):
        raise ConfigError(f"--turn-deg {turn_deg:g}: expects 0 < |turn| ≤ 180°")
    return Space(tuple(tg), tuple(im), tuple(lat), tuple(pr), T, float(switch_s), float(turn_deg))


# --------------------------------------------------------------------------------------------- cases

def _steps(seconds: float, rate_hz: float) -> float:
    """``seconds`` rounded to whole filter steps."""
    return round(seconds * rate_hz) / rate_hz


def case_overrides(base: Scenario, imu: ImuChoice, latitude_deg: float, procedure: str, space: Space) -> dict:
    """The ``--set`` keys that turn ``base`` into this case (``align covariance BASE --set K=V …``
    computes the same recursion)."""
    rate = base.ins.output_rate_hz
    T = _steps(space.max_time_s, rate)
    o: dict = {"site.latitude_deg": latitude_deg, "output.record_every": 1}
    if imu.block is not None:
        o["imu"] = {"rate_hz": base.imu.rate_hz, **imu.block}
        o["filter.qd"] = "from_imu"
        o["filter.p0.from"] = "triad"
        o["filter.p0.biases"] = "from_imu"
    if procedure == "two-position":
        from insalign.physics.motion import profile_length_s

        a = base.attitude
        yaw2 = (a.yaw_deg + space.turn_deg + 180.0) % 360.0 - 180.0
        first = {"roll_deg": a.roll_deg, "pitch_deg": a.pitch_deg, "yaw_deg": a.yaw_deg,
                 "dwell_s": _steps(space.switch_s, rate)}
        second = {"roll_deg": a.roll_deg, "pitch_deg": a.pitch_deg, "yaw_deg": yaw2, "dwell_s": 1.0 / rate}
        slew = profile_length_s([first, second], base.motion.slew_rate_dps, 1.0 / rate) - first["dwell_s"] - 1 / rate
        second["dwell_s"] = _steps(T - first["dwell_s"] - slew, rate)
        if second["dwell_s"] <= 0:
            raise ConfigError(f"--switch-s {space.switch_s:g}: the slew of {space.turn_deg:g}° ends after "
                              f"--max-time-s {space.max_time_s:g}")
        o.update({"motion": {"kind": "positions", "slew_rate_dps": base.motion.slew_rate_dps,
                             "positions": [first, second]},
                  "attitude": None, "duration_s": None, "magnetometer.enabled": False})
    else:
        o.update({"motion": {"kind": "static", "slew_rate_dps": base.motion.slew_rate_dps, "positions": []},
                  "duration_s": T, "magnetometer.enabled": procedure == "magnetometer"})
    return o


def fold_scale_factors(base: Scenario, sc: Scenario, turn_deg: float) -> tuple[dict, str] | None:
    """The IMU block of a two-position case whose IMU has scale-factor errors, which the scenario
    rules allow with a turntable only as filter states (and those only with constant biases).

    The two positions differ in yaw alone, so the specific force in body axes, f_b = D_b^t (0, 0, −g),
    is the same in both and through the slew: the accelerometer scale factor adds the constant
    s_a ⊙ f_b, exactly a turn-on bias. It is folded into ``accel_bias_sigma_mg``
    (σ² = σ_∇² + (σ_s f_b)² per axis). The gyro scale factor is left out: at rest it adds
    s_g ⊙ ω_ie (≈ 10⁻⁴ of Earth rate), during the slew a heading error ≈ s_g · |turn| that the
    note quantifies. None when the IMU has no scale factors. ``sc``: the case validated as static.
    """
    im = sc.imu
    sf = [np.asarray(v or (0.0,) * 3, float) for v in (im.accel_scale_factor_ppm, im.accel_scale_factor_sigma_ppm,
                                                        im.gyro_scale_factor_ppm, im.gyro_scale_factor_sigma_ppm)]
    if not any(np.any(v != 0) for v in sf):
        return None
    plan = make_plan(sc)
    f_b = np.abs(plan.C_body_from_ned @ -plan.gravity_ned) / units.MILLI_G            # mg per unit scale factor
    block = im.model_dump(mode="json")
    block.pop("preset", None)
    mean = np.asarray(im.accel_bias_mg, float) + sf[0] * 1e-6 * f_b * np.sign(plan.C_body_from_ned @ -plan.gravity_ned)
    sigma = np.hypot(np.asarray(im.accel_bias_sigma_mg or (0.0,) * 3, float), sf[1] * 1e-6 * f_b)
    block.update({"accel_bias_mg": mean.tolist(), "accel_bias_sigma_mg": sigma.tolist(),
                  "accel_scale_factor_ppm": [0.0] * 3, "accel_scale_factor_sigma_ppm": None,
                  "gyro_scale_factor_ppm": [0.0] * 3, "gyro_scale_factor_sigma_ppm": None})
    sg = float(np.max(np.hypot(sf[2], sf[3]))) * 1e-6
    note = (f"accelerometer scale factor folded into the turn-on bias (yaw-only turn: f_b constant); gyro scale "
            f"factor left out (its slew heading error ≈ s_g·|turn| = {sg * abs(turn_deg):.2g}°, not modelled)")
    return block, note


def command_line(scenario_path: str, overrides: dict) -> str:
    """The ``align covariance`` line of a case (flow-style YAML values)."""
    parts = [f"align covariance {scenario_path}"]
    for k, v in overrides.items():
        text = yaml.safe_dump(v, default_flow_style=True, width=10_000).strip().removesuffix("...").strip()
        parts.append(f"--set '{k}={text}'" if any(c in text for c in " {[,:") else f"--set {k}={text}")
    return " ".join(parts)


def case_scenario(base: Scenario, overrides: dict, labels: dict[str, str]) -> Scenario:
    """``base`` with the overrides, validated (an error names the option that chose the value).

    Validated directly (a YAML round trip per case would cost more than its recursion); on an
    error :func:`scenario_from_dict` validates again to word the one-line message."""
    data = copy.deepcopy(_plain(base))
    for key, value in overrides.items():
        *path, last = key.split(".")
        node = data
        for k in path:
            node = node[k]
        node[last] = copy.deepcopy(value)
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        scenario_from_dict(_plain(base), overrides, source=f"scenario {base.name}", origins=labels)
        raise ConfigError(f"scenario {base.name}: {err.errors()[0]['msg']}") from None  # pragma: no cover


def _plain(base: Scenario) -> dict:
    """The validated scenario as plain data, keys as in a file."""
    return base.model_dump(mode="json", by_alias=True)


# --------------------------------------------------------------------------------------------- floors

def steady_state_sigma(plan: Plan, P: np.ndarray | None = None) -> np.ndarray:
    """σ (3,) (rad, NED) of the one-attitude equilibrium misalignment Ψ_ss of
    :func:`insalign.physics.triad.steady_state_misalignment` — ψ_N = ∇_E/g, ψ_E = −∇_N/g,
    ψ_D = ε_E/(Ω cos λ) − tan λ ∇_E/g — for the biases of P (default the plan's P(0); a later
    posterior P holds the growth of the bias σ by the filter's Q_d, which the floor follows).

    Ψ_ss is linear in [∇_b, ε_b]: its map L (3, 6) is read off the closed form column by
    column, and σ² = diag(L P_[∇ε] Lᵀ).
    """
    C_bn = plan.C_body_from_ned
    lat, g, w = plan.latitude_rad, plan.gravity_mps2, plan.earth_rate_ned_rps
    L = np.empty((3, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1.0
        L[:, j] = steady_state_misalignment(C_bn, e[:3], e[3:], g, lat, w)
    idx = np.r_[np.arange(plan.layout.n)[BIAS], np.arange(plan.layout.n)[DRIFT]]
    P_b = (plan.P0 if P is None else P)[np.ix_(idx, idx)]     # [∇_b, ε_b] (body)
    return np.sqrt(np.diag(L @ P_b @ L.T))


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
    triad_window_s: float = 0.0
    step_dt_s: float = 0.04
    #: per target name: {"step", "time_s"} or None (never within the budget)
    per_target: dict = field(default_factory=dict)
    time_s: float | None = None            #: every target met (interpolated), after the TRIAD window
    step: int | None = None                #: the step it came from (the latest of the targets')
    sigma_end: dict = field(default_factory=dict)       #: heading_deg, tilt_arcmin at the budget's end
    floor: dict | None = None               #: one-attitude floors (static): heading_deg, tilt_arcmin, terms
    reason: str = ""                        #: why never (or why the case could not be computed)
    short: str = ""                         #: the same in a few words (the table's column)
    error: str | None = None                #: the case's scenario is invalid (e.g. magnetometer blackout)
    extra: dict = field(default_factory=dict)
    rank: int | None = None
    #: decimated histories for the figure (s, rad): not in the JSON
    t_plot: np.ndarray | None = None
    heading_plot: np.ndarray | None = None
    tilt_plot: np.ndarray | None = None

    @property
    def met(self) -> bool:
        return self.time_s is not None

    def to_dict(self) -> dict:
        return {"rank": self.rank, "imu": self.imu, "latitude_deg": self.latitude_deg, "procedure": self.procedure,
                "met": self.met, "time_s": self.time_s, "step": self.step,
                "total_s": None if self.time_s is None else self.time_s + self.triad_window_s,
                "per_target": self.per_target, "sigma_end": self.sigma_end, "floor": self.floor,
                "reason": self.reason or None, "short_reason": self.short or None, "error": self.error, **self.extra,
                "overrides": self.overrides, "command": self.command}


@dataclass
class Design:
    space: Space
    scenario_name: str
    scenario_path: str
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
                       "targets": {t.name: t.value for t in s.targets},
                       "imus": [{"label": i.label, "source": i.source} for i in s.imus],
                       "latitudes_deg": list(s.latitudes_deg), "procedures": list(s.procedures),
                       "max_time_s": s.max_time_s, "switch_s": s.switch_s, "turn_deg": s.turn_deg,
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


def _reason(case: CaseResult, space: Space, plan: Plan) -> tuple[str, str]:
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
            bits.append(f"heading {end:.3g}° at {space.max_time_s:g} s, above {t.shown} (magnetometer σ "
                        f"{ex['mag_heading_sigma_deg']:g}° per sample on H = {ex['field_horizontal_nT']:.0f} nT, "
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
    case.triad_window_s = plan.n_triad * plan.imu_dt_s
    hits = []
    for tg in space.targets:
        hit = met_from(heading if tg.quantity == "heading" else tilt, tg.si, dt)
        case.per_target[tg.name] = None if hit is None else {"step": hit[0], "time_s": hit[1]}
        hits.append(hit)
    if all(h is not None for h in hits):
        case.step, case.time_s = max(hits)            # the latest step (its own interpolated time)
    case.sigma_end = {"heading_deg": float(heading[-1] / units.DEG), "tilt_arcmin": float(tilt[-1] / units.ARCMIN)}
    case.floor = _floor(plan, P_end)
    if plan.magnetometer:
        B = plan.mag_field_ned_nT
        h = float(np.hypot(B[0], B[1]))
        case.extra |= {"field_horizontal_nT": h, "field_inclination_deg": math.degrees(math.atan2(B[2], h)),
                      "mag_heading_sigma_deg": plan.scenario.magnetometer.heading_sigma_deg}
    if not case.met:
        case.reason, case.short = _reason(case, space, plan)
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


def run_design(base: Scenario, space: Space, *, scenario_path: str = "<defaults>", n_jobs: int = -1,
               progress: Callable[[int, int], None] | None = None, backend: str = "compiled") -> Design:
    """Every case of ``space`` on ``base``: scenarios validated first (a bad latitude or IMU is a
    :class:`ConfigError` before anything runs), then the recursions on ``n_jobs`` threads (the
    compiled kernel releases the GIL)."""
    planned: list[tuple[CaseResult, Plan | None]] = []
    for imu in space.imus:
        for lat in space.latitudes_deg:
            for proc in space.procedures:
                o = case_overrides(base, imu, lat, proc, space)
                origins = {"site.latitude_deg": f"--latitude-deg {lat:g}", "imu": f"--imu {imu.source}",
                           "filter.qd": f"--imu {imu.source}", "filter.p0.biases": f"--imu {imu.source}",
                           "motion": f"--procedure {proc}", "magnetometer.enabled": f"--procedure {proc}"}
                case = CaseResult(imu.label, lat, proc, o, command_line(scenario_path, o))
                try:
                    if proc == "two-position":
                        static = case_overrides(base, imu, lat, "static", space)
                        folded = fold_scale_factors(base, case_scenario(base, static, origins), space.turn_deg)
                        if folded is not None:
                            o["imu"], case.extra["note"] = folded
                            case.command = command_line(scenario_path, o)
                    sc = case_scenario(base, o, origins)
                except ConfigError as err:
                    if proc != "magnetometer":
                        raise
                    case.error = case.reason = f"{err}"        # e.g. the blackout zone: no heading to measure
                    case.short = "not computed (see the JSON)"
                    planned.append((case, None))
                    continue
                planned.append((case, make_plan(sc)))
    todo = [(c, p) for c, p in planned if p is not None]
    workers = max(1, min(os.cpu_count() or 1, len(todo) or 1) if n_jobs == -1 else int(n_jobs))
    done = len(planned) - len(todo)
    if progress:
        progress(done, len(planned))
    if todo and backend == "compiled":
        evaluate(*todo[0], space, backend)                      # compiles (or loads) the kernel once
        todo = todo[1:]
        done += 1
        if progress:
            progress(done, len(planned))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for _ in pool.map(lambda cp: evaluate(cp[0], cp[1], space, backend), todo):
            done += 1
            if progress:
                progress(done, len(planned))
    cases = [c for c, _ in planned]
    _rank(cases, space)
    any_plan = next((p for _, p in planned if p is not None), None)
    return Design(space, base.name, scenario_path, cases,
                  any_plan.step_dt_s if any_plan else 1.0 / base.ins.output_rate_hz,
                  base.ins.triad_window_s if base.ins.alignment != "given" else 0.0, base.site.latitude_deg)


def unreachable(design: Design) -> list[Target]:
    """Targets no case meets within the budget (``--strict`` refuses them)."""
    return [t for t in design.space.targets
            if not any(c.per_target.get(t.name) is not None for c in design.cases)]
