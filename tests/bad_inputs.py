"""The catalogue of bad inputs: each gets exit 2, one line naming the field or file, no traceback,
and leaves every existing file untouched. ``scripts/bad_inputs_table.py`` renders it into
``docs/bad-inputs.md``; ``tests/test_bad_inputs.py`` runs every row."""

from __future__ import annotations

import textwrap

import h5py
import numpy as np
import yaml

GOOD = {"name": "t", "duration_s": 2.0, "monte_carlo": {"runs": 2, "n_jobs": 1}}


def scenario(**dotted) -> str:
    """GOOD with ``a__b__c=value`` overrides, as YAML text."""
    data = yaml.safe_load(yaml.safe_dump(GOOD))
    for key, v in dotted.items():
        node = data
        *path, last = key.split("__")
        for k in path:
            node = node.setdefault(k, {})
        node[last] = v
    return yaml.safe_dump(data)


def _h5_other(path):
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)


def _h5_newer(path):
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "insalign-results"
        f.attrs["format_version"] = 99


def _truncated(path):
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "insalign-results"
        f["x"] = np.zeros(10000)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


# (id, description, scenario YAML text or None, results-file maker or None, argv template, expected)
# argv placeholders: {cfg} scenario file, {out} an existing results file, {res} the bad results file
CASES = [
    (
        "yaml-syntax",
        "malformed YAML",
        "imu:\n  rate_hz: [1, 2\n",
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "YAML syntax error",
    ),
    ("empty", "empty scenario file", "", None, ["run", "{cfg}", "-o", "{out}", "--force"], "empty"),
    (
        "not-mapping",
        "top level is a list",
        "- a\n- b\n",
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "top level must be a mapping",
    ),
    (
        "unknown-key",
        "misspelt key",
        scenario(imu__gyro_drfit_dph=0.1),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "imu.gyro_drfit_dph: unknown key",
    ),
    (
        "wrong-type",
        "text where a number is expected",
        scenario(filter__velocity_sigma_mps="fast"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "filter.velocity_sigma_mps",
    ),
    (
        "vector-length",
        "two values for a 3-vector",
        scenario(imu__accel_bias_mg=[1, 2]),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "imu.accel_bias_mg",
    ),
    (
        "negative-noise",
        "negative noise σ",
        scenario(imu__gyro_noise_dph=-0.1),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "imu.gyro_noise_dph",
    ),
    (
        "rates",
        "IMU rate not 4 × output rate",
        scenario(imu__rate_hz=120),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "imu.rate_hz must be 4 × ins.output_rate_hz",
    ),
    (
        "latitude",
        "latitude too close to a pole",
        scenario(site__latitude_deg=89.5),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "site.latitude_deg",
    ),
    (
        "pitch",
        "pitch of 90°",
        scenario(attitude__pitch_deg=90.0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "attitude.pitch_deg",
    ),
    (
        "runs",
        "zero runs",
        scenario(monte_carlo__runs=0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "monte_carlo.runs",
    ),
    (
        "n-jobs",
        "n_jobs = 0",
        scenario(monte_carlo__n_jobs=0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "monte_carlo.n_jobs",
    ),
    (
        "filter-kind",
        "unknown filter kind",
        scenario(filter__kind="ukf"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "filter.kind",
    ),
    (
        "p0-zero",
        "zero σ in P(0)",
        scenario(filter__p0__velocity_mps=0.0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "p0.velocity_mps",
    ),
    (
        "given-no-psi",
        "alignment: given without ψ0",
        scenario(ins__alignment="given"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "initial_misalignment_deg is required",
    ),
    (
        "duration",
        "duration not a whole number of steps",
        scenario(duration_s=1.01),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "duration_s must be a whole number",
    ),
    (
        "record-every",
        "record_every = 0",
        scenario(output__record_every=0),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "output.record_every",
    ),
    (
        "format-version",
        "scenario from a newer format",
        scenario(format_version=2),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "format_version",
    ),
    (
        "lkf-reset",
        "EKF reset options on an LKF",
        scenario(filter__reset="every_n", filter__reset_every_n=5),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "apply only to kind: ekf",
    ),
    (
        "mag-date",
        "date outside the geomagnetic model",
        scenario(magnetometer__enabled=True, site__date="2035-06-01"),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force"],
        "outside",
    ),
    (
        "missing-config",
        "scenario file does not exist",
        None,
        None,
        ["run", "{cfg}.nope", "-o", "{out}", "--force"],
        "no such file",
    ),
    (
        "config-dir",
        "scenario path is a directory",
        None,
        None,
        ["run", "{dir}", "-o", "{out}", "--force"],
        "is a directory",
    ),
    ("out-exists", "results file exists, no --force", scenario(), None, ["run", "{cfg}", "-o", "{out}"], "--force"),
    (
        "out-parent-file",
        "output directory is a file",
        scenario(),
        None,
        ["run", "{cfg}", "-o", "{out}/x.h5"],
        "is not a directory",
    ),
    (
        "bad-set",
        "--set without '='",
        scenario(),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force", "--set", "runs"],
        "expected KEY=VALUE",
    ),
    (
        "bad-backend",
        "unknown backend",
        scenario(),
        None,
        ["run", "{cfg}", "-o", "{out}", "--force", "--backend", "mpi"],
        "--backend",
    ),
    ("summary-missing", "results file does not exist", None, None, ["summary", "{res}.nope"], "no such file"),
    (
        "summary-not-hdf5",
        "results file is not HDF5",
        None,
        lambda p: p.write_text("hello"),
        ["summary", "{res}"],
        "not an HDF5 file",
    ),
    (
        "summary-other-h5",
        "HDF5 file from another program",
        None,
        _h5_other,
        ["summary", "{res}"],
        "not an insalign results file",
    ),
    ("summary-truncated", "truncated results file", None, _truncated, ["summary", "{res}"], "{res}"),
    ("summary-newer", "results from a newer format", None, _h5_newer, ["summary", "{res}"], "newer"),
    (
        "plot-other-h5",
        "plot of a non-insalign file",
        None,
        _h5_other,
        ["plot", "{res}", "--out", "{dir}"],
        "not an insalign results file",
    ),
]


def materialise(case, tmp_path):
    """Write the case's files under tmp_path; return (argv, expected, files that must not change)."""
    cid, _, text, maker, argv, expected = case
    cfg = tmp_path / f"{cid}.yaml"
    if text is not None:
        cfg.write_text(text)
    out = tmp_path / "existing.h5"
    out.write_bytes(b"an existing result")
    res = tmp_path / "results.h5"
    if maker is not None:
        maker(res)
    d = tmp_path / "adir"
    d.mkdir(exist_ok=True)
    fill = {"cfg": str(cfg), "out": str(out), "res": str(res), "dir": str(d)}
    argv = [a.format(**fill) for a in argv]
    protected = [p for p in (out, res, cfg) if p.exists()]
    return argv, expected.format(**fill), protected


__all__ = ["CASES", "materialise", "scenario", "GOOD", "textwrap"]
