"""Scenario files: YAML → validated pydantic model, in the units engineers use.

Every numeric field carries its unit in its name (``_deg``, ``_dph`` = deg/h, ``_mg``,
``_mps``, ``_hz``, ``_s``, ``_m``, ``_nT``). Conversion to SI happens once, in
:mod:`insalign.plan`. Unknown keys are rejected (``extra="forbid"``).
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

#: Newest scenario format this version reads.
FORMAT_VERSION = 1


class ConfigError(ValueError):
    """A scenario that cannot be used; ``str(err)`` is one line naming the field and the rule."""


def _to_vec3(v):
    """Accept a scalar (same value on the three axes) or a list of three numbers.

    YAML 1.1 reads ``1e-6`` (no dot) as a string; such numeric strings are accepted as numbers.
    """
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            return v
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (float(v),) * 3
    return v


Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_to_vec3)]
NonNegVec3 = Annotated[
    tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]],
    BeforeValidator(_to_vec3),
]
PosVec3 = Annotated[
    tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]],
    BeforeValidator(_to_vec3),
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Site(_Strict):
    """Known position of the stationary vehicle (WGS-84 geodetic) and the date of the run."""

    latitude_deg: float = Field(-23.2, ge=-85.0, le=85.0,
                                description="geodetic latitude; |λ| ≤ 85° (gyrocompassing needs cos λ ≫ 0)")
    longitude_deg: float = Field(-45.86, ge=-180.0, le=360.0)
    height_m: float = Field(600.0, ge=-500.0, le=20000.0, description="height above the ellipsoid")
    date: _dt.date = Field(_dt.date(2026, 12, 1), description="date for the geomagnetic model")


class Attitude(_Strict):
    """True attitude D_b^t: body axes turned from NED by yaw, pitch, roll (3-2-1)."""

    roll_deg: float = Field(2.0, ge=-180.0, le=180.0)
    pitch_deg: float = Field(-3.0, gt=-90.0, lt=90.0)
    yaw_deg: float = Field(60.0, ge=-360.0, le=360.0)


class Imu(_Strict):
    """Inertial sensors. Noise σ is that of the white sequence added to each 100 Hz sample."""

    rate_hz: float = Field(100.0, gt=0)
    gyro_noise_dph: NonNegVec3 = (0.01, 0.01, 0.01)
    gyro_drift_dph: Vec3 = (0.01, -0.01, 0.005)
    accel_noise_mg: NonNegVec3 = (0.05, 0.05, 0.05)
    accel_bias_mg: Vec3 = (1.0, -0.5, 0.8)
    accel_bias_sigma_mg: NonNegVec3 | None = Field(
        None, description="draw each run's bias from N(accel_bias_mg, σ²) (drawn-truth mode)")
    gyro_drift_sigma_dph: NonNegVec3 | None = Field(
        None, description="draw each run's drift from N(gyro_drift_dph, σ²) (drawn-truth mode)")

    @field_validator("gyro_drift_dph", "accel_bias_mg")
    @classmethod
    def _small_enough(cls, v, info):
        # beyond 100 deg/h or 100 mg the small-misalignment error model fails within seconds
        if max(abs(x) for x in v) > 100.0:
            unit = "deg/h" if info.field_name == "gyro_drift_dph" else "mg"
            raise ValueError(f"each |value| ≤ 100 {unit} (beyond that the linear error model fails)")
        return v


class Ins(_Strict):
    """Strapdown INS and its initialisation."""

    output_rate_hz: float = Field(25.0, gt=0)
    triad_window_s: float = Field(10.0, gt=0, le=3600.0)
    alignment: Literal["triad", "given"] = "triad"
    velocity_noise_mps: float = Field(
        0.0, ge=0, le=10.0, description="σ of white noise added to the INS velocity the filter measures")
    initial_misalignment_deg: Vec3 | None = Field(
        None, description="ψ0 [N, E, D] of the computed frame; required with alignment: given")

    @model_validator(mode="after")
    def _given_needs_psi0(self):
        if self.alignment == "given" and self.initial_misalignment_deg is None:
            raise ValueError("initial_misalignment_deg is required when alignment is 'given'")
        if self.alignment == "triad" and self.initial_misalignment_deg is not None:
            raise ValueError("initial_misalignment_deg is only used with alignment: given")
        if self.initial_misalignment_deg is not None and max(map(abs, self.initial_misalignment_deg)) > 30:
            raise ValueError("initial_misalignment_deg: each component must be within ±30°")
        return self


class StateSigmas(_Strict):
    """One standard deviation per state group (scalar or per axis)."""

    velocity_mps: NonNegVec3
    misalignment_deg: NonNegVec3
    accel_bias_mg: NonNegVec3
    gyro_drift_dph: NonNegVec3


class P0Sigmas(StateSigmas):
    """√diag P(0). TRIAD leaves tilt ≈ ∇/g (1 mg → 0.06°) and heading ≈ ε_E/(Ω cos λ).

    ``from: triad`` builds the joint 12×12 P(0) from the linearised TRIAD map instead: the
    misalignment block and its cross-covariances with bias and drift follow from the bias and
    drift σ given here and the window noise; ``misalignment_deg`` is then not used.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    from_: Literal["diagonal", "triad"] = Field("diagonal", alias="from")
    velocity_mps: NonNegVec3 = (1e-3,) * 3
    misalignment_deg: NonNegVec3 = (0.1, 0.1, 0.1)
    accel_bias_mg: NonNegVec3 = (1.0,) * 3
    gyro_drift_dph: NonNegVec3 = (0.01,) * 3


class QdSigmas(StateSigmas):
    """√diag Q_d per 25 Hz step: IMU random walk over 4 samples; bias and drift nearly constant."""

    velocity_mps: NonNegVec3 = (1e-5,) * 3
    misalignment_deg: NonNegVec3 = (6e-8,) * 3
    accel_bias_mg: NonNegVec3 = (1e-6,) * 3
    gyro_drift_dph: NonNegVec3 = (1e-6,) * 3


class Filter(_Strict):
    """Kalman filter: kind, measurement noise, P(0) and Q_d (σ per 25 Hz step)."""

    kind: Literal["lkf", "ekf"] = "lkf"
    reset: Literal["every_step", "every_n"] = Field(
        "every_step", description="EKF: reset after every update, or after every n-th (reset_every_n)")
    reset_every_n: int = Field(1, ge=1, le=100_000)
    velocity_reset: Literal["zupt", "estimate"] = Field(
        "zupt", description="EKF velocity reset: zero the INS velocity (assignment) or subtract ΔV̂")
    velocity_sigma_mps: float = Field(1e-5, gt=0, description="σ of the INS-velocity measurement")
    p0: Annotated[P0Sigmas, BeforeValidator(lambda v: {"from": v} if isinstance(v, str) else v)] = P0Sigmas()
    qd: QdSigmas = QdSigmas()

    @model_validator(mode="after")
    def _reset_rules(self):
        if self.kind == "lkf" and (self.reset != "every_step" or self.reset_every_n != 1
                                   or self.velocity_reset != "zupt"):
            raise ValueError("reset, reset_every_n and velocity_reset apply only to kind: ekf (the LKF never resets)")
        if self.reset == "every_step" and self.reset_every_n != 1:
            raise ValueError("reset_every_n needs reset: every_n")
        return self

    @model_validator(mode="after")
    def _p0_positive(self):
        for group in ("velocity_mps", "misalignment_deg", "accel_bias_mg", "gyro_drift_dph"):
            if min(getattr(self.p0, group)) <= 0:
                raise ValueError(f"p0.{group}: every σ must be > 0 (P(0) must be positive definite)")
        return self


class Magnetometer(_Strict):
    """Three-axis magnetometer aiding (assignment Part 1 c)."""

    enabled: bool = False
    heading_sigma_deg: float = Field(0.1, gt=0, le=10.0,
                                     description="noise σ as an angle in the local horizontal plane")
    model: Literal["wmm"] = "wmm"
    field_ned_nT: Vec3 | None = Field(None, description="override the model's field, NED nT")


class MonteCarlo(_Strict):
    """Independent realisations: run r draws only from SeedSequence(seed).spawn(runs)[r]."""

    runs: int = Field(50, ge=1, le=1_000_000)
    seed: int = Field(2019, ge=0)
    n_jobs: int = Field(-1, description="worker processes; -1 = as many as pay for their start-up, up to all cores")
    batch_size: int | None = Field(None, ge=1, le=100_000,
                                   description="runs advanced in lock-step per task; null = auto")
    backend: Literal["loky", "dask"] = Field("loky", description="local processes, or a Dask cluster")
    scheduler: str | None = Field(None, description="Dask scheduler address, e.g. tcp://host:8786")

    @field_validator("n_jobs")
    @classmethod
    def _n_jobs(cls, v):
        if v == 0 or v < -1:
            raise ValueError("n_jobs must be ≥ 1, or -1 for all cores")
        return v


class Output(_Strict):
    path: str = "results/default.h5"
    record_every: int = Field(1, ge=1, description="store every n-th 25 Hz step (n ≥ 1)")


class Observability(_Strict):
    """``align observability``: attitudes of a multi-position analysis and the horizon of the
    degree-of-observability figure. Angles omitted in a position take the scenario's own
    ``attitude``. No positions: the scenario attitude and the same attitude turned 90° in yaw."""

    positions: list[Attitude] = Field(default_factory=list, max_length=24,
                                      description="true attitudes held in turn (piece-wise constant system)")
    horizon_s: float | None = Field(None, gt=0, le=30 * 86400.0,
                                    description="time for σ(T)/σ(0) and the position dwell; null = duration_s")


class Scenario(_Strict):
    """A complete experiment. ``duration_s`` is navigation time after the TRIAD window."""

    format_version: int = FORMAT_VERSION
    name: str = Field("default", min_length=1, max_length=80, pattern=r"^[A-Za-z0-9_.\-]+$")
    site: Site = Site()
    attitude: Attitude = Attitude()
    imu: Imu = Imu()
    ins: Ins = Ins()
    filter: Filter = Filter()
    magnetometer: Magnetometer = Magnetometer()
    duration_s: float = Field(600.0, gt=0, le=30 * 86400.0)
    monte_carlo: MonteCarlo = MonteCarlo()
    output: Output = Output()
    observability: Observability = Observability()

    @model_validator(mode="before")
    @classmethod
    def _positions_inherit_attitude(cls, data):
        """An angle left out of an observability position is the scenario attitude's angle."""
        obs = data.get("observability") if isinstance(data, dict) else None
        if isinstance(obs, dict) and isinstance(obs.get("positions"), list):
            att = data.get("attitude") if isinstance(data.get("attitude"), dict) else {}
            obs = dict(obs, positions=[{**att, **p} if isinstance(p, dict) else p for p in obs["positions"]])
            data = dict(data, observability=obs)
        return data

    @field_validator("format_version")
    @classmethod
    def _version(cls, v):
        if v > FORMAT_VERSION:
            raise ValueError(f"this scenario is format {v}; this insalign reads up to {FORMAT_VERSION} "
                             "(upgrade insalign)")
        if v < 1:
            raise ValueError("must be ≥ 1")
        return v

    @model_validator(mode="after")
    def _p0_triad_needs_triad(self):
        if self.filter.p0.from_ == "triad" and self.ins.alignment != "triad":
            raise ValueError("filter.p0.from: triad needs ins.alignment: triad (P(0) is TRIAD's error model)")
        return self

    @model_validator(mode="after")
    def _rates(self):
        ratio = self.imu.rate_hz / self.ins.output_rate_hz
        if abs(ratio - 4.0) > 1e-9:
            raise ValueError(
                f"imu.rate_hz must be 4 × ins.output_rate_hz for the 4-sample algorithm "
                f"(got {self.imu.rate_hz:g} Hz and {self.ins.output_rate_hz:g} Hz)")
        for label, value, rate in (("ins.triad_window_s", self.ins.triad_window_s, self.imu.rate_hz),
                                   ("duration_s", self.duration_s, self.ins.output_rate_hz)):
            n = value * rate
            if abs(n - round(n)) > 1e-6 * max(1.0, n):
                raise ValueError(f"{label} must be a whole number of samples at {rate:g} Hz (got {value:g} s)")
        return self

    def to_yaml(self) -> str:
        """The validated scenario as YAML (every default filled in)."""
        return yaml.safe_dump(self.model_dump(mode="json", by_alias=True), sort_keys=False)


def _format_validation_error(err: ValidationError) -> str:
    """One line: the dotted field name and the rule it breaks (first error, count of the rest)."""
    errors = err.errors()
    e = errors[0]
    names = [str(p) for p in e["loc"] if not isinstance(p, int)]
    loc = ".".join(names)
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        msg = "unknown key (check the spelling; see docs/scenario.md for the keys)"
    elif any(isinstance(p, int) for p in e["loc"]) and e["type"] in ("missing", "too_long", "too_short", "tuple_type"):
        msg = "expects one number or a list of 3 numbers [x, y, z]"
    elif any(isinstance(p, int) for p in e["loc"]):
        msg = f"each value: {msg}"
    # the other errors of the same field are the same complaint about other axes
    others = len({tuple(x["loc"][:len(e["loc"]) - 1]) for x in errors[1:]} - {tuple(e["loc"][:-1])})
    more = f" (+{others} more)" if others else ""
    return f"{loc}: {msg}{more}" if loc else f"{msg}{more}"


def _set_dotted(data: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    node = data
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{dotted}: '{k}' is not a section")
    node[keys[-1]] = value


def scenario_from_dict(data: dict, overrides: dict[str, object] | None = None, source: str = "scenario") -> Scenario:
    """Validate a scenario mapping, with optional ``{"a.b.c": value}`` overrides."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of keys to values")
    data = yaml.safe_load(yaml.safe_dump(data))  # deep copy, plain types
    for k, v in (overrides or {}).items():
        _set_dotted(data, k, v)
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{source}: {_format_validation_error(err)}") from None


def parse_override(text: str) -> tuple[str, object]:
    """``"filter.p0.misalignment_deg=[0.1,0.1,1]"`` → ``("filter.p0.misalignment_deg", [0.1, 0.1, 1])``."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected KEY=VALUE")
    key, raw = text.split("=", 1)
    try:
        return key.strip(), yaml.safe_load(raw)
    except yaml.YAMLError:
        raise ConfigError(f"--set {text}: value is not valid YAML") from None


def _read_yaml(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a YAML scenario file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot read ({err.__class__.__name__})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or "malformed YAML"
        raise ConfigError(f"{path}: YAML syntax error{where}: {problem}") from None
    if data is None:
        raise ConfigError(f"{path}: the file is empty")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of keys to values")
    return data


def _deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_scenario_data(path: str | Path, _seen: tuple = ()) -> dict:
    """The scenario mapping of a file, with ``base: other.yaml`` resolved.

    ``base`` names a scenario file (relative to the including file) whose keys this file
    overrides, section by section; bases may themselves have a base.
    """
    path = Path(path)
    if path.resolve() in _seen:
        raise ConfigError(f"{path}: base: files include each other in a cycle")
    data = _read_yaml(path)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: base: must be a file name")
    return _deep_merge(read_scenario_data(path.parent / base, (*_seen, path.resolve())), data)


def load_scenario(path: str | Path, overrides: dict[str, object] | None = None) -> Scenario:
    """Read and validate a YAML scenario file. Raises :class:`ConfigError` with a one-line message."""
    return scenario_from_dict(read_scenario_data(path), overrides, source=str(path))
