"""Interruption safety, resume, and determinism across backends."""

import contextlib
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
from insalign.engine.montecarlo import run_monte_carlo
from insalign.scenario.config import load_scenario

SCENARIO = {"name": "rel", "duration_s": 600.0, "monte_carlo": {"runs": 12, "n_jobs": 1, "batch_size": 1, "seed": 5},
            "output": {"record_every": 50}}


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[...]) if isinstance(o, h5py.Dataset) else None)
    return out


def _assert_same(a_path, b_path):
    a, b = _datasets(a_path), _datasets(b_path)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k  # coordinates: strings


@pytest.fixture
def cfg(tmp_path):
    p = tmp_path / "rel.yaml"
    p.write_text(yaml.safe_dump(SCENARIO))
    return p


def _interrupt(cfg, out, sig, extra=()):
    """Start `align run`, wait until at least one batch is flushed to the partial file, signal it."""
    partial = out.with_name(out.name + ".partial")
    proc = subprocess.Popen([sys.executable, "-m", "insalign.cli", "run", str(cfg), "--out", str(out), "-q",
                             "--force", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # the run at a lower priority than this poll: on a loaded machine the poll
                            # still sees the partial file between the first runs and the last
                            preexec_fn=lambda: os.nice(10))
    t0 = time.time()
    seen = False
    # a generous wait: at nice 10 on a loaded machine the child's first runs can take minutes
    while not seen and time.time() - t0 < 600 and proc.poll() is None:
        try:            # the writer flushes after every batch: peek at runs/done without locking
            with h5py.File(partial, "r", locking=False) as f:
                seen = f["runs/done"][...].sum() >= 2
        except (OSError, KeyError):
            pass
        if not seen:
            time.sleep(0.02)
    if not seen:
        proc.kill()
        _, err = proc.communicate(timeout=60)
        pytest.fail(f"the run never showed 2 finished runs in its partial file (exit {proc.returncode}): {err[-500:]}")
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=600)         # it ends its batch first (slow at nice 10 under load)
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


def test_the_printed_resume_command_run_as_printed_finishes_the_file(tmp_path, cfg):
    """The options of the interrupted call (--runs, --set, --batch-size, --force) are in the printed
    command: run exactly as printed (align → this interpreter's console script), it gives the file
    of an uninterrupted run with the same options."""
    import shlex

    out = tmp_path / "opts.h5"
    out.write_bytes(b"previous result")
    extra = ["--runs", "24", "--set", "duration_s=30", "--set", "filter.kind=ekf", "--batch-size", "1"]
    code, err, partial = _interrupt(cfg, out, signal.SIGTERM, extra)
    assert code == 130, err
    printed = shlex.split(err.strip().split("resume with: ", 1)[1])
    assert printed[:2] == ["align", "run"] and "--resume" in printed
    r = subprocess.run([sys.executable, "-m", "insalign.cli", *printed[1:]], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert not partial.exists()
    ref = tmp_path / "ref.h5"
    assert main(["run", str(cfg), "--out", str(ref), "-q", *extra]) == 0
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


# --- through the installed console script: races, orphans, the last line, disk space -----------

def _align_popen(*argv, cwd, stderr):
    from .bad_inputs import align_command

    return subprocess.Popen(align_command() + [str(a) for a in argv], cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=stderr, stdin=subprocess.DEVNULL)


def _align(*argv, cwd):
    from .bad_inputs import align_command

    return subprocess.run(align_command() + [str(a) for a in argv], cwd=cwd, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)


def _one_error_line(r, code=2):
    assert r.returncode == code, r.stderr
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
    assert "Traceback" not in r.stderr


def test_a_second_run_to_the_same_target_is_refused_and_the_first_completes(tmp_path, cfg):
    """The second run gets one line before HDF5 opens (and would truncate) the first one's
    partial file; the first finishes; the target is a complete file at every moment."""
    out = tmp_path / "race.h5"
    out.write_bytes(b"previous result")
    partial = out.with_name(out.name + ".partial")
    with open(tmp_path / "first.err", "w") as err:
        # 30 runs × 400 s: long enough that the first is still running for all three refusals
        first = _align_popen("run", cfg, "-o", out, "--force", "-q", "--set", "duration_s=400", "--set",
                             "monte_carlo.runs=30", cwd=tmp_path, stderr=err)
        try:
            t0 = time.time()
            while not partial.exists() and time.time() - t0 < 60:
                assert first.poll() is None, (tmp_path / "first.err").read_text()
                time.sleep(0.05)
            for extra in (["--force"], ["--resume"], ["--resume", "--force"]):
                t1 = time.time()
                r = _align("run", cfg, "-o", out, "-q", "--set", "duration_s=400", "--set", "monte_carlo.runs=30",
                           *extra, cwd=tmp_path)
                _one_error_line(r)
                assert f"{out}: in use by another run (pid {first.pid})" in r.stderr
                assert time.time() - t1 < 30
                assert out.read_bytes() == b"previous result"
            assert first.wait(timeout=120) == 0, (tmp_path / "first.err").read_text()
        finally:
            if first.poll() is None:
                first.kill()
    with h5py.File(out, "r") as f:                      # complete, with every run of the first one
        assert f.attrs["runs_done"] == 30 and "stats" in f
    assert not partial.exists() and not out.with_name(out.name + ".lock").exists()


def _cmdline(p) -> str:
    """A process's command line, empty for one that is gone or a zombie (psutil raises)."""
    import psutil

    try:
        return " ".join(p.cmdline())
    except psutil.Error:
        return ""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_worker_processes_never_outlive_the_parent(tmp_path, cfg, sig):
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "w.h5"
    # stderr to a file: orphaned workers would hold a pipe open
    with open(tmp_path / "err", "w") as err:
        proc = _align_popen("run", cfg, "-o", out, "--force", "-q", "--n-jobs", "2", "--batch-size", "8",
                            "--set", "duration_s=600", "--set", "monte_carlo.runs=400", cwd=tmp_path, stderr=err)
    parent = psutil.Process(proc.pid)
    workers = []
    try:
        t0 = time.time()
        while len(workers) < 2 and time.time() - t0 < 60:
            assert proc.poll() is None, (tmp_path / "err").read_text()
            workers = [p for p in parent.children(recursive=True) if "loky" in _cmdline(p)]
            time.sleep(0.1)
        assert len(workers) >= 2
        time.sleep(0.5)                                  # the workers are busy with batches
        children = parent.children(recursive=True)
        proc.send_signal(sig)
        proc.wait(timeout=60)
        gone, alive = psutil.wait_procs(children, timeout=10)
        alive = [p for p in alive if p.status() != psutil.STATUS_ZOMBIE]
        assert not alive, [_cmdline(p)[:80] for p in alive]
    finally:
        for p in parent.children(recursive=True) if proc.poll() is None else []:
            p.kill()
        if proc.poll() is None:
            proc.kill()
        for p in workers:                                # never leave an orphan behind a failed test
            with contextlib.suppress(psutil.Error):
                p.kill()
    if sig == signal.SIGTERM:
        assert proc.returncode == 130
        assert "Traceback" not in (tmp_path / "err").read_text()


def test_the_last_line_after_resume_counts_this_call_and_the_file(tmp_path, cfg):
    out = tmp_path / "rel.h5"
    code, _, partial = _interrupt(cfg, out, signal.SIGINT)
    assert code == 130
    with h5py.File(partial, "r") as f:
        kept = int(f["runs/done"][...].sum())
    r = _align("run", cfg, "-o", out, "--resume", cwd=tmp_path)     # -q would print nothing
    assert r.returncode == 0, r.stderr
    n, steps = SCENARIO["monte_carlo"]["runs"], int(SCENARIO["duration_s"] * 25)
    line = next(s for s in r.stdout.splitlines() if s.startswith("results: "))
    now = f"{n - kept} run{'' if n - kept == 1 else 's'}"
    assert f"({now} × {steps} steps computed now, {n} runs in the file, " in line, line
    wall, rate = (float(x.replace(",", "")) for x in
                  (line.split(" s, ")[0].split(", ")[-1], line.split(" realisation-steps/s")[0].split(", ")[-1]))
    assert rate == pytest.approx((n - kept) * steps / wall, rel=0.1), line


def test_a_file_too_large_for_the_disk_is_refused_before_any_computation(tmp_path, cfg):
    out = tmp_path / "big.h5"
    out.write_bytes(b"previous result")
    t0 = time.time()
    r = _align("run", cfg, "-o", out, "--force", "--set", "monte_carlo.runs=1000000", "--set", "duration_s=86400",
               "--set", "output.record_every=1", cwd=tmp_path)
    _one_error_line(r)
    assert "the results file would take about" in r.stderr and "--yes" in r.stderr
    assert time.time() - t0 < 30
    assert out.read_bytes() == b"previous result" and sorted(p.name for p in tmp_path.iterdir()) == ["big.h5",
                                                                                                   "rel.yaml"]


def test_yes_skips_the_disk_space_check(tmp_path, cfg, monkeypatch):
    from insalign.engine import montecarlo
    from insalign.io.store import NoSpace

    monkeypatch.setattr(montecarlo, "free_bytes", lambda path: 1000)
    s = load_scenario(cfg, {"monte_carlo.runs": 2})
    with pytest.raises(NoSpace, match=r"1\.0 kB are free there"):
        run_monte_carlo(s, tmp_path / "a.h5", progress=False)
    assert not list(tmp_path.glob("a.h5*"))
    assert run_monte_carlo(s, tmp_path / "a.h5", progress=False, check_space=False).path.exists()
