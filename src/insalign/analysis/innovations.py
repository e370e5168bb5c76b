"""The innovations of a recorded log (``mode = "recorded"``): the χ² test of the normalised
innovations over the whole log (:func:`innovation_test`) and the final estimates of a results
file with that test and the spans where the vehicle moved (:func:`recorded_summary`; printed by
:func:`insalign.report.recorded_text.print_recorded_summary`).
"""

from __future__ import annotations

import math

import numpy as np

from insalign.core import units
from insalign.core.moved import moved_spans, normalised_innovations
from insalign.core.states import layout_from_names
from insalign.io.logs import MODE


def innovation_test(innovation: np.ndarray, innovation_sigma: np.ndarray, level: float = 0.95) -> dict:
    """The χ² test of the normalised innovations over the whole log: under the filter's model
    the ``(ν_i/σ_i)²`` of every record after 0 and component are independent χ²(1) (the
    innovations of an optimal filter are white), so their sum is χ²(K m). Returns the mean of
    ``(ν/σ)²`` with its two-sided ``level`` band, per-component mean and RMS of ν/σ, and the verdict."""
    z = normalised_innovations(innovation, innovation_sigma)[1:]
    z = z[np.all(np.isfinite(z), axis=1)]
    dof = z.size
    mean_sq = float(np.mean(z**2)) if dof else math.nan
    a = (1.0 - level) / 2.0
    from scipy.stats import chi2  # here, not at the top: scipy.stats adds ≈ 0.5 s to every command's start

    lo, hi = (float(chi2.ppf(a, dof) / dof), float(chi2.ppf(1 - a, dof) / dof)) if dof else (math.nan, math.nan)
    verdict = ("consistent" if lo <= mean_sq <= hi else "too large (the data do not fit the model: noise above "
               "the spec, or motion)" if mean_sq > hi else
               "too small (S is pessimistic: R = filter.velocity_sigma_mps² or Q_d larger than the data need)")
    return {"records": int(z.shape[0]), "dof": int(dof), "mean_nis": mean_sq, "band": [lo, hi], "level": level,
            "mean": z.mean(axis=0).tolist() if dof else [], "rms": np.sqrt((z**2).mean(axis=0)).tolist() if dof else [],
            "verdict": verdict}


def recorded_summary(f) -> dict:
    """The final estimates of a ``mode = "recorded"`` file (SI and engineer units), the innovation
    test and the moved spans; with a truth also the final errors."""
    layout = layout_from_names(f.attrs["state_names"])
    r = f["runs"]
    t = f["time_s"][...]
    att, att_sig = r["attitude_post"][0, -1], r["attitude_sigma_post"][0, -1]
    est, sig = r["estimate_post"][0, -1], r["sigma_post"][0, -1]
    out = {"mode": MODE, "name": str(f.attrs["name"]), "filter_kind": str(f.attrs["filter_kind"]),
           "input": str(f.attrs.get("input_path", "")), "time_s": float(t[-1])}
    heading = float(np.degrees(att[2]) % 360.0)
    out["attitude"] = {k: {"value_deg": v, "sigma_deg": float(np.degrees(s)), "sigma_arcmin": float(s / units.ARCMIN)}
                       for k, v, s in (("roll", float(np.degrees(att[0])), att_sig[0]),
                                       ("pitch", float(np.degrees(att[1])), att_sig[1]),
                                       ("heading", heading, att_sig[2]))}
    out["states"] = []
    for g in layout.groups:
        for i in range(layout.n)[layout.slice(g)]:
            row = {"state": layout.names[i], "label": layout.labels[i], "estimate_si": float(est[i]),
                   "sigma_si": float(sig[i]), "unit": g.display_unit, "factor": g.display_factor}
            if "error_post" in r:
                row["error_si"] = float(r["error_post"][0, -1, i])
            out["states"].append(row)
    out["innovations"] = innovation_test(r["innovation"][0], r["innovation_sigma"][0])
    # how far the printed σ can be trusted (engine.process: 'consistent', 'R from the record' or
    # 'inconsistent'); files written before it say nothing: judged by the innovation test alone
    trust = str(f.attrs.get("attitude_trust", "consistent"))
    if trust == "consistent" and out["innovations"]["mean_nis"] > out["innovations"]["band"][1]:
        trust = "inconsistent"
    out["attitude_trust"] = trust
    off = float(f.attrs.get("log_time_offset_s", 0.0))      # moved spans in the log's time stamps
    out["moved"] = [{"t0_s": a + off, "t1_s": b + off, "chi2_per_dof": c, "bound_per_dof": d}
                    for a, b, c, d in moved_spans(t, r["innovation"][0], r["innovation_sigma"][0])]
    if "true_roll_deg" in f.attrs:
        true = np.array([f.attrs["true_roll_deg"], f.attrs["true_pitch_deg"], f.attrs["true_yaw_deg"]]) * units.DEG
        err = (att - true + np.pi) % (2 * np.pi) - np.pi
        for k, e in zip(("roll", "pitch", "heading"), err, strict=True):
            out["attitude"][k]["error_arcmin"] = float(e / units.ARCMIN)
    return out
