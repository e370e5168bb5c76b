"""SIGINT and SIGTERM at random moments of ``run``, ``imu``, ``process``, ``covariance`` and
``report``, through the installed console script: an interrupted command never exits 0, leaves
nothing half-written under a final name and no ``.partial``/``.lock``/``.tmp`` behind (but the
partial results file ``align run`` says it kept for ``--resume``), and says so in one line.

The moments are drawn from one seeded stream; each command is started fresh in its own folder."""

from __future__ import annotations

import random
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import pytest
import yaml

from .bad_inputs import GOOD, _good_results, _log_good, align_command

#: interrupts per command (5 commands, run twice): 36, of which ≥ 30 land before the command ends
REPEATS = 6
#: a command is signalled this many seconds after its start, uniformly (after the interpreter
#: has started: a signal before the console script's handler is Python's own business)
WINDOW_S = {"run": (0.5, 2.0), "imu": (0.5, 1.5), "process": (0.5, 2.0), "covariance": (0.5, 1.2),
            "report": (0.5, 2.0), "run-resume": (1.2, 2.0)}
LEFTOVER = ("*.partial", "*.lock", "*.tmp")


def _argv(kind: str) -> tuple[list[str], list[str]]:
    """The command line of a kind and the final outputs it would write (relative to its folder)."""
    if kind in ("run", "run-resume"):
        return ["run", "s.yaml", "-o", "r.h5", "--runs", "48", "--force", "-q"], ["r.h5"]
    if kind == "imu":
        return (["imu", "s.yaml", "--duration-s", "3000", "--out", "i.h5", "--csv", "--allan", "i.png"],
                ["i.h5", "i.csv", "i.png"])
    if kind == "process":
        return ["process", "log.csv", "--scenario", "s.yaml", "--out", "p.h5", "-q"], ["p.h5"]
    if kind == "covariance":
        return ["covariance", "s.yaml", "--out", "c.h5"], ["c.h5"]
    return ["report", "res", "-q", "--dpi", "40"], ["res/report.md", "res/report.html", "res/values.json"]


def _prepare(folder: Path, kind: str) -> None:
    folder.mkdir()
    (folder / "s.yaml").write_text(yaml.safe_dump(GOOD))
    if kind == "process":
        _log_good(folder / "log.csv")                # writes log.csv beside the path it is given
    if kind == "report":
        (folder / "res").mkdir()
        (folder / "res" / "base.h5").write_bytes(_good_results())


def _interrupt(folder: Path, kind: str, delay_s: float, sig: int) -> dict:
    argv, outputs = _argv(kind)
    p = subprocess.Popen(align_command() + argv, cwd=folder, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay_s)
    sent = p.poll() is None
    if sent:
        p.send_signal(sig)
    try:
        _out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        _out, err = p.communicate()
        return {"kind": kind, "sent": sent, "rc": "hung", "err": err, "left": [], "finals": []}
    left = sorted(str(q.relative_to(folder)) for pat in LEFTOVER for q in folder.rglob(pat))
    finals = [o for o in outputs if (folder / o).exists()]
    return {"kind": kind, "sent": sent, "rc": p.returncode, "err": err, "left": left, "finals": finals,
            "delay": delay_s, "sig": signal.Signals(sig).name, "folder": folder}


def _check(r: dict) -> bool:
    """Assert the contract for one interrupt; True if the command was interrupted (not finished before)."""
    if not r["sent"]:                                # it finished before the moment came: a normal run
        assert r["rc"] == 0, r
        return False
    assert r["rc"] != 0, f"exit 0 after {r['sig']} at {r['delay']:.2f} s: {r}"
    assert r["rc"] != "hung", r
    assert "Traceback" not in r["err"], r
    if r["rc"] == 130:                               # one line says so (after a progress notice, if any)
        lines = r["err"].splitlines()
        assert lines[-1].startswith("interrupted") and sum(q.startswith("interrupted") for q in lines) == 1, r
        assert not r["finals"], f"a final output after an interrupt: {r}"
    else:
        # the signal came outside the console script's handler: before it was installed (nothing
        # written yet) or after the command had finished (every output complete)
        assert r["rc"] in (-signal.SIGINT, -signal.SIGTERM), r
        assert not r["finals"] or len(r["finals"]) == len(_argv(r["kind"])[1]), r
    kept = [q for q in r["left"] if q.endswith(".partial") and f"kept in {q}" in r["err"]]
    assert r["left"] == kept, f"left behind: {r}"
    for q in kept:                                   # what `align run` kept is a resumable partial file
        with h5py.File(r["folder"] / q, "r") as f:
            assert f["runs/done"][...].any()
    return True


@pytest.mark.parametrize("kind", ["run", "imu", "process", "covariance", "report", "run-resume"])
def test_interrupts_never_exit_0_and_leave_nothing_behind(kind, tmp_path):
    rng = random.Random(f"insalign-interrupts-{kind}")
    lo, hi = WINDOW_S[kind]
    jobs = []
    for i in range(REPEATS):
        folder = tmp_path / f"{kind}-{i}"
        _prepare(folder, kind)
        jobs.append((folder, kind, rng.uniform(lo, hi), rng.choice([signal.SIGINT, signal.SIGTERM])))
    with ThreadPoolExecutor(3) as pool:
        results = list(pool.map(lambda j: _interrupt(*j), jobs))
    interrupted = sum(_check(r) for r in results)
    if kind == "run-resume":                         # a kept partial file resumes to the full result
        for r in [r for r in results if any(q.endswith(".partial") for q in r["left"])][:1]:
            if True:
                argv = _argv(kind)[0]
                done = subprocess.run(align_command() + [*argv, "--resume"], cwd=r["folder"], capture_output=True,
                                      text=True, timeout=120, stdin=subprocess.DEVNULL)
                assert done.returncode == 0, done.stderr
                with h5py.File(r["folder"] / "r.h5", "r") as f:
                    assert f["runs/done"][...].all()
                assert not list(r["folder"].glob("*.partial"))
    assert interrupted >= REPEATS - 1, results       # the windows are well inside every command's run


def _export_then_signal(folder: Path, delay_s: float, sig: int) -> tuple[int, str, str, bool]:
    """``align export`` signalled ``delay_s`` after its success line: (exit code, the line, stderr, output there)."""
    folder.mkdir()
    (folder / "r.h5").write_bytes(_good_results())
    p = subprocess.Popen(align_command() + ["export", "r.h5", "--to", "csv", "-o", "r.csv", "-q"], cwd=folder,
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    line = p.stdout.readline()                       # the success line: the output is in place
    time.sleep(delay_s)
    if p.poll() is None:
        p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    return p.returncode, line, err, (folder / "r.csv").is_file()


def test_a_signal_after_the_export_succeeded_exits_0(tmp_path):
    """Once ``export: …`` is printed the command has done its work: SIGTERM or SIGINT then (in the
    command's last statements, or in the interpreter's teardown, where a default SIGTERM killed it:
    exit 143) changes neither the exit code (0) nor the output, and prints nothing."""
    jobs = [(tmp_path / f"e{i}", d, s) for i, (d, s) in enumerate([(0.0, signal.SIGTERM), (0.0, signal.SIGINT),
                                                                    (0.1, signal.SIGTERM)])]
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda j: _export_then_signal(*j), jobs))
    for rc, line, err, there in results:
        assert line.startswith("export: r.csv  (history:"), (rc, line, err)
        assert rc == 0 and err == "" and there, (rc, line, err)
