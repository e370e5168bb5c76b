"""core/memo.py: a pure function's arrays kept on disk are the computed ones bit for bit, keyed by
inputs and sources; a damaged entry or an unwritable folder falls back to computing."""

from __future__ import annotations

import numpy as np

from insalign.core import memo


def _counting(values):
    calls = []

    def compute():
        calls.append(1)
        return tuple(np.array(v) for v in values)
    return compute, calls


def test_a_second_call_loads_the_same_bits_and_other_inputs_compute_anew(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    vals = ([0.1, np.pi, 1e-300], [[1.0, 2.0], [3.0, 4.0]])
    compute, calls = _counting(vals)
    a = memo.memoised("t", ("core/memo",), b"x", compute)
    b = memo.memoised("t", ("core/memo",), b"x", compute)
    assert len(calls) == 1 and all(x.tobytes() == y.tobytes() and x.shape == y.shape for x, y in zip(a, b, strict=True))
    memo.memoised("t", ("core/memo",), b"y", compute)                  # other inputs
    memo.memoised("t", ("core/memo", "core/units"), b"x", compute)    # other sources
    assert len(calls) == 3


def test_a_damaged_entry_is_computed_again_and_an_unwritable_folder_still_answers(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    compute, calls = _counting(([1.0, 2.0],))
    memo.memoised("t", ("core/memo",), b"x", compute)
    (entry,) = memo.memo_dir().glob("t-*.npz")
    entry.write_bytes(b"not a zip")
    assert memo.memoised("t", ("core/memo",), b"x", compute)[0].tolist() == [1.0, 2.0] and len(calls) == 2
    blocked = tmp_path / "file"
    blocked.write_text("")                                    # the cache root is a file: nothing can be written
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocked))
    assert memo.memoised("t", ("core/memo",), b"x", compute)[0].tolist() == [1.0, 2.0] and len(calls) == 3


PROBE = ("from insalign.core import earth\nfrom insalign.physics import inertial_frame as inf\n"
         "inf.cached_error_model(inf.C_ned_from_body_euler(0.02, -0.01, 1.0).T, 400, 0.01, "
         "earth.gravity_ned(0.6, 10.0), earth.earth_rate_ned(0.6))")


def test_the_inertial_frame_error_model_from_the_disk_is_the_computed_one(tmp_path, monkeypatch):
    """A fresh process computes and keeps the model; this one loads it: the same bits as computing."""
    import subprocess
    import sys

    from insalign.core import earth
    from insalign.physics import inertial_frame as inf

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    subprocess.run([sys.executable, "-c", PROBE], check=True, timeout=120)
    assert len(list(memo.memo_dir().glob("inertial-frame-error-model-*.npz"))) == 1
    args = (inf.C_ned_from_body_euler(0.02, -0.01, 1.0).T, 400, 0.01, earth.gravity_ned(0.6, 10.0),
            earth.earth_rate_ned(0.6))
    direct = inf.error_model(*args)
    loaded = inf.cached_error_model(*args)
    for d, a in zip(direct, loaded, strict=True):
        assert d.tobytes() == a.tobytes()
