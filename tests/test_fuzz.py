"""Property test: random bytes, random mutations of a valid CSV log and of a valid scenario fed
to ``align check`` and ``align process`` never give a traceback: the command either succeeds or
says what is wrong in one line (``error: …``, exit 2).

The commands run in this process through the console script's entry point (``cli.main``, the
function the ``align`` script calls), so a few hundred inputs take seconds. The scenario given
to ``process`` has a TRIAD window longer than the log, so that no mutated log ever reaches the
filter (every case stops at reading or at the data checks, which is what is under test)."""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from insalign.cli import main  # noqa: E402

from .bad_inputs import GOOD, RATE_HEADER, _static_log  # noqa: E402

#: examples per property: CI-sized by default (seconds), fixed (derandomised); ``INSALIGN_FUZZ=600``
#: hunts longer with fresh random inputs
EXAMPLES = int(os.environ.get("INSALIGN_FUZZ", "0")) or 60
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize="INSALIGN_FUZZ" not in os.environ,
                    database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
#: a 4 s log at 100 Hz (small: each example reads it) and a TRIAD window it never fills
LOG_S = 4.0
SCENARIO = {**GOOD, "ins": {"triad_window_s": 60.0}}


def _valid_csv() -> bytes:
    t, w, f = _static_log(seconds=LOG_S)
    buf = io.BytesIO()
    np.savetxt(buf, np.column_stack([t, w, f]), delimiter=",", header=RATE_HEADER, comments="", fmt="%.17g")
    return buf.getvalue()


CSV = _valid_csv()
YAML = yaml.safe_dump(GOOD).encode()


def _align(argv: list[str]) -> tuple[int, str]:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(argv)
    return rc, err.getvalue()


def _assert_contract(rc: int, err: str, data: bytes) -> None:
    assert "Traceback" not in err, (data[:300], err)
    assert rc in (0, 2), (rc, data[:300], err)
    if rc == 2:
        assert err.startswith("error: ") and err.count("\n") == 1, (data[:300], err)
        assert len(err) < 1200, err                 # raw bytes are quoted and cut, never echoed whole


@st.composite
def mutated(draw, base: bytes) -> bytes:
    """``base`` with 1–4 edits: a byte range replaced by random bytes or text, a cut, a duplicated
    or dropped line, a number replaced by an extreme or malformed one."""
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["bytes", "text", "cut", "line", "number"]))
        i = draw(st.integers(0, max(0, len(data) - 1)))
        if kind == "bytes":
            data[i:i + draw(st.integers(0, 8))] = draw(st.binary(max_size=16))
        elif kind == "text":
            data[i:i] = draw(st.text(max_size=12)).encode("utf-8", "surrogatepass")
        elif kind == "cut":
            del data[i:]
        elif kind == "line":
            lines = bytes(data).split(b"\n")
            j = draw(st.integers(0, len(lines) - 1))
            lines.insert(j, lines[j]) if draw(st.booleans()) else lines.pop(j)
            data = bytearray(b"\n".join(lines))
        else:
            token = draw(st.sampled_from([b"nan", b"inf", b"-inf", b"1e308", b"-1e308", b"1e-320", b"0x10", b"",
                                          b"1,2", b"\"3\"", b"1e999", b"--1", b"\xc3\xa9"]))
            j = data.find(b",", i)
            if j >= 0:
                data[j + 1:j + 1] = token + b","
    return bytes(data)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fuzz")
    (d / "s.yaml").write_text(yaml.safe_dump(SCENARIO))
    return d


def _process(folder: Path, data: bytes) -> None:
    log = folder / "log.csv"
    log.write_bytes(data)
    rc, err = _align(["process", str(log), "--scenario", str(folder / "s.yaml"), "--out", str(folder / "o.h5"),
                      "--force", "-q"])
    _assert_contract(rc, err, data)
    assert rc == 2, err                              # the TRIAD window is never filled: no log is processed
    assert not (folder / "o.h5").exists() and not list(folder.glob("*.partial"))


def test_the_unmutated_inputs_reach_the_last_check(folder):
    """The base cases are good up to the TRIAD window (the mutations start from valid inputs)."""
    log = folder / "log.csv"
    log.write_bytes(CSV)
    rc, err = _align(["process", str(log), "--scenario", str(folder / "s.yaml"), "--out", str(folder / "o.h5")])
    assert rc == 2 and "the TRIAD window alone takes 60 s" in err, err
    (folder / "g.yaml").write_bytes(YAML)
    assert _align(["check", str(folder / "g.yaml")])[0] == 0


@SETTINGS
@given(data=st.binary(max_size=4096))
def test_random_bytes_as_a_log(folder, data):
    _process(folder, data)


@SETTINGS
@given(data=mutated(CSV))
def test_mutated_csv_logs(folder, data):
    _process(folder, data)


@SETTINGS
@given(data=st.one_of(st.binary(max_size=2048), mutated(YAML)))
def test_random_and_mutated_scenarios(folder, data):
    cfg = folder / "m.yaml"
    cfg.write_bytes(data)
    rc, err = _align(["check", str(cfg)])
    _assert_contract(rc, err, data)


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20), st.floats(allow_nan=True),
                     st.text(max_size=8))
_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(
    st.text(max_size=6), inner, max_size=3), max_leaves=8)
_keys = st.sampled_from(["imu", "filter", "filter.p0", "motion", "site", "ins", "monte_carlo", "output",
                         "magnetometer", "observability", "attitude", ""])


@SETTINGS
@given(section=_keys, key=st.text(min_size=1, max_size=24), value=_values,
       known=st.sampled_from(["rate_hz", "kind", "positions", "slew_rate_dps", "latitude_deg", "date", "runs",
                              "seed", "path", "record_every", "gyro_arw_deg_rthr", "preset", "qd", "from",
                              "triad_window_s", "duration_s", "name", "base"]),
       use_known=st.booleans())
def test_a_key_set_to_anything(folder, section, key, value, known, use_known):
    """One key (a known name or any text, in a section or at the top) set to any YAML value."""
    data = yaml.safe_load(YAML)
    node = data
    for part in filter(None, section.split(".")):
        node = node.setdefault(part, {}) if isinstance(node.get(part, {}), dict) else node
    node[known if use_known else key] = value
    cfg = folder / "k.yaml"
    text = yaml.safe_dump(data, allow_unicode=True).encode()
    cfg.write_bytes(text)
    rc, err = _align(["check", str(cfg)])
    _assert_contract(rc, err, text)
