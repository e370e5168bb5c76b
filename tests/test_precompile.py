"""`align precompile` compiles every variant the shipped scenarios run, so that a first run of any
of them only loads the compiled loop from the cache (issue 38: no cold start on first use)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from insalign.engine.batch import plan_variant
from insalign.engine.precompile import shipped_variants
from insalign.io.examples import shipped
from insalign.scenario.config import load_scenario
from insalign.scenario.plan import make_plan

ROOT = Path(__file__).resolve().parents[1]
ALIGN = str(Path(sys.executable).with_name("align"))


def test_the_variants_cover_every_shipped_scenario():
    variants = shipped_variants()
    assert len(variants) >= 5                  # LKF, EKF, magnetometer, turntable, instability differ
    for rel in shipped():
        scenario = load_scenario(ROOT / "configs" / rel)
        if rel.endswith("base.yaml") or scenario.motion.kind == "poses":     # poses: align imu only
            continue
        v = plan_variant(make_plan(scenario))
        assert v in variants, rel


def test_the_variants_cover_align_calibrate_filter_on_the_shipped_sequences():
    """The filter stage of ``align calibrate --filter`` runs its own variant (the consistent EKF with
    every calibration state): it is precompiled too, whatever the log's first attitude and length."""
    from insalign.engine.calibrate_log import stage_plan

    variants = shipped_variants()
    for name in ("twelve-position", "nineteen-position"):
        s = load_scenario(ROOT / "configs" / "calibration" / f"{name}.yaml")
        for k2 in (False, True):
            plan = stage_plan(s, k2=k2, attitude_deg=(1.5, -2.0, 33.0), duration_s=1234 * 0.04)
            assert plan.layout.n >= 24 and plan_variant(plan) in variants, (name, k2)


def test_after_precompile_a_first_run_of_a_shipped_variant_only_loads_the_cache():
    r = subprocess.run([ALIGN, "precompile", "-q"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    probe = (
        "import sys\n"
        "from insalign.engine.batch import plan_variant, warm_up\n"
        "from insalign.filter.loop import advance\n"
        "from insalign.scenario.config import load_scenario\n"
        "from insalign.scenario.plan import make_plan\n"
        "for p in sys.argv[1:]:\n"
        "    plan = make_plan(load_scenario(p))\n"
        "    warm_up(plan)\n"
        "    s = advance(plan_variant(plan), 'compiled').stats\n"
        "    assert s.cache_hits and not s.cache_misses, (p, s)\n")
    cfgs = [str(ROOT / "configs" / c) for c in ("assignment/ekf-mag.yaml", "assignment/six-position.yaml",
                                                "assignment/rocking-inertial.yaml")]
    r = subprocess.run([sys.executable, "-c", probe, *cfgs], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
