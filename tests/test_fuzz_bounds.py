"""Every accepted value is one the code can compute with: each bounded numeric key of the
scenario, found by walking the pydantic models (so a new key is fuzzed without an edit here), at
its bound and one ulp either side, alone or two at a time, on a base where that key is used (sway,
rocking, a turntable profile, the inertial-frame alignment, the magnetometer). An input is either
refused in one line (``ConfigError``) or gives a plan whose covariance recursion and one
simulated run (the reference engine: no compilation) are finite.

Hypothesis draws the cases derandomised with a fixed number of examples (CI-sized, seconds);
20 of them go through the installed console script (``align covariance``): exit 0 with finite σ
in the file, or exit 2 with one line, never a traceback."""

from __future__ import annotations

import math
import subprocess
import typing

import annotated_types as at
import h5py
import numpy as np
import pytest
import yaml
from pydantic import BaseModel

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from insalign.engine.batch import run_batch  # noqa: E402
from insalign.engine.covariance import riccati  # noqa: E402
from insalign.scenario.config import ConfigError, Scenario, scenario_from_dict  # noqa: E402
from insalign.scenario.plan import make_plan  # noqa: E402

from .bad_inputs import align_command  # noqa: E402

BASE = {"name": "fuzz", "duration_s": 1.0, "monte_carlo": {"runs": 1, "n_jobs": 1}, "output": {"record_every": 5},
        "ins": {"triad_window_s": 1.0}}
#: where a key of a section is used: the section's base (merged over BASE)
CONTEXT = {
    # TRIAD: an inertial-frame window as short as 8 s is refused for this sway (its residual motion)
    "motion.sway": {"motion": {"sway": {"roll_amplitude_deg": 2.0, "linear_amplitude_m": [0.2, 0.2, 0.1]}},
                    "ins": {"alignment": "triad"},
                    "filter": {"p0": {"from": "coarse"}}},
    "motion.disturbance": {"motion": {"disturbance": {"angular_rate_dps": 0.05}},
                           "ins": {"alignment": "inertial_frame", "coarse_window_s": 8.0}},
    "motion.positions": {"motion": {"kind": "positions", "slew_rate_dps": 90.0,
                                    "positions": [{"roll_deg": 0, "pitch_deg": 0, "yaw_deg": 0, "dwell_s": 1.0},
                                                  {"roll_deg": 0, "pitch_deg": 0, "yaw_deg": 90, "dwell_s": 1.0}]}},
    "motion.slew_rate_dps": {"motion": {"kind": "positions",
                                        "positions": [{"roll_deg": 0, "pitch_deg": 0, "yaw_deg": 0, "dwell_s": 1.0},
                                                      {"roll_deg": 0, "pitch_deg": 0, "yaw_deg": 1, "dwell_s": 1.0}]}},
    "ins.coarse_window_s": {"ins": {"alignment": "inertial_frame"}},
    "magnetometer": {"magnetometer": {"enabled": True}},
    "filter.reset_every_n": {"filter": {"kind": "ekf", "reset": "every_n"}},
}
#: keys that set the size of the job, not a number the physics computes with (their bounds are
#: checked by the bad-input catalogue), and the observability's own positions
SIZE_KEYS = ("monte_carlo.", "output.", "observability.", "duration_s", "motion.positions.dwell_s")


def _bounded_keys(model: type[BaseModel], prefix: str = ""):
    for name, f in model.model_fields.items():
        key = prefix + (f.alias or name)
        ann = f.annotation
        inner = [a for a in (ann, *typing.get_args(ann)) if isinstance(a, type) and issubclass(a, BaseModel)]
        inner += [a for x in typing.get_args(ann) for a in typing.get_args(x)
                  if isinstance(a, type) and issubclass(a, BaseModel)]
        if inner:
            yield from _bounded_keys(inner[0], key + ".")
            continue
        bounds = [m for m in f.metadata if isinstance(m, (at.Ge, at.Gt, at.Le, at.Lt))]
        if bounds and not key.startswith(SIZE_KEYS):
            yield key, bounds


def _edge_values(bounds) -> list[float]:
    """Each bound and one ulp either side (an open lower bound 0: the smallest positive doubles)."""
    out = []
    for b in bounds:
        x = float(next(v for v in (getattr(b, a, None) for a in ("ge", "gt", "le", "lt")) if v is not None))
        out += [x, math.nextafter(x, -math.inf), math.nextafter(x, math.inf)]
        if isinstance(b, at.Gt) and x == 0:
            out += [5e-324, 1e-300, 1e-12]
    return out


CASES = [(k, v) for k, b in _bounded_keys(Scenario) for v in _edge_values(b)]


def _scenario_data(edits: list[tuple[str, float]]) -> dict:
    data = yaml.safe_load(yaml.safe_dump(BASE))
    for key, _ in edits:
        for prefix, extra in CONTEXT.items():
            if key.startswith(prefix):
                _merge(data, extra)
    for key, value in edits:
        node = data
        *path, last = key.split(".")
        if path[:2] == ["motion", "positions"]:          # a key of every position
            for pos in node["motion"]["positions"]:
                pos[last] = value
            continue
        for k in path:
            node = node.setdefault(k, {})
        node[last] = int(value) if key == "filter.reset_every_n" and float(value).is_integer() else value
    if "motion" in data and data["motion"].get("kind") == "positions":
        data.pop("duration_s", None)                     # the profile sets its own length
    return data


def _merge(into: dict, extra: dict) -> None:
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


def _computes_or_refuses(data: dict) -> str:
    """'refused' (one line) or 'finite' (the plan, its Riccati σ and one reference run all finite)."""
    try:
        s = scenario_from_dict(data)
    except ConfigError as e:
        assert "\n" not in str(e), e
        return "refused"
    try:
        plan = make_plan(s)
    except ConfigError as e:                    # a plan-level rule (e.g. the window against the motion)
        assert "\n" not in str(e), e
        return "refused"
    hist = riccati(plan)
    assert np.all(np.isfinite(hist.sigma_post)), data
    res = run_batch(plan, [0], engine="reference")
    assert np.all(np.isfinite(res.error_post)) and np.all(np.isfinite(res.sigma_post)), data
    return "finite"


def test_the_walk_finds_the_keys_of_every_section():
    keys = {k for k, _ in CASES}
    for expected in ("site.latitude_deg", "ins.coarse_window_s", "motion.sway.roll_period_s",
                     "motion.disturbance.bandwidth_hz", "magnetometer.heading_sigma_deg", "imu.rate_hz"):
        assert expected in keys
    assert len(CASES) >= 60


SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(st.lists(st.sampled_from(CASES), min_size=1, max_size=2, unique_by=lambda c: c[0]))
def test_a_key_at_its_bound_is_refused_in_one_line_or_computes(edits):
    _computes_or_refuses(_scenario_data(edits))


@pytest.mark.parametrize("edit", CASES[::max(1, len(CASES) // 20)][:20], ids=lambda e: f"{e[0]}={e[1]!r}")
def test_through_the_console_script(edit, tmp_path):
    cfg = tmp_path / "s.yaml"
    cfg.write_text(yaml.safe_dump(_scenario_data([edit])))
    out = tmp_path / "c.h5"
    r = subprocess.run(align_command() + ["covariance", str(cfg), "--out", str(out), "-q"], capture_output=True,
                       text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert "Traceback" not in r.stderr
    if r.returncode == 0:
        with h5py.File(out, "r") as f:
            sig = f["stats/sigma_post_mean"][...] if "stats/sigma_post_mean" in f else f["runs/sigma_post"][...]
        assert np.all(np.isfinite(sig)), edit
    else:
        assert r.returncode == 2 and r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
