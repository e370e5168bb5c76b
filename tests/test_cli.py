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
    from insalign.config import ConfigError, load_scenario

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

    from insalign.config import load_scenario

    root = Path(__file__).parents[1] / "configs"
    files = sorted(root.rglob("*.yaml"))
    assert len(files) >= 10
    for f in files:
        load_scenario(f)
