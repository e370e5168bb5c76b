"""Interruption safety, resume, and determinism across backends."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import yaml

from insalign.cli import main
from insalign.config import load_scenario
from insalign.montecarlo import run_monte_carlo

SCENARIO = {"name": "rel", "duration_s": 40.0, "monte_carlo": {"runs": 30, "n_jobs": 1, "batch_size": 1, "seed": 5},
            "output": {"record_every": 10}}


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[...]) if isinstance(o, h5py.Dataset) else None)
    return out


def _assert_same(a_path, b_path):
    a, b = _datasets(a_path), _datasets(b_path)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.fixture
def cfg(tmp_path):
    p = tmp_path / "rel.yaml"
    p.write_text(yaml.safe_dump(SCENARIO))
    return p


def _interrupt(cfg, out, sig):
    """Start `align run`, wait until at least one batch is flushed to the partial file, signal it."""
    partial = out.with_name(out.name + ".partial")
    proc = subprocess.Popen([sys.executable, "-m", "insalign.cli", "run", str(cfg), "--out", str(out), "-q",
                             "--force"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while time.time() - t0 < 60 and proc.poll() is None:
        try:            # the writer flushes after every batch: peek at runs/done without locking
            with h5py.File(partial, "r", locking=False) as f:
                if f["runs/done"][...].sum() >= 2:
                    break
        except (OSError, KeyError):
            pass
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err, partial


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_keeps_finished_runs_and_resume_gives_the_uninterrupted_file(tmp_path, cfg, sig):
    out = tmp_path / "rel.h5"
    out.write_bytes(b"previous result")                 # must survive the interrupted --force run
    code, err, partial = _interrupt(cfg, out, sig)
    assert code == 130, err
    assert "--resume" in err and str(partial) in err and "Traceback" not in err
    assert out.read_bytes() == b"previous result"
    with h5py.File(partial, "r") as f:
        done = f["runs/done"][...]
        assert 0 < done.sum() < len(done)
        assert "stats" not in f                          # a partial file never looks finished
    # resume (a finished target needs --force to be replaced)
    assert main(["run", str(cfg), "--out", str(out), "--resume", "-q"]) == 2
    assert main(["run", str(cfg), "--out", str(out), "--resume", "--force", "-q"]) == 0
    assert not partial.exists()
    ref = run_monte_carlo(load_scenario(cfg), tmp_path / "ref.h5", progress=False).path
    _assert_same(ref, out)


def test_resume_refuses_another_scenario_and_a_missing_partial(tmp_path, cfg, capsys):
    out = tmp_path / "x.h5"
    assert main(["run", str(cfg), "--out", str(out), "--resume", "-q"]) == 2
    assert "no partial file" in capsys.readouterr().err
    code, _, partial = _interrupt(cfg, out, signal.SIGINT)
    assert code == 130 and partial.exists()
    before = partial.read_bytes()
    assert main(["run", str(cfg), "--out", str(out), "--resume", "--set", "filter.kind=ekf", "-q"]) == 2
    err = capsys.readouterr().err
    assert "different scenario" in err and "filter.kind" in err and err.count("\n") == 1
    assert partial.read_bytes() == before
    # a new run must not silently discard the partial file
    assert main(["run", str(cfg), "--out", str(out), "-q"]) == 2
    assert "--resume" in capsys.readouterr().err


def test_dask_local_cluster_gives_the_same_file(tmp_path, cfg):
    distributed = pytest.importorskip("dask.distributed")
    s = load_scenario(cfg)
    ref = run_monte_carlo(s, tmp_path / "loky.h5", n_jobs=2, batch_size=3, progress=False).path
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        rep = run_monte_carlo(s, tmp_path / "dask.h5", backend="dask", scheduler=cluster.scheduler_address,
                              batch_size=2, progress=False)
    _assert_same(ref, rep.path)


def test_signal_handler_is_restored(tmp_path, cfg):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    run_monte_carlo(load_scenario(cfg, {"monte_carlo.runs": 1}), tmp_path / "a.h5", progress=False)
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
    assert os.path.exists(tmp_path / "a.h5")
