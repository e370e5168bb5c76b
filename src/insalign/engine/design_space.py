"""``align design``'s inputs: targets, IMUs, latitudes, procedures (the search space, validated
from the option texts) and the scenario of each case (the base scenario with the IMU, latitude
and procedure put in). The search itself is :mod:`insalign.engine.design`."""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from pydantic import ValidationError

from insalign.core import earth, units
from insalign.core.rotations import C_ned_from_body_euler
from insalign.physics.imu_spec import PRESET_NAMES
from insalign.scenario.config import ConfigError, Scenario, read_scenario_data, scenario_from_dict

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
class Variant:
    """A procedure as searched: two-position once per switch time."""

    procedure: str
    switch_s: float | None = None
    label: str = ""


@dataclass(frozen=True)
class Space:
    """The search: targets, IMUs, latitudes (deg), procedures, time budget and two-position timing
    (one or more times in the first position, ``switch_s``)."""

    targets: tuple[Target, ...]
    imus: tuple[ImuChoice, ...]
    latitudes_deg: tuple[float, ...]
    procedures: tuple[str, ...]
    max_time_s: float
    switch_s: tuple[float, ...] = (60.0,)
    turn_deg: float = 90.0

    @property
    def variants(self) -> tuple[Variant, ...]:
        """The procedures with each two-position switch time (labelled ``two-position 30 s`` when
        there are several)."""
        out = []
        for p in self.procedures:
            if p != "two-position":
                out.append(Variant(p, None, p))
                continue
            for sw in self.switch_s:
                out.append(Variant(p, sw, p if len(self.switch_s) == 1 else f"{p} {sw:g} s"))
        return tuple(out)

    @property
    def n_cases(self) -> int:
        return len(self.imus) * len(self.latitudes_deg) * len(self.variants)


def make_space(base: Scenario, *, targets: Sequence[str], imus: Sequence[str] = (), latitudes: Sequence[str] = (),
               procedures: Sequence[str] = (), max_time_s: float | None = None,
               switch_s: Sequence[str] | float = (60.0,), turn_deg: float = 90.0) -> Space:
    """The validated search space from option texts; defaults from the scenario (its IMU, its
    latitude, ``static``, its ``duration_s``)."""
    mo = base.motion
    if mo.base_moves or any(mo.lever_arm_m):
        # the procedures are still-base ones (static, a turn, a magnetometer): a case would drop
        # the sway, the rocking and the lever arm, and promise a σ the moving base does not reach
        keys = [k for k, on in (("motion.sway", mo.sway is not None),
                                ("motion.disturbance", mo.disturbance is not None),
                                ("motion.lever_arm_m", any(mo.lever_arm_m))) if on]
        raise ConfigError(f"{', '.join(keys)}: align design evaluates procedures on a still base and would drop "
                          "the base motion; for this scenario's σ over time use align covariance (it follows the "
                          "sway), or design without the motion keys")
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
    if round(T * base.ins.output_rate_hz) < 1:
        raise ConfigError(f"--max-time-s {T:g}: shorter than one filter step ({1 / base.ins.output_rate_hz:g} s)")
    texts = [str(switch_s)] if isinstance(switch_s, (int, float)) else [str(v) for v in switch_s]
    sw = []
    for text in split_list(texts, "--switch-s"):
        try:
            v = float(text)
        except ValueError:
            raise ConfigError(f"--switch-s {text}: not a number") from None
        if "two-position" in pr and not (math.isfinite(v) and 0 < v < T):
            raise ConfigError(f"--switch-s {text}: the first position must end inside the budget "
                              f"(0 < switch < --max-time-s {T:g})")
        sw.append(v)
    if "two-position" in pr and not (0 < abs(turn_deg) <= 180):
        raise ConfigError(f"--turn-deg {turn_deg:g}: expects 0 < |turn| ≤ 180°")
    return Space(tuple(tg), tuple(im), tuple(lat), tuple(pr), T, tuple(sw), float(turn_deg))


# --------------------------------------------------------------------------------------------- cases

def _steps(seconds: float, rate_hz: float) -> float:
    """``seconds`` rounded to whole filter steps."""
    return round(seconds * rate_hz) / rate_hz


def case_overrides(base: Scenario, imu: ImuChoice, latitude_deg: float, procedure: str, space: Space,
                   switch_s: float | None = None) -> dict:
    """The ``--set`` keys that turn ``base`` into this case (``align covariance BASE --set K=V …``
    computes the same recursion); ``switch_s``: two-position's time in the first position
    (default the first of the space's)."""
    rate = base.ins.output_rate_hz
    T = _steps(space.max_time_s, rate)
    o: dict = {"site.latitude_deg": latitude_deg, "output.record_every": 1}
    if imu.block is not None:
        o["imu"] = {"rate_hz": base.imu.rate_hz, **imu.block}
        o["filter.qd"] = "from_imu"
        o["filter.p0.from"] = "triad"
        o["filter.p0.biases"] = "from_imu"
    if procedure == "two-position":
        from insalign.physics.motion import profile_length_s  # start-up: numba (0.25 s), only with two positions

        a = base.attitude
        yaw2 = (a.yaw_deg + space.turn_deg + 180.0) % 360.0 - 180.0
        first = {"roll_deg": a.roll_deg, "pitch_deg": a.pitch_deg, "yaw_deg": a.yaw_deg,
                 "dwell_s": _steps(space.switch_s[0] if switch_s is None else switch_s, rate)}
        second = {"roll_deg": a.roll_deg, "pitch_deg": a.pitch_deg, "yaw_deg": yaw2, "dwell_s": 1.0 / rate}
        slew = profile_length_s([first, second], base.motion.slew_rate_dps, 1.0 / rate) - first["dwell_s"] - 1 / rate
        second["dwell_s"] = _steps(T - first["dwell_s"] - slew, rate)
        if second["dwell_s"] <= 0:
            raise ConfigError(f"--switch-s {first['dwell_s']:g}: the slew of {space.turn_deg:g}° ends after "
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
    a = sc.attitude
    C_nb = C_ned_from_body_euler(a.roll_deg * units.DEG, a.pitch_deg * units.DEG, a.yaw_deg * units.DEG)
    f_b = C_nb.T @ -earth.gravity_ned(sc.site.latitude_deg * units.DEG, sc.site.height_m) / units.MILLI_G   # mg
    block = im.model_dump(mode="json")
    block.pop("preset", None)
    mean = np.asarray(im.accel_bias_mg, float) + sf[0] * 1e-6 * f_b
    sigma = np.hypot(np.asarray(im.accel_bias_sigma_mg or (0.0,) * 3, float), sf[1] * 1e-6 * np.abs(f_b))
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
