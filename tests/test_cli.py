"""Command line: bad input gets one line naming the field, exit 2, no traceback, no file touched."""

import subprocess
import sys
import textwrap

import pytest

from insalign.cli import main

GOOD = textwrap.dedent("""
    name: t
    duration_s: 2.0
    monte_carlo: {runs: 2, n_jobs: 1}
""")


def _write(tmp_path, text, name="s.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_missing_file_and_existing_result(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.yaml")]) == 2
    assert "no such file" in capsys.readouterr().err
    cfg = _write(tmp_path, GOOD)
    out = tmp_path / "r.h5"
    out.write_bytes(b"old result")
    assert main(["run", str(cfg), "--out", str(out), "-q"]) == 2
    assert "--force" in capsys.readouterr().err
    assert out.read_bytes() == b"old result"


def test_run_writes_results_and_prints_where(tmp_path, capsys):
    cfg = _write(tmp_path, GOOD)
    out = tmp_path / "r.h5"
    assert main(["run", str(cfg), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.exists() and str(out) in text
    assert "psi_D" in text and "realisation-steps/s" in text


def test_console_script_has_no_traceback_on_bad_input(tmp_path):
    cfg = _write(tmp_path, GOOD.replace("name: t", "name: t\nimu: {rate_hz: 50}"))
    r = subprocess.run([sys.executable, "-m", "insalign.cli", "run", str(cfg)], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr


def test_base_key_merges_section_by_section_and_rejects_cycles(tmp_path):
    from insalign.scenario.config import ConfigError, load_scenario

    (tmp_path / "base.yaml").write_text("name: b\nimu: {accel_bias_mg: 2.0, gyro_noise_dph: 0.0}\nduration_s: 8\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\nname: c\nimu: {accel_bias_mg: 3.0}\n")
    s = load_scenario(tmp_path / "child.yaml")
    assert s.name == "c" and s.imu.accel_bias_mg == (3.0,) * 3
    assert s.imu.gyro_noise_dph == (0.0,) * 3 and s.duration_s == 8      # inherited
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_scenario(tmp_path / "a.yaml")


def test_every_shipped_config_is_valid():
    from pathlib import Path

    from insalign.scenario.config import load_scenario

    root = Path(__file__).parents[1] / "configs"
    files = sorted(root.rglob("*.yaml"))
    assert len(files) >= 10
    for f in files:
        load_scenario(f)


def _align(*argv, cwd=None):
    from .bad_inputs import align_command

    return subprocess.run(align_command() + list(argv), capture_output=True, text=True, timeout=120, cwd=cwd,
                          stdin=subprocess.DEVNULL)


def test_debug_adds_the_traceback_anywhere_on_the_line(tmp_path):
    cfg = _write(tmp_path, GOOD)
    for argv in (["--debug", "run", str(cfg), "--n-jobs", "0"], ["run", str(cfg), "--n-jobs", "0", "--debug"]):
        r = _align(*argv, cwd=tmp_path)
        assert r.returncode == 2, r.stderr
        assert "Traceback" in r.stderr and "ConfigError" in r.stderr
        assert r.stderr.splitlines()[-1].startswith("error: --n-jobs 0: monte_carlo.n_jobs")
    r = _align("run", str(cfg), "--n-jobs", "0", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1


def test_bare_align_prints_the_help_and_one_error_line():
    r = _align()
    assert r.returncode == 2
    assert "run" in r.stdout and "summary" in r.stdout                 # the command list
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1


def test_run_options_stay_out_of_the_stored_scenario(tmp_path):
    """--n-jobs/--batch-size are checked like their keys but change no number: the file's scenario
    (what --resume compares) is the same with and without them."""
    import h5py

    cfg = _write(tmp_path, GOOD)
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    assert main(["run", str(cfg), "--out", str(a), "-q"]) == 0
    assert main(["run", str(cfg), "--out", str(b), "-q", "--n-jobs", "1", "--batch-size", "1"]) == 0
    with h5py.File(a) as fa, h5py.File(b) as fb:
        assert fa.attrs["config_yaml"] == fb.attrs["config_yaml"]


def test_library_options_follow_the_key_rules_before_any_file(tmp_path):
    from insalign.engine.montecarlo import run_monte_carlo
    from insalign.scenario.config import ConfigError, load_scenario

    s = load_scenario(_write(tmp_path, GOOD))
    for kw, field in (({"n_jobs": 0}, "monte_carlo.n_jobs"), ({"batch_size": -1}, "monte_carlo.batch_size"),
                      ({"backend": "mpi"}, "monte_carlo.backend")):
        with pytest.raises(ConfigError, match=field):
            run_monte_carlo(s, tmp_path / "x.h5", progress=False, **kw)
    assert not list(tmp_path.glob("x.h5*"))


def test_failures_are_still_announced_when_some_runs_are_healthy(tmp_path, monkeypatch, capsys):
    """Failure warnings are held only while no run is healthy (then NoUsableRuns replaces them)."""
    from insalign.engine import batch, montecarlo
    from insalign.engine.health import NoUsableRuns
    from insalign.scenario.config import scenario_from_dict

    real = batch.run_batch
    bad_runs = {1}

    def sabotaged(plan, runs):
        res = real(plan, runs)
        for b, r in enumerate(res.runs):
            if r in bad_runs:
                res.sigma_prior[b, 3:, 4] = -1.0
        return res

    monkeypatch.setattr(montecarlo, "run_batch", sabotaged)
    s = scenario_from_dict({"duration_s": 2.0, "monte_carlo": {"runs": 3, "n_jobs": 1, "batch_size": 1}})
    montecarlo.run_monte_carlo(s, tmp_path / "h.h5", progress=False)
    err = capsys.readouterr().err
    assert err.count("warning: run 1: numerical failure") == 1
    bad_runs.update({0, 2})
    target = tmp_path / "all.h5"
    target.write_bytes(b"previous")
    with pytest.raises(NoUsableRuns, match=r"all 3 runs failed numerically \(first: run 0: "):
        montecarlo.run_monte_carlo(s, target, progress=False)
    assert "warning" not in capsys.readouterr().err
    assert target.read_bytes() == b"previous" and not (tmp_path / "all.h5.partial").exists()


def test_option_overrides_name_the_option_not_the_file(tmp_path, capsys):
    cfg = _write(tmp_path, GOOD)
    assert main(["check", str(cfg), "--set", "filter.velocity_sigma_mps=1e-300"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --set filter.velocity_sigma_mps=1e-300: filter: velocity_sigma_mps"), err


def _commands() -> list[str]:
    from insalign.cli import app

    return [c.name or c.callback.__name__ for c in app.registered_commands]


def test_help_shows_no_value_type_on_flags(capsys):
    """Flags take no value: the help shows no `<bool>` (nor for --help itself); options keep theirs."""
    commands = _commands()
    assert {"run", "summary", "report", "plot", "check"} <= set(commands)
    for argv in ([], *([c] for c in commands)):
        capsys.readouterr()
        assert main([*argv, "--help"]) == 0
        out = capsys.readouterr().out
        assert "<bool>" not in out, argv
        assert "--help" in out
    capsys.readouterr()
    main(["run", "--help"])
    out = capsys.readouterr().out
    assert "<int>" in out and "--force" in out            # a valued option still says what it takes
    main(["check", "--help"])
    assert "override a key" in capsys.readouterr().out


def test_quiet_run_prints_nothing_and_one_run_is_singular(tmp_path, capsys):
    cfg = _write(tmp_path, GOOD.replace("runs: 2", "runs: 1"))
    capsys.readouterr()
    assert main(["run", str(cfg), "--out", str(tmp_path / "q.h5"), "-q"]) == 0
    printed = capsys.readouterr()
    assert printed.out == "" and printed.err == ""
    assert main(["run", str(cfg), "--out", str(tmp_path / "v.h5")]) == 0
    printed = capsys.readouterr()
    assert "1 run × " in printed.out and "1 runs" not in printed.out + printed.err
    # the file size and what sets it
    line = next(s for s in printed.out.splitlines() if s.startswith("file: "))
    assert "records per run" in line and "output.record_every" in line


def test_summary_of_the_default_file_starts_with_the_experiment_and_its_verdict(tmp_path, capsys):
    """The default scenario as it ships (fixed truth): the first lines say so, and the verdict that
    applies — the observable subspace of ψ, ∇, ε with the band of one draw — is consistent."""
    from pathlib import Path

    cfg = Path(__file__).parents[1] / "configs" / "default.yaml"
    out = tmp_path / "default.h5"
    assert main(["run", str(cfg), "--out", str(out), "-q", "--n-jobs", "1"]) == 0
    capsys.readouterr()
    assert main(["summary", str(out)]) == 0
    lines = [s for s in capsys.readouterr().out.splitlines() if s.strip()]
    assert lines[0].startswith("default: LKF, 50 runs, magnetometer off")
    assert lines[1].startswith("Experiment: fixed truth")
    verdict = next(s for s in lines[:8] if s.startswith("Verdict:"))
    assert "observable subspace of ψ, ∇, ε" in verdict and verdict.rstrip(".").endswith("consistent")
    assert any(s.startswith("Velocity: pessimistic by construction") for s in lines[:10])


def test_explain_p0_uses_the_units_of_every_other_table(tmp_path, capsys):
    cfg = _write(tmp_path, GOOD)
    capsys.readouterr()
    assert main(["run", str(cfg), "--explain-p0"]) == 0
    out = capsys.readouterr().out
    import re

    assert re.search(r"psi_N\W+[\d.]+ arcmin", out), out      # P(0) of 0.1° is 6 arcmin, as in the summary
    assert " deg " not in out


def test_quiet_silences_the_notice_of_summary_observability_and_covariance(tmp_path, monkeypatch, capsys):
    """``-q`` on the commands that show a notice past ~2 s turns the notice off (without it, it is on);
    covariance then prints nothing at all but still writes its file."""
    import contextlib

    from insalign import cli
    from insalign.core import notice

    cfg = _write(tmp_path, "name: t\nduration_s: 5.0\nmonte_carlo: {runs: 2, n_jobs: 1}\n")
    res = tmp_path / "r.h5"
    assert cli.main(["run", str(cfg), "-o", str(res), "-q"]) == 0
    asked = []

    @contextlib.contextmanager
    def spy(text, enabled=True, after_s=notice.AFTER_S):
        asked.append(enabled)
        yield

    monkeypatch.setattr(notice, "slow_notice", spy)
    cov = tmp_path / "c.h5"
    for argv in (["summary", str(res)], ["observability", str(cfg)], ["covariance", str(cfg), "-o", str(cov)]):
        for quiet in (False, True):
            asked.clear()
            extra = ["-q"] if quiet else []
            if argv[0] == "covariance" and quiet:
                extra.append("--force")
            capsys.readouterr()
            assert cli.main(argv + extra) == 0, argv
            out = capsys.readouterr()
            assert asked == [not quiet], (argv, quiet, asked)
            if argv[0] == "covariance" and quiet:
                assert out.out == "" and out.err == "" and cov.exists()
