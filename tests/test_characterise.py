"""``align characterise``: the overlapping Allan deviation is allantools', its covariance model
matches a Monte Carlo, the fit gives back the terms of simulated noise inside its own intervals
(coverage over seeds against a binomial quantile), unresolved terms are bounds that cover the
truth, and the written ``imu:`` block is one ``align run`` accepts. Full-size checks (2 h logs,
40 seeds, 24 h in bounded memory): ``scripts/characterise_check.py``."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import allantools
import h5py
import numpy as np
import pytest
import yaml
from scipy.signal import lfilter
from scipy.stats import binom, chi2

from insalign.analysis import allan as fa
from insalign.analysis.allan_covariance import phase_spectrum
from insalign.analysis.allan_profile import profile_bounds
from insalign.io import log_chunks
from insalign.io.log_chunks import StaticRecord, read_static_log
from insalign.io.logs import DataError
from insalign.physics.allan import oavar_phase, overlapping_adev, phase
from insalign.physics.imu_spec import SensorSpec, gm_allan_variance
from insalign.report import characterise as rc
from insalign.scenario.config import load_scenario

ALIGN = [str(Path(sys.executable).with_name("align"))]
#: the probability with which a statistical assertion may fail by chance
ALPHA = 1e-3


def rng(*key) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([36, *key]))


def noise(n: int, dt: float, g: np.random.Generator, white=0.0, gm_sigma=0.0, gm_tau=math.inf, rrw=0.0) -> np.ndarray:
    """One channel of rate (n,): white of density ``white`` + an AR(1) Gauss–Markov (stationary start)
    + a random walk of density ``rrw`` (SI)."""
    y = g.standard_normal(n) * white / math.sqrt(dt)
    if gm_sigma > 0:
        phi = math.exp(-dt / gm_tau)
        w = g.standard_normal(n) * gm_sigma * math.sqrt(1 - phi * phi)
        y += lfilter([1.0], [1.0, -phi], w, zi=[phi * g.standard_normal() * gm_sigma])[0]
    if rrw > 0:
        y += np.cumsum(g.standard_normal(n)) * rrw * math.sqrt(dt)
    return y


def record(channel: np.ndarray, dt: float, c: int = 3) -> StaticRecord:
    r = np.zeros((len(channel), 6))
    r[:, 5] = -9.80665
    r[:, c] += channel
    return StaticRecord.from_rates(r, dt)


def coverage_floor(k: int, p: float = 0.95) -> int:
    """Fewest of k intervals of coverage p that cover the truth, but with probability ALPHA."""
    return int(binom.ppf(ALPHA, k, p))


# --------------------------------------------------------------------------------------------- the estimator

def test_the_overlapping_adev_is_allantools_oadev():
    y = rng(1).standard_normal((5000, 2)) * [1e-3, 2.0] + [5.0, -9.8]
    taus = np.array([0.01, 0.02, 0.05, 0.1, 1.0, 4.0, 12.5])
    used, dev = overlapping_adev(y, 0.01, taus)
    for c in range(2):
        t_ref, d_ref, _, _ = allantools.oadev(y[:, c], rate=100.0, data_type="freq", taus=taus)
        np.testing.assert_allclose(used, t_ref, rtol=1e-12)
        np.testing.assert_allclose(dev[:, c], d_ref, rtol=1e-8)      # rounding: a mean of 5000 σ


def test_the_fit_uses_the_simulators_model():
    """c · basis is SensorSpec.allan_variance for the same N, σ_GM, τ_c, K."""
    taus = np.geomspace(0.01, 1e4, 40)
    spec = SensorSpec(np.full(6, 3e-5), np.full(6, 2e-6), np.full(6, 120.0), np.full(6, 4e-9), *([np.zeros(6)] * 4))
    c = np.array([3e-5**2, 2e-6**2, 4e-9**2, 0.0, 0.0])
    np.testing.assert_allclose(fa.term_basis(taus, 120.0) @ c, spec.allan_variance(taus)[:, 0], rtol=1e-12)


@pytest.mark.parametrize("kind", ["white", "rrw", "gm"])
def test_the_covariance_model_of_the_estimates_matches_a_monte_carlo(kind):
    """ρ between τ (Fisher-z band) and the long-record variance (χ² band on the sample variance)."""
    dt, n, k = 0.1, 4000, 300
    m = np.array([1, 2, 4, 16, 64])
    truth = {"white": {"white": 1.0}, "rrw": {"rrw": 1.0}, "gm": {"gm_sigma": 1.0, "gm_tau": 2.0}}[kind]
    c = np.array([truth.get("white", 0) ** 2, truth.get("gm_sigma", 0) ** 2, truth.get("rrw", 0) ** 2, 0, 0])
    g = rng(2, ["white", "rrw", "gm"].index(kind))
    est = []
    for _ in range(k):
        x = phase(noise(n, dt, g, **truth), dt)
        est.append([oavar_phase(x, int(j), dt) for j in m])
    est = np.array(est)
    rho_model, var_model = fa.correlation(m, dt, c, truth.get("gm_tau", math.inf), n)
    rho_mc = np.corrcoef(est.T)
    z = np.abs(np.arctanh(np.clip(rho_mc, -0.999, 0.999)) - np.arctanh(np.clip(rho_model, -0.999, 0.999)))
    iu = np.triu_indices(len(m), 1)
    assert np.all(z[iu] * math.sqrt(k - 3) < 4.0), (rho_mc, rho_model)
    # the estimates are χ²-like with few degrees of freedom at the largest m: a wide, two-sided band
    ratio = est.var(axis=0, ddof=1) / var_model
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


# --------------------------------------------------------------------------------------------- the fit

def test_white_and_gauss_markov_are_recovered_inside_their_intervals_over_seeds():
    """30 logs of 1 h at 10 Hz, white + a Gauss–Markov bump at 57 s: N, σ_GM (B) and τ_c each
    inside its 95 % interval at least as often as Binomial(30, 0.95) allows at ALPHA."""
    dt, n, k = 0.1, 36000, 30
    truth = {"white": 5e-4, "gm_sigma": 6e-4, "gm_tau": 30.0}
    hits = {"white": 0, "gm_sigma": 0, "gm_tau_s": 0}
    z_white = []
    for seed in range(k):
        fit = fa.characterise_channel(record(noise(n, dt, rng(3, seed), **truth), dt), 3, "accel x")
        t = fit.terms
        for key, true in (("white", truth["white"]), ("gm_sigma", truth["gm_sigma"]), ("gm_tau_s", truth["gm_tau"])):
            hits[key] += t[key].low <= true <= t[key].high
        assert t["gm_sigma"].resolved and t["white"].resolved
        s_white = math.sqrt(fit.cov[0, 0]) / (2 * t["white"].value)
        z_white.append((t["white"].value - truth["white"]) / s_white)
    floor = coverage_floor(k)
    assert all(h >= floor for h in hits.values()), (hits, floor)
    # N: its error in units of its own σ has unit variance (χ² band) and no bias
    z = np.array(z_white)
    assert abs(z.mean()) < 4.0 / math.sqrt(k)
    assert chi2.ppf(ALPHA / 2, k) < (z**2).sum() < chi2.ppf(1 - ALPHA / 2, k)


def test_an_absent_term_is_a_bound_that_covers_the_truth():
    """White noise with a random walk too small to see in 20 min: K is not resolved and its
    bound covers the truth; no Gauss–Markov bump, no ramp, no quantisation resolved."""
    dt, n, k = 0.1, 12000, 12
    covered = 0
    for seed in range(k):
        y = noise(n, dt, rng(4, seed), white=1e-3, rrw=1e-7)
        fit = fa.characterise_channel(record(y, dt), 3, "accel x")
        t = fit.terms
        assert not any(t[key].resolved for key in ("rrw", "gm_sigma", "quantisation", "ramp")), t
        covered += t["rrw"].bound >= 1e-7
    assert covered >= coverage_floor(k)


def test_the_profile_bound_is_the_sandwich_bound_where_the_chi2_surface_is_a_paraboloid():
    """One τ_c, every coefficient far from 0: Q(v) is a parabola, and the calibrated profile bound is
    v̂ + 1.645 √S_vv with S the sandwich covariance of the weighted fit under correlated Â (an
    oracle written out here); with uncorrelated Â (κ = 1) it is v̂ + 1.645 √(H⁻¹)_vv."""
    taus = np.geomspace(0.1, 1000.0, 24)
    B = fa.term_basis(taus, 30.0)
    c = np.array([2.5e-7, 4e-7, 1e-10, 0.0, 0.0])
    y = B @ c
    var = 2.0 * y**2 / np.geomspace(1e5, 30.0, len(taus))             # ν from 10⁵ down to 30
    lag = np.abs(np.subtract.outer(np.arange(len(taus)), np.arange(len(taus))))
    for C in (0.8**lag * np.sqrt(np.outer(var, var)), np.diag(var)):
        terms = np.array([True, True, True, False, False])
        got = profile_bounds(y, 1.0 / var, C, B[None], terms, [0, 1, 2])
        X = B[:, :3] / np.sqrt(var)[:, None]
        H = np.linalg.inv(X.T @ X)
        S = H @ X.T @ (C / np.sqrt(np.outer(var, var))) @ X @ H
        np.testing.assert_allclose(got, c[:3] + 1.6448536 * np.sqrt(np.diag(S)), rtol=1e-6)


def test_an_unresolved_bump_is_bounded_over_every_correlation_time():
    """12-min logs at 100 Hz of white noise and a Gauss–Markov bump with 24 correlation times in the
    record (the navigation preset's accelerometer, time scaled by 1/10): on these seeds the fitted τ_c
    fell to a fifth to two thirds of the truth and the ADEV envelope at it — the old bound — excludes
    the truth; the profile bound, with τ_c free, covers it."""
    dt, n, truth = 0.01, 72000, {"white": 3.33e-5, "gm_sigma": 1.65e-4, "gm_tau": 30.0}
    for seed in (1, 3, 10):
        fit = fa.characterise_channel(record(noise(n, dt, rng(99, seed), **truth), dt), 3, "accel x")
        gm, tau_c = fit.terms["gm_sigma"], fit.terms["gm_tau_s"].value
        envelope = math.sqrt(np.min(fit.adev_high**2 / gm_allan_variance(1.0, tau_c, fit.taus_s)))
        assert not gm.resolved and envelope < truth["gm_sigma"] and tau_c < truth["gm_tau"], (seed, tau_c)
        assert gm.bound >= truth["gm_sigma"], (seed, gm.bound / truth["gm_sigma"])


def test_quantisation_and_a_rate_ramp_are_found():
    """A dithered angle counter (white phase error, uniform over a count q: Q = q/√12) and a rate ramp R."""
    dt, n = 0.1, 72000
    g = rng(5)
    q, ramp = 2e-4, 2e-8
    x = phase(noise(n, dt, g, white=2e-5) + ramp * np.arange(n) * dt, dt)
    xq = x + g.uniform(-q / 2, q / 2, len(x))
    y = np.diff(xq) / dt
    fit = fa.characterise_channel(record(y, dt, 0), 0, "gyro x")
    t = fit.terms
    assert t["quantisation"].resolved and t["quantisation"].low <= q / math.sqrt(12) <= t["quantisation"].high
    assert t["ramp"].resolved and t["ramp"].low <= ramp <= t["ramp"].high


def test_a_turn_on_transient_is_reported_and_trimmed_away():
    dt, n = 0.1, 36000
    t = np.arange(n) * dt
    g = rng(6)
    r = np.column_stack([noise(n, dt, g, white=5e-4) for _ in range(6)])
    r[:, 3] += 5e-3 * np.exp(-t / 60.0)
    r[:, 5] -= 9.80665
    rec = StaticRecord.from_rates(r, dt)
    warnings = fa.transient_warnings(rec, fa.characterise(rec))
    assert len(warnings) == 1 and "accel x" in warnings[0] and "turn-on transient" in warnings[0], warnings
    rec = StaticRecord.from_rates(r[6000:], dt)           # 10 min trimmed: 5e-3 e^{-10} is below the noise
    assert fa.transient_warnings(rec, fa.characterise(rec), trimmed=True) == []


# --------------------------------------------------------------------------------------------- reading

def _csv(path: Path, t, w, f, header="time_s,gyro_x_rps,gyro_y_rps,gyro_z_rps,accel_x_mps2,accel_y_mps2,accel_z_mps2"):
    np.savetxt(path, np.column_stack([t, w, f]), delimiter=",", header=header, comments="", fmt="%.17g")
    return path


def _static(n: int, g, dt=0.01):
    t = np.arange(1, n + 1) * dt
    w = np.array([5e-5, 0.0, -3e-5]) + g.standard_normal((n, 3)) * 1e-4
    f = np.array([0.0, 0.0, -9.79]) + g.standard_normal((n, 3)) * 1e-3
    return t, w, f


def test_blocks_read_like_one_and_a_gap_across_a_block_boundary_is_found(tmp_path, monkeypatch):
    t, w, f = _static(5000, rng(7))
    log = _csv(tmp_path / "a.csv", t, w, f)
    whole = read_static_log(log)
    monkeypatch.setattr(log_chunks, "ROWS", 700)
    parts = read_static_log(log)
    assert len(parts.blocks) == 8 and parts.n == whole.n == 5000
    np.testing.assert_allclose(parts.mean, np.concatenate([w, f], axis=1).mean(axis=0), rtol=1e-9, atol=1e-12)
    rates = np.concatenate([w, f], axis=1)
    for r in (whole, parts):                        # float32 deviations from a float64 offset
        np.testing.assert_allclose(np.concatenate(r.blocks) + r.offset, rates, rtol=0, atol=1e-9)
    for c in range(6):                              # the Allan variance does not see the offset
        a = [oavar_phase(r.phase(c), j, r.dt_s) for r in (whole, parts) for j in (1, 10, 100)]
        np.testing.assert_allclose(a[:3], a[3:], rtol=1e-6)
    keep = np.r_[0:1400, 1410:5000]                   # 10 samples missing at the second block boundary
    _csv(tmp_path / "gap.csv", t[keep], w[keep], f[keep])
    with pytest.raises(DataError, match=r"gap in the time stamps: 0.11 s from t = 14 s \(≈ 10 samples missing"):
        read_static_log(tmp_path / "gap.csv")


def test_a_turn_and_a_tilt_are_not_at_rest(tmp_path):
    t, w, f = _static(3000, rng(8))
    w[1500:1600, 2] += math.radians(30.0)            # a 3° turn about z
    with pytest.raises(DataError, match="not at rest from t ≈ 15 s: the mean rate changed"):
        read_static_log(_csv(tmp_path / "turn.csv", t, w, f))


# --------------------------------------------------------------------------------------------- outputs

@pytest.fixture(scope="module")
def fits():
    dt, n = 0.1, 36000
    r = np.zeros((n, 6))
    for c in range(6):
        r[:, c] = noise(n, dt, rng(9, c), white=3e-5 if c < 3 else 5e-4, gm_sigma=3e-6 if c < 3 else 6e-4,
                        gm_tau=30.0)
    r[:, 5] -= 9.80665
    return fa.characterise(StaticRecord.from_rates(r, dt)), 1.0 / dt


def test_the_imu_block_is_accepted_by_align_run_and_carries_the_fit(fits, tmp_path):
    fit, rate = fits
    path = rc.write_text(tmp_path / "imu.yaml", rc.spec_text(fit, rate, "test"))
    scenario = load_scenario(path)
    assert scenario.imu.rate_hz == rate and scenario.ins.output_rate_hz == rate / 4
    block, _ = rc.imu_block(fit, rate)
    for c in range(3):
        assert scenario.imu.gyro_arw_deg_rthr[c] == pytest.approx(fit[c].terms["white"].value / rc.DEG_RTHR, rel=1e-3)
        b = fit[c + 3].terms["bias_instability"]
        assert scenario.imu.accel_bias_instability_mg[c] == pytest.approx(
            rc.written_value(fit[c + 3], "bias_instability") / 9.80665e-3, rel=1e-3)
        assert rc.written_value(fit[c + 3], "bias_instability") == (b.value if b.resolved else fit[c + 3].floor.high)
    main = tmp_path / "run.yaml"
    main.write_text("name: from-log\nbase: imu.yaml\nduration_s: 10\n")
    assert load_scenario(main).imu.gyro_bias_correlation_s == tuple(block["gyro_bias_correlation_s"])


def test_the_kalibr_file_has_kalibrs_names_and_si_units(fits):
    fit, rate = fits
    k = yaml.safe_load(rc.kalibr_text(fit, rate, "test"))
    assert set(k) == {"rostopic", "update_rate", "accelerometer_noise_density", "accelerometer_random_walk",
                      "gyroscope_noise_density", "gyroscope_random_walk"}
    assert k["gyroscope_noise_density"] == pytest.approx(max(f.terms["white"].value for f in fit[0:3]), rel=1e-5)
    gm = fit[3].terms
    assert k["accelerometer_random_walk"] >= math.sqrt(2 * gm["gm_sigma"].value ** 2 / gm["gm_tau_s"].value) * 0.999


def test_every_field_carries_its_unit(fits):
    names = {r["field"] for r in rc.term_rows(fits[0])}
    assert "gyro_arw_deg_rthr" in names and "accel_bias_instability_mg" in names and "gyro_bias_correlation_s" in names
    assert all(n.rsplit("_", 1)[-1] in ("rthr", "dph", "mg", "s", "urad", "h", "mmps") for n in names), names


# --------------------------------------------------------------------------------------------- end to end

def test_align_imu_then_align_characterise_gives_back_the_preset(tmp_path):
    """A 15-min industrial-MEMS export: the console script writes every output, N is within 5 of
    its own σ of the preset, and the imu block, simulated again, gives an N inside the first interval."""
    cfg = tmp_path / "s.yaml"
    cfg.write_text("name: char\nimu:\n  preset: industrial-mems\n")
    r = subprocess.run(ALIGN + ["imu", str(cfg), "--duration-s", "900", "--out", str(tmp_path / "log.h5"), "--csv"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    outs = {"--out": tmp_path / "char.h5", "--spec-out": tmp_path / "imu.yaml",
            "--kalibr-out": tmp_path / "kalibr.yaml", "--plot": tmp_path / "adev.png"}
    r = subprocess.run(ALIGN + ["characterise", str(tmp_path / "log.csv"), "--scenario", str(cfg),
                                *[a for k, v in outs.items() for a in (k, str(v))]],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert all(p.stat().st_size > 0 for p in outs.values())
    assert "gyro_arw_deg_rthr" in r.stdout
    with h5py.File(outs["--out"]) as f:
        g = f["channels/gyro_x"].attrs
        n, lo, hi = g["gyro_arw_deg_rthr"], g["gyro_arw_deg_rthr_low"], g["gyro_arw_deg_rthr_high"]
    sigma = (hi - lo) / (2 * 1.96)
    assert abs(n - 0.2) < 5 * sigma, (n, lo, hi)
    again = tmp_path / "again.yaml"
    again.write_text("name: again\nbase: imu.yaml\nmonte_carlo:\n  seed: 99\n")
    r = subprocess.run(ALIGN + ["imu", str(again), "--duration-s", "900", "--out", str(tmp_path / "b.h5")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(ALIGN + ["characterise", str(tmp_path / "b.h5"), "-q", "--out", str(tmp_path / "b_char.h5")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    with h5py.File(tmp_path / "b_char.h5") as f:
        n2 = f["channels/gyro_x"].attrs["gyro_arw_deg_rthr"]
    assert abs(n2 - n) < 5 * math.sqrt(2) * sigma


def test_gm_allan_variance_is_the_structure_function_of_the_covariance_model():
    """The phase spectrum the covariance uses has the fit's Allan variance: ∫ 16 sin⁴(πfm) S_x df / (2τ²)
    (from 10 samples on: at one sample the sampled AR(1) is not the interval average of the theory)."""
    dt, tau_c, m = 0.1, 5.0, np.array([10, 100, 1000])
    c = np.array([0.0, 1.0, 0.0, 0.0, 0.0])
    f = np.linspace(1e-7, 0.5, 2_000_001)
    sx = phase_spectrum(f, dt, c, tau_c)
    avar = [2 * np.trapezoid(16 * np.sin(np.pi * f * j) ** 4 * sx, f) / (2 * (j * dt) ** 2) for j in m]
    np.testing.assert_allclose(avar, gm_allan_variance(1.0, tau_c, m * dt), rtol=2e-2)


def test_several_logs_give_the_spread_of_each_estimate(fits):
    fit, _ = fits
    lines = rc.spread_lines([fit, fit])
    assert len(lines) == 8 and lines[0].startswith("gyro_arw_deg_rthr") and "± 0" in lines[0]


def test_the_constant_errors_at_a_known_site():
    """Level, a gyro bias of 1 deg/h up and an accelerometer reading 0.5 mg short of g."""
    from insalign.core import earth

    lat, h = math.radians(45.0), 100.0
    g = earth.normal_gravity(lat, h)
    up = np.array([0.0, 0.0, -1.0])                  # f = −g along body z (z down)
    omega = earth.OMEGA_IE * np.array([math.cos(lat), 0.0, 0.0]) + earth.OMEGA_IE * math.sin(lat) * up
    r = np.tile(np.r_[omega + math.radians(1.0) / 3600 * up, (g - 0.5 * 9.80665e-3) * up], (200, 1))
    got = fa.constant_errors(StaticRecord.from_rates(r, 0.01), 45.0, h)
    assert got["accel_norm_minus_g_mg"] == pytest.approx(-0.5, abs=1e-6)
    assert got["gyro_vertical_bias_dph"] == pytest.approx(1.0, abs=1e-4)
    assert got["gyro_horizontal_excess_dph"] == pytest.approx(0.0, abs=1e-4)
