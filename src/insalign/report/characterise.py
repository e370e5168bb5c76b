"""What ``align characterise`` writes: the table of fitted terms in engineers' units, the
scenario's ``imu:`` block, a Kalibr ``imu.yaml``, the HDF5 of the Allan deviations and the figure.

Every number comes from :mod:`insalign.analysis.allan` (SI); the units change here only, and every
field name carries its unit (``gyro_arw_deg_rthr``, ``accel_bias_instability_mg`` …). A term that
is not resolved is written as its 95 % upper bound, and said so.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from insalign import __version__
from insalign.analysis.allan import GM_PER_B, ChannelFit
from insalign.core import units
from insalign.core.files import atomic_write
from insalign.physics.imu_spec import DEG_RTHR, DPH_RTHR, GM_PEAK_TAU_RATIO, MPS2_RTHR, MPS_RTHR

#: term → (field stem, unit suffix, SI → unit factor) per sensor; the stems of the ``imu:`` keys
GYRO_UNITS = {"white": ("arw", "deg_rthr", 1 / DEG_RTHR),
              "bias_instability": ("bias_instability", "dph", 1 / units.DEG_PER_HOUR),
              "gm_sigma": ("gm_sigma", "dph", 1 / units.DEG_PER_HOUR),
              "gm_tau_s": ("bias_correlation", "s", 1.0),
              "rrw": ("rrw", "dph_rthr", 1 / DPH_RTHR),
              "quantisation": ("quantisation", "urad", 1e6),
              "ramp": ("ramp", "dph_per_h", units.HOUR / units.DEG_PER_HOUR),
              "flicker_floor": ("flicker_floor", "dph", 1 / units.DEG_PER_HOUR)}
ACCEL_UNITS = {"white": ("vrw", "mps_rthr", 1 / MPS_RTHR),
               "bias_instability": ("bias_instability", "mg", 1 / units.MILLI_G),
               "gm_sigma": ("gm_sigma", "mg", 1 / units.MILLI_G),
               "gm_tau_s": ("bias_correlation", "s", 1.0),
               "rrw": ("rrw", "mps2_rthr", 1 / MPS2_RTHR),
               "quantisation": ("quantisation", "mmps", 1e3),
               "ramp": ("ramp", "mg_per_h", units.HOUR / units.MILLI_G),
               "flicker_floor": ("flicker_floor", "mg", 1 / units.MILLI_G)}
#: the terms the ``imu:`` block carries (the simulator's model)
IMU_KEYS = ("white", "bias_instability", "gm_tau_s", "rrw")
#: display unit of the Allan deviation per sensor: (label, SI → unit)
ADEV_UNITS = {"gyro": ("deg/h", 1 / units.DEG_PER_HOUR), "accel": ("mg", 1 / units.MILLI_G)}


def sensor_of(fit: ChannelFit) -> str:
    return "gyro" if fit.channel.startswith("gyro") else "accel"


def _table(sensor: str) -> dict:
    return GYRO_UNITS if sensor == "gyro" else ACCEL_UNITS


def field_name(sensor: str, term: str) -> str:
    """``gyro_arw_deg_rthr``, ``accel_bias_correlation_s`` …: the key of a term in engineers' units."""
    stem, unit, _ = _table(sensor)[term]
    return f"{sensor}_{stem}_{unit}"


def term_rows(fits: list[ChannelFit]) -> list[dict]:
    """One row per channel × term in engineers' units: ``channel, term, field, value, low, high,
    resolved`` (an unresolved term: value = the estimate, high = its 95 % upper bound, low = 0)."""
    rows = []
    for fit in fits:
        sensor = sensor_of(fit)
        for term, t in [*fit.terms.items(), ("flicker_floor", fit.floor)]:
            k = _table(sensor)[term][2]
            rows.append({"channel": fit.channel, "term": term, "field": field_name(sensor, term),
                         "value": t.value * k, "low": t.low * k, "high": t.high * k, "resolved": bool(t.resolved)})
    return rows


def written_value(fit: ChannelFit, term: str) -> float:
    """What the ``imu:`` block gets for a term (SI): the estimate when resolved, else the 95 %
    upper bound. A Gauss–Markov term not resolved is written as the largest bump that fits under
    the measured ADEV: B the flicker floor's 95 % upper bound, its peak at the ADEV's minimum
    (τ_c = τ_min/1.893) — a GM never exceeds its peak, so it nowhere exceeds the curve; the fitted
    τ_c of an unresolved bump can be anything (a τ_c of a few samples would pose as white noise)."""
    t = fit.terms[term]
    unresolved_gm = not fit.terms["gm_sigma"].resolved
    if term == "gm_tau_s":
        return t.value if t.resolved else float(fit.taus_s[int(np.argmin(fit.adev))] / GM_PEAK_TAU_RATIO)
    if term in ("gm_sigma", "bias_instability") and unresolved_gm:
        return fit.floor.high * (GM_PER_B if term == "gm_sigma" else 1.0)
    return t.value if t.resolved else t.high


def imu_block(fits: list[ChannelFit], rate_hz: float, base: dict | None = None) -> tuple[dict, list[str]]:
    """The ``imu:`` mapping that ``align run`` accepts, and a comment line per unresolved term.

    Parameters
    ----------
    fits : list of ChannelFit
        The six channels (gyro x, y, z, accel x, y, z).
    rate_hz : float
        Sample rate of the log, Hz.
    base : dict, optional
        A scenario's ``imu`` keys (engineers' units, preset applied) whose turn-on biases and
        scale factors are kept: a static log measures neither.

    Returns
    -------
    (dict, list of str)
    """
    out = {k: v for k, v in (base or {}).items() if k != "preset" and v is not None}
    for legacy in ("gyro_noise_dph", "accel_noise_mg"):        # the densities below replace them
        out.pop(legacy, None)
    out["rate_hz"] = float(f"{rate_hz:.9g}")
    notes = []
    for sensor, chans in (("gyro", fits[0:3]), ("accel", fits[3:6])):
        for term in IMU_KEYS:
            k = _table(sensor)[term][2]
            out[field_name(sensor, term)] = [float(f"{written_value(f, term) * k:.4g}") for f in chans]
            bound = [f.channel for f in chans if not f.terms[term].resolved]
            if bound:
                notes.append(f"{field_name(sensor, term)}: {', '.join(bound)} not resolved: "
                             + ("the largest bump under the ADEV: its peak at the minimum" if term == "gm_tau_s"
                                else "the flicker floor's 95 % upper bound" if term == "bias_instability"
                                else "the 95 % upper bound"))
    return out, notes


def spec_text(fits: list[ChannelFit], rate_hz: float, source: str, base: dict | None = None) -> str:
    """The YAML of ``--spec-out``: a scenario fragment with the ``imu:`` block (and the INS rate
    that a sample rate other than 100 Hz needs); comments say what is a bound."""
    import yaml

    block, notes = imu_block(fits, rate_hz, base)
    data = {"imu": block}
    if abs(rate_hz - 100.0) > 1e-9:
        data["ins"] = {"output_rate_hz": rate_hz / 4.0}
    head = [f"# imu: block measured by align characterise {source} (insalign {__version__})",
            "# Allan deviation fit: resolved terms are estimates, the others 95 % upper bounds:"]
    head += [f"#   {n}" for n in notes] or ["#   every term resolved"]
    if base is None:
        head.append("# turn-on biases and scale factors: not measurable from one static log (align run's defaults)")
    head.append("# use it as the base of a scenario (base: this file) or paste the imu: section")
    return "\n".join(head) + "\n" + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def kalibr_text(fits: list[ChannelFit], rate_hz: float, source: str) -> str:
    """A Kalibr ``imu.yaml`` (its names and SI units, one number per sensor: the largest axis).
    The random walk is the bias diffusion √(K² + 2σ_GM²/τ_c): Kalibr models the bias as a
    random walk only, and a Gauss–Markov term diffuses at √(2σ²/τ_c) below τ_c."""
    def worst(chans, f):
        return max(f(c) for c in chans)

    def diffusion(c):
        k = written_value(c, "rrw")
        s = written_value(c, "gm_sigma")
        return math.sqrt(k * k + 2 * s * s / written_value(c, "gm_tau_s"))

    g, a = fits[0:3], fits[3:6]
    lines = [f"# Kalibr IMU noise model from align characterise {source} (insalign {__version__})",
             "# one value per sensor: the largest of the three axes; unresolved terms at their 95 % upper bound",
             "rostopic: /imu0",
             f"update_rate: {rate_hz:.6g}  # Hz",
             f"accelerometer_noise_density: {worst(a, lambda c: written_value(c, 'white')):.6g}  # m/s^2/sqrt(Hz)",
             f"accelerometer_random_walk: {worst(a, diffusion):.6g}  # m/s^3/sqrt(Hz)",
             f"gyroscope_noise_density: {worst(g, lambda c: written_value(c, 'white')):.6g}  # rad/s/sqrt(Hz)",
             f"gyroscope_random_walk: {worst(g, diffusion):.6g}  # rad/s^2/sqrt(Hz)"]
    return "\n".join(lines) + "\n"


def write_text(path: Path, text: str) -> Path:
    """``text`` to ``path`` through a temporary (never half a file under its name)."""
    with atomic_write(path) as tmp:
        Path(tmp).write_text(text)
    return path


def write_h5(path: Path, fits: list[ChannelFit], info: dict) -> Path:
    """The Allan deviations and the terms as HDF5: ``/channels/<name>/{tau_s, adev_si, adev_low_si,
    adev_high_si, edf}`` and one attribute per term field (engineers' units), ``info`` at the root."""
    import h5py

    with atomic_write(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs.update({"format": "insalign-characterisation", "format_version": 1, "insalign_version": __version__,
                        **{k: v for k, v in info.items() if v is not None}})
        rows = term_rows(fits)
        for fit in fits:
            g = f.create_group(f"channels/{fit.channel.replace(' ', '_')}")
            unit = "rad/s" if sensor_of(fit) == "gyro" else "m/s^2"
            for name, data in (("tau_s", fit.taus_s), ("adev_si", fit.adev), ("adev_low_si", fit.adev_low),
                               ("adev_high_si", fit.adev_high), ("edf", fit.edf)):
                d = g.create_dataset(name, data=data)
                d.attrs["unit"] = "s" if name == "tau_s" else ("1" if name == "edf" else unit)
            for r in rows:
                if r["channel"] == fit.channel:
                    g.attrs[r["field"]] = r["value"]
                    g.attrs[r["field"] + "_low"] = r["low"]
                    g.attrs[r["field"] + "_high"] = r["high"]
                    g.attrs[r["field"] + "_resolved"] = r["resolved"]
    return path


def figure(path: Path, fits: list[ChannelFit], title: str, datasheet=None, dpi: int = 120) -> Path:
    """ADEV per channel with its 95 % intervals, the fitted total and each fitted term as its
    asymptote, and the datasheet's curve (a :class:`~insalign.physics.imu_spec.SensorSpec`) if given."""
    from insalign.analysis.allan import TERMS  # start-up: loaded with the fits already
    from insalign.report.plots import COLORS, STYLES, new_figure, save  # start-up: matplotlib, only for --plot

    fig = new_figure(6.2)
    styles = {"white": ":", "gm": "--", "rrw": "-.", "quantisation": (0, (1, 3)), "ramp": (0, (5, 1, 1, 1))}
    labels = {"white": "white (N)", "gm": "Gauss–Markov (B, τc)", "rrw": "rate random walk (K)",
              "quantisation": "quantisation (Q)", "ramp": "rate ramp (R)"}
    for i, fit in enumerate(fits):
        ax = fig.add_subplot(2, 3, i + 1)
        unit, k = ADEV_UNITS[sensor_of(fit)]
        t = fit.taus_s
        ax.fill_between(t, fit.adev_low * k, fit.adev_high * k, color=COLORS["band"], alpha=0.25, lw=0,
                        label="95 % interval")
        ax.loglog(t, fit.adev * k, "o", ms=2.2, color=COLORS["mean"], label="measured (overlapping ADEV)")
        ax.loglog(t, np.sqrt(fit.model_avar()) * k, "-", lw=1.1, color=COLORS["post"], label="fit: total")
        for term in TERMS:
            a = fit.term_avar(term, t)
            if np.any(a > 0) and (fit.terms["gm_sigma" if term == "gm" else term].resolved):
                ax.loglog(t, np.sqrt(a) * k, ls=styles[term], lw=0.9, color=COLORS["post"], alpha=0.8,
                          label=f"fit: {labels[term]}")
        if datasheet is not None:
            ax.loglog(t, datasheet.allan_deviation(t)[:, i] * k, ls=STYLES["theory"], lw=1.0, color=COLORS["theory"],
                      label="datasheet (scenario)")
        ax.set_title(fit.channel, fontsize=9)
        ax.grid(True, which="both", lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=7)
        if i % 3 == 0:
            ax.set_ylabel(f"Allan deviation, {unit}", fontsize=8)
        if i >= 3:
            ax.set_xlabel("averaging time τ, s", fontsize=8)
    handles, names = [], []
    for ax in fig.axes:
        for h, n in zip(*ax.get_legend_handles_labels(), strict=True):
            if n not in names:
                handles.append(h)
                names.append(n)
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=7, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.subplots_adjust(left=0.1, right=0.98, top=0.91, bottom=0.19, wspace=0.35, hspace=0.35)
    fmt = path.suffix.lstrip(".").lower()
    return save(fig, path, dpi, fmt)


def summary_lines(fits: list[ChannelFit]) -> list[str]:
    """The fitted terms as text: one line per term, the channels side by side (engineers' units)."""
    out = []
    for sensor, chans in (("gyro", fits[0:3]), ("accel", fits[3:6])):
        for term in ("white", "bias_instability", "gm_tau_s", "rrw", "quantisation", "ramp", "flicker_floor"):
            k = _table(sensor)[term][2]
            cells = []
            for f in chans:
                t = f.floor if term == "flicker_floor" else f.terms[term]
                if t.resolved:
                    cells.append(f"{t.value * k:.4g} [{t.low * k:.3g}, {t.high * k:.3g}]")
                elif term == "gm_tau_s":
                    cells.append("not resolved")
                else:
                    cells.append(f"< {t.high * k:.3g}")
            out.append(f"{field_name(sensor, term):34s} " + "   ".join(f"{c:28s}" for c in cells).rstrip())
    return out


def spread_lines(sets: list[list[ChannelFit]]) -> list[str]:
    """Mean ± standard deviation over several logs of each term's estimate (engineers' units),
    the channels side by side."""
    out = []
    for sensor, sl in (("gyro", slice(0, 3)), ("accel", slice(3, 6))):
        for term in ("white", "bias_instability", "gm_tau_s", "rrw"):
            k = _table(sensor)[term][2]
            v = np.array([[f.terms[term].value * k for f in fits[sl]] for fits in sets])
            cells = [f"{m:.4g} ± {s:.2g}" for m, s in zip(v.mean(axis=0), v.std(axis=0, ddof=1), strict=True)]
            out.append(f"{field_name(sensor, term):34s} " + "   ".join(f"{c:28s}" for c in cells).rstrip())
    return out
