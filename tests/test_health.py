"""Numerical health: a run that goes non-finite is cut, named, recorded and left out of the stats."""

import h5py
import numpy as np

from insalign.engine import batch as engine
from insalign.engine import montecarlo
from insalign.engine.health import check_batch
from insalign.scenario.plan import make_plan

from .conftest import make_scenario


def test_check_batch_cuts_the_bad_run_at_its_first_bad_record():
    plan = make_plan(make_scenario(duration_s=2.0, output={"record_every": 5}))
    res = engine.run_batch(plan, np.arange(3))
    res.sigma_post[1, 4, 7] = np.nan                  # P lost positive definiteness in ∇_y
    res.error_post[2, 6, 0] = np.inf
    fails = check_batch(res, plan.record_steps, plan.step_dt_s)
    assert [(f.run, f.record, f.step) for f in fails] == [(1, 4, 20), (2, 6, 30)]
    assert "bias_y" in fails[0].message() and "run 1" in fails[0].message() and "0.8 s" in fails[0].message()
    assert np.isnan(res.error_post[1, 4:]).all() and np.isfinite(res.error_post[1, :4]).all()
    assert np.isfinite(res.error_post[0]).all()       # the healthy run is untouched


def test_a_failing_run_is_recorded_and_skipped_by_the_statistics(tmp_path, monkeypatch, capsys):
    real = engine.run_batch

    def sabotaged(plan, runs):
        res = real(plan, runs)
        for b, r in enumerate(res.runs):
            if r == 2:
                res.sigma_prior[b, 3:, 4] = -1.0      # σ² < 0 shows up as a negative/NaN σ
        return res

    monkeypatch.setattr(montecarlo, "run_batch", sabotaged)
    s = make_scenario(duration_s=2.0, monte_carlo={"runs": 4, "n_jobs": 1}, output={"record_every": 5})
    path = montecarlo.run_monte_carlo(s, tmp_path / "h.h5", progress=False).path
    err = capsys.readouterr().err
    assert err.count("warning: run 2: numerical failure at step 15") == 1 and "psi_E" in err
    with h5py.File(path) as f:
        assert list(f["runs/failed_record"][...]) == [-1, -1, 3, -1]
        assert "run 2" in f.attrs["failures"]
        assert f["stats"].attrs["n_runs"] == 3
        e = f["runs/error_post"][...]
        assert np.array_equal(f["stats/error_post_mean"][...], e[[0, 1, 3]].mean(axis=0))
