"""The second-order states start unbiased (issue 25): ĉ(0) = E[c], P(0)_cc = Cov(c), from the
Isserlis moments of Ψ ~ N(0, P_ψψ) (checked against draws in tests/test_consistency.py), through
the filter."""

from __future__ import annotations

import numpy as np
from scipy.stats import norm

from insalign.core.states import SECOND_ORDER
from insalign.engine.batch import run_batch
from insalign.physics.second_order import second_order_moments
from insalign.scenario.plan import make_plan

from .conftest import make_scenario


def test_filter_starts_at_the_prior_mean_and_its_errors_are_unbiased():
    """Drawn truth (1 mg, 0.01 °/h) with the second-order states and P(0) from TRIAD: x̂_c(0) = E[c]
    of each run's P(0), and the mean of e/σ over the runs at record 0 and at the end inside
    the 99 % band of N runs (2.58/√N) for every c — with a zero start c_D was at −0.92 σ and c_N
    at +0.63 σ (64 runs)."""
    n = 64
    imu = {"accel_bias_mg": 0.0, "gyro_drift_dph": 0.0, "accel_bias_sigma_mg": 1.0, "gyro_drift_sigma_dph": 0.01}
    plan = make_plan(make_scenario(imu=imu, filter={"p0": "triad", "second_order": True}, duration_s=60.0,
                                   output={"path": "unused.h5", "record_every": 50},
                                   monte_carlo={"runs": n, "n_jobs": 1}))
    res = run_batch(plan, range(n))
    c = plan.layout.slice(SECOND_ORDER)
    P0 = res.arrays["P0"]
    mean, _ = second_order_moments(P0[:, 3:6, 3:6], -plan.gravity_ned)
    est0 = res.error_post[:, 0] + res.truth[:, 0]
    # x̂ = e + x (rounding of the sum: 1e-12 of the largest c)
    np.testing.assert_allclose(est0[:, c], mean, rtol=1e-9, atol=1e-12 * np.abs(mean).max())
    band = norm.ppf(0.995) / np.sqrt(n)
    for k in (0, -1):
        zbar = (res.error_post[:, k, c] / res.sigma_post[:, k, c]).mean(axis=0)
        assert np.all(np.abs(zbar) <= band), (k, zbar)
