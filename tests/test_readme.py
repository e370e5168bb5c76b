"""The README is a test: every shell and Python block of README.md runs as written, in order, in a
scratch copy of the repository (its configs, Makefile and pyproject; ``.venv`` is this
interpreter's environment), CI-sized only where the README itself offers the size knob:

* ``--runs N`` → ``--runs 2``, ``--max-time-s N`` → ``--max-time-s 120`` (the options the README
  names as the size of a run or a design);
* ``make assignment-quick`` → with ``QUICK_RUNS=1 QUICK_S=10`` (the Makefile's knobs);
* ``make assignment`` (the same sweep at full size) → ``make -n`` of it, and every ``align run`` /
  ``align observability`` line it would execute is validated by ``align check`` with the same
  ``--set`` options, so that a scenario the full sweep cannot run fails here;
* ``make test`` is this suite itself and is not run from inside it.

Blocks of ``docs/*.md`` whose info string says ``runnable`` (```` ```sh runnable ````) are run
the same way. Each block is one bash script (``set -euo pipefail``) or one Python process.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from insalign.cli import main

ROOT = Path(__file__).resolve().parents[1]
#: (pattern, replacement) of the README's own size knobs.
SIZE_KNOBS = [(re.compile(r"--runs \d+"), "--runs 2"), (re.compile(r"--max-time-s \d+"), "--max-time-s 120"),
              (re.compile(r"^make assignment-quick\b"), "make assignment-quick QUICK_RUNS=1 QUICK_S=10"),
              (re.compile(r"^make assignment(?=\s|$)(?!-)"), "make -n assignment > make-assignment.txt")]
SHELLS = ("sh", "bash", "shell", "console")
TIMEOUT_S = 900


def fenced_blocks(text: str) -> list[tuple[str, str]]:
    """(info string, body) of every fenced code block of a Markdown text."""
    out, info, body = [], None, []
    for line in text.split("\n"):
        if line.startswith("```"):
            if info is None:
                info, body = line[3:].strip(), []
            else:
                out.append((info, "\n".join(body)))
                info = None
        elif info is not None:
            body.append(line)
    return out


def logical_lines(body: str) -> list[str]:
    """The lines of a shell block with backslash continuations joined."""
    lines, cur = [], ""
    for line in body.split("\n"):
        if line.rstrip().endswith("\\"):
            cur += line.rstrip()[:-1] + " "
            continue
        lines.append(cur + line)
        cur = ""
    return [x for x in lines if x.strip()]


def ci_sized(line: str) -> str | None:
    """The line with the README's size knobs at CI size; None for a line not run here."""
    if re.match(r"^make test\b", line.strip()):
        return None
    for pattern, repl in SIZE_KNOBS:
        line = pattern.sub(repl, line.strip())
    return line


def runnable_blocks() -> list[tuple[str, str, str]]:
    """(where, language, body) of the README's blocks and the runnable ones of docs/*.md."""
    found = []
    for info, body in fenced_blocks((ROOT / "README.md").read_text()):
        lang = info.split()[0] if info else ""
        if lang in SHELLS + ("python",):
            found.append(("README.md", lang, body))
    for doc in sorted((ROOT / "docs").glob("*.md")):
        for info, body in fenced_blocks(doc.read_text()):
            words = info.split()
            if words and "runnable" in words[1:] and words[0] in SHELLS + ("python",):
                found.append((f"docs/{doc.name}", words[0], body))
    return found


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """A copy of what the README's commands read (configs, Makefile, pyproject), with ``.venv``
    the environment running these tests and its ``bin`` first on PATH (``align …``)."""
    d = tmp_path_factory.mktemp("readme")
    for name in ("README.md", "Makefile", "pyproject.toml"):
        shutil.copy2(ROOT / name, d / name)
    shutil.copytree(ROOT / "configs", d / "configs")
    (d / "docs" / "figures").mkdir(parents=True)
    (d / ".venv").symlink_to(Path(sys.prefix))
    stamp = list(Path(sys.prefix).glob(".installed-*"))
    if not stamp:             # an environment not made by make: the Makefile's stamp says installed
        digest = subprocess.run(["sha1sum", str(d / "pyproject.toml")], capture_output=True, text=True,
                                check=True).stdout[:12]
        (Path(sys.prefix) / f".installed-{digest}").touch()
    return d


def _env() -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    return env


def _check_full_sweep(scratch: Path) -> None:
    """Every ``align run``/``observability`` line of ``make -n assignment`` passes ``align check``
    with its ``--set`` options (the full sweep's scenarios, as it would run them)."""
    plan = (scratch / "make-assignment.txt").read_text().split("\n")
    checked = 0
    for line in plan:
        argv = shlex.split(line.split(">", 1)[0])
        if len(argv) < 3 or not argv[0].endswith("align") or argv[1] not in ("run", "observability"):
            continue
        sets = [a for i, a in enumerate(argv) if i and argv[i - 1] == "--set"]
        # `align check` in this process (the console script's own main; 20 interpreters cost 25 s)
        check = ["check", str(scratch / argv[2]), "--key", "duration_s", *sum((["--set", s] for s in sets), [])]
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            code = main(check)
        assert code == 0, f"make assignment would run `{line.strip()}`: {err.getvalue().strip()}"
        checked += 1
    assert checked >= 2, plan


def test_every_readme_block_runs_as_written(scratch):
    blocks = runnable_blocks()
    assert sum(lang in SHELLS for _, lang, _ in blocks) >= 3 and any(lang == "python" for _, lang, _ in blocks)
    for where, lang, body in blocks:
        if lang == "python":
            r = subprocess.run([sys.executable, "-c", body], cwd=scratch, capture_output=True, text=True,
                               env=_env(), timeout=TIMEOUT_S)
        else:
            lines = [x for x in map(ci_sized, logical_lines(body)) if x is not None]
            script = "set -euo pipefail\n" + "\n".join(lines) + "\n"
            r = subprocess.run(["bash", "-c", script], cwd=scratch, capture_output=True, text=True, env=_env(),
                               timeout=TIMEOUT_S, stdin=subprocess.DEVNULL)
        assert r.returncode == 0, f"{where} block fails:\n{body}\n--- stderr:\n{r.stderr[-3000:]}"
        if (scratch / "make-assignment.txt").exists():
            _check_full_sweep(scratch)
            (scratch / "make-assignment.txt").unlink()
    # what the blocks promise exists
    for name in ("results/default.h5", "bench.csv", "design.json", "results/x.h5"):
        assert (scratch / name).stat().st_size > 0, name
    assert (scratch / "results" / "assignment-quick" / "report.md").exists()


def test_the_size_knobs_keep_the_commands_and_drop_only_the_suite():
    assert ci_sized("make test    # the suite") is None
    assert ci_sized("$A run x.yaml --runs 200 --n-jobs 2") == "$A run x.yaml --runs 2 --n-jobs 2"
    assert ci_sized("make assignment-quick   # quick").startswith("make assignment-quick QUICK_RUNS=1 QUICK_S=10")
    assert ci_sized("make assignment         # full").startswith("make -n assignment > make-assignment.txt")
    assert logical_lines("a \\\n  b\nc") == ["a    b", "c"]
