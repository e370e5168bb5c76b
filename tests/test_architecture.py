"""The house: the layers hold (import-linter's layers contract, pyproject.toml), an upward import
breaks the build, physics and filter take SI quantities (not the plan: no import from
``insalign.scenario`` or above, ``if TYPE_CHECKING:`` ones included), and modules and signatures
stay readable."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "insalign"
LINT = Path(sys.executable).with_name("lint-imports")
#: a module longer than this says at its top why (a line "Long because: …" in its docstring)
MAX_LINES = 600
#: positional parameters a function may take; the per-lane kernels and their plain twins take
#: their work arrays positionally (numba passes no keyword structs cheaply) and are exempt
MAX_POSITIONAL = 8
#: the layers that take SI quantities, and what they import nothing from (a type only, too)
SI_LAYERS = ("physics", "filter")
ABOVE_SI_LAYERS = ("scenario", "engine", "io", "analysis", "report", "cli")


def _lint(cwd: Path, pythonpath: Path) -> subprocess.CompletedProcess:
    env = {"PYTHONPATH": str(pythonpath), "PATH": "/usr/bin:/bin"}
    return subprocess.run([str(LINT), "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def test_the_layers_contract_is_kept():
    r = _lint(ROOT, ROOT / "src")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 kept, 0 broken" in r.stdout


@pytest.mark.parametrize(("module", "upward"), [("core/units.py", "insalign.physics.imu"),
                                                ("physics/triad.py", "insalign.engine.batch"),
                                                ("analysis/__init__.py", "insalign.report.render")])
def test_an_upward_import_breaks_the_contract(tmp_path, module, upward):
    src = tmp_path / "src"
    shutil.copytree(PKG, src / "insalign", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = src / "insalign" / module
    target.write_text(target.read_text() + f"\nimport {upward}  # noqa: E402,F401\n")
    r = _lint(tmp_path, src)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "BROKEN" in r.stdout and upward in r.stdout


#: appended to a module: the circle physics once had (a type import the plain contract did not see)
TYPE_ONLY_PLAN = ("\nfrom typing import TYPE_CHECKING  # noqa: E402\n"
                  "if TYPE_CHECKING:\n    from insalign.scenario.plan import Plan  # noqa: F401\n")


def _imports_from_above(pkg: Path) -> list[str]:
    """Every import in ``pkg``'s physics and filter modules of a package in :data:`ABOVE_SI_LAYERS`,
    wherever it stands (module level, ``if TYPE_CHECKING:``, a function), relative ones resolved."""
    above = tuple(f"insalign.{name}" for name in ABOVE_SI_LAYERS)
    found = []
    for layer in SI_LAYERS:
        for p in sorted((pkg / layer).rglob("*.py")):
            package = ("insalign",) + p.relative_to(pkg).parts[:-1]
            for node in ast.walk(ast.parse(p.read_text())):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    base = ".".join(package[:len(package) - node.level + 1] if node.level else ())
                    module = ".".join(x for x in (base, node.module or "") if x)
                    names = [module] + [f"{module}.{a.name}" for a in node.names]
                else:
                    continue
                hits = sorted({n for n in names for a in above if n == a or n.startswith(a + ".")})
                found += [f"{p.relative_to(pkg)}:{node.lineno} {n}" for n in hits[:1]]
    return found


def test_physics_and_filter_import_nothing_from_the_plan_or_above():
    """Physics and filter take SI quantities (arrays, floats, their own records such as
    ``ImuSite``, ``AidingSpec``), never a ``Plan`` or a ``Scenario``: no import of the layers above,
    not even of a type under ``if TYPE_CHECKING:`` (the contract of pyproject.toml says it too)."""
    assert not _imports_from_above(PKG)


@pytest.mark.parametrize("module", ["physics/measurements.py", "filter/loop.py"])
def test_a_type_import_of_the_plan_breaks_both_checks(tmp_path, module):
    src = tmp_path / "src"
    shutil.copytree(PKG, src / "insalign", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = src / "insalign" / module
    target.write_text(target.read_text() + TYPE_ONLY_PLAN)
    assert _imports_from_above(src / "insalign") == [f"{module}:{target.read_text().count(chr(10))} "
                                                     "insalign.scenario.plan"]
    r = _lint(tmp_path, src)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "physics and filter take SI quantities" in r.stdout and "BROKEN" in r.stdout


def _modules():
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def test_no_long_module_without_its_reason():
    long = []
    for p in _modules():
        text = p.read_text()
        if text.count("\n") > MAX_LINES and "Long because:" not in (ast.get_docstring(ast.parse(text)) or ""):
            long.append(f"{p.relative_to(PKG)}: {text.count(chr(10))} lines")
    assert not long, long


def _decorators(fn: ast.FunctionDef) -> set:
    return {getattr(d.func if isinstance(d, ast.Call) else d, "id", None) or
            getattr(d.func if isinstance(d, ast.Call) else d, "attr", None) for d in fn.decorator_list}


def _is_kernel_like(fn: ast.FunctionDef) -> bool:
    decorated = "kernel" in _decorators(fn)
    return decorated or fn.name.endswith(("_lanes", "_lanes_numpy")) or fn.name.startswith("_update_numpy")


def test_no_function_takes_more_than_eight_positional_parameters_outside_the_kernels():
    offenders = []
    for p in _modules():
        tree = ast.parse(p.read_text())
        kernels = {id(n) for f in ast.walk(tree) if isinstance(f, ast.FunctionDef) and _is_kernel_like(f)
                   for n in ast.walk(f)}
        # a command module registers its typer command as ``app.command(...)(name)``
        registered = {c.args[0].id for c in ast.walk(tree) if isinstance(c, ast.Call) and c.args
                      and isinstance(c.args[0], ast.Name) and isinstance(c.func, ast.Call)
                      and getattr(c.func.func, "attr", None) == "command"}
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef) or id(fn) in kernels and not _is_kernel_like(fn):
                continue
            if _is_kernel_like(fn) or fn.name == "advance":      # the loop's own signature is the kernels'
                continue
            if "command" in _decorators(fn) or fn.name in registered:   # a typer command: options named on the line
                continue
            pos = [a.arg for a in fn.args.posonlyargs + fn.args.args if a.arg not in ("self", "cls")]
            if len(pos) > MAX_POSITIONAL:
                offenders.append(f"{p.relative_to(PKG)}:{fn.lineno} {fn.name} ({len(pos)})")
    assert not offenders, offenders


def test_imports_of_the_package_inside_functions_say_why():
    """Inside a function, a module of insalign is imported only for start-up time, and the line
    says so (``# start-up: …``); the CLI defers its imports as a whole (its docstring says why)."""
    unexplained = []
    for p in _modules():
        if "cli" in p.relative_to(PKG).parts[:1]:
            continue
        lines = p.read_text().split("\n")
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, ast.FunctionDef):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("insalign"):
                    if "# start-up:" not in lines[node.lineno - 1]:
                        unexplained.append(f"{p.relative_to(PKG)}:{node.lineno} {node.module}")
    assert not unexplained, unexplained


def test_the_measurement_table_is_complete():
    """Every class in physics/ that implements the Measurement protocol has its row in
    MEASUREMENTS, and every row names its class's stream, a unit, as many labels as the class has
    rows, the kinds its class takes, and (if any) a scenario section that exists: the count,
    labels, units, streams and needs_attitude that follow from the table are then complete."""
    import importlib
    import inspect

    from insalign.core.seeds import STREAMS
    from insalign.physics import measurements as ms
    from insalign.scenario.config import Scenario

    members = set(ms.Measurement.__annotations__) | {k for k in vars(ms.Measurement) if not k.startswith("_")}
    found = set()
    for p in sorted((PKG / "physics").glob("*.py")):
        mod = importlib.import_module(f"insalign.physics.{p.stem}")
        for _, cls in inspect.getmembers(mod, inspect.isclass):
            if cls.__module__ == mod.__name__ and cls is not ms.Measurement and all(hasattr(cls, a) for a in members):
                found.add(cls)
    rows = {r.cls: r for r in ms.MEASUREMENTS}
    assert found and found == set(rows), (found, set(rows))
    assert len({r.name for r in ms.MEASUREMENTS}) == len(ms.MEASUREMENTS)
    assert len({r.stream for r in ms.MEASUREMENTS}) == len(ms.MEASUREMENTS)
    kinds = [k for r in ms.MEASUREMENTS for k in r.kinds]
    assert len(set(kinds)) == len(kinds)
    for r in ms.MEASUREMENTS:
        assert r.name == r.cls.name and r.stream == r.cls.stream and r.cls.kind in r.kinds, r
        assert r.unit and r.labels and len(r.labels) == r.cls.m, r
        assert r.stream in STREAMS or r.stream.isidentifier(), r           # a named stream otherwise
        assert r.section is None or r.section in Scenario.model_fields, r
        assert callable(r.build), r
