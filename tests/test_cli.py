"""Command line: bad input gets one line naming the field, exit 2, no traceback, no file touched."""

import subprocess
import sys
import textwrap

import pytest
import yaml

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


def _with(**kv):
    data = yaml.safe_load(GOOD)
    for dotted, v in kv.items():
        node = data
        keys = dotted.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = v
    return yaml.safe_dump(data)


BAD = [
    ("imu:\n  rate_hz: [1, 2\n", "YAML syntax error"),
    (_with(imu__rate_hz=120), "imu.rate_hz must be 4 × ins.output_rate_hz"),
    (_with(imu__gyro_noise_dph=-0.1), "imu.gyro_noise_dph"),
    (_with(imu__accel_bias_mg=[1, 2]), "imu.accel_bias_mg"),
    (_with(site__latitude_deg=89.5), "site.latitude_deg"),
    (_with(attitude__pitch_deg=90.0), "attitude.pitch_deg"),
    (_with(monte_carlo__runs=0), "monte_carlo.runs"),
    (_with(monte_carlo__n_jobs=0), "monte_carlo.n_jobs"),
    (_with(filter__kind="ukf"), "filter.kind"),
    (_with(filter__velocity_sigma_mps="fast"), "filter.velocity_sigma_mps"),
    (_with(filter__p0__velocity_mps=0.0), "p0.velocity_mps"),
    (_with(imu__gyro_drfit_dph=0.1), "imu.gyro_drfit_dph: unknown key"),
    (_with(ins__alignment="given"), "initial_misalignment_deg is required"),
    (_with(duration_s=1.01), "duration_s must be a whole number"),
    (_with(output__record_every=0), "output.record_every"),
    (_with(format_version=2), "format_version"),
    ("- just\n- a list\n", "top level must be a mapping"),
    ("", "empty"),
]


@pytest.mark.parametrize(("text", "expected"), BAD, ids=[b[1][:30] for b in BAD])
def test_bad_scenarios_exit_2_with_one_line(tmp_path, capsys, text, expected):
    cfg = _write(tmp_path, text)
    out = tmp_path / "existing.h5"
    out.write_bytes(b"keep me")
    code = main(["run", str(cfg), "--out", str(out), "--force", "-q"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("error: "), err
    assert expected in err
    assert "Traceback" not in err
    assert out.read_bytes() == b"keep me"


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
    cfg = _write(tmp_path, _with(imu__rate_hz=50))
    r = subprocess.run([sys.executable, "-m", "insalign.cli", "run", str(cfg)], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
