"""What the command modules share: the one-line input error, the stop that says what it kept, the
scenario with its ``--set`` overrides, and the checks of input and output paths."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from insalign.core.errors import BadInputError
from insalign.core.files import file_kind

INTERRUPTED_NOTHING_KEPT = "interrupted: nothing written; every existing file is as it was"


class Stopped(Exception):
    """A command stopped by SIGINT/SIGTERM that says itself what it kept: the one line, exit 130.
    (A bare ``KeyboardInterrupt`` in a command becomes typer's silent exit 130: the console
    script then says that nothing was written.)"""


class BadInput(BadInputError):
    """Raised inside commands for an input problem; printed as one line, exit 2."""


def scenario_option(config: Path, overrides: list[str], **options):
    """The validated scenario with ``--set`` overrides and options given as ``key=(label, value)``
    (value None = not given); a bad override names its option, not the file."""
    from insalign.core.interrupts import signals_deferred

    # pydantic builds the scenario's validators on import: an interrupt raised inside that build comes
    # out as a SchemaError with a traceback; held until the import is done, it stops the command cleanly
    with signals_deferred():
        from insalign.scenario.config import load_scenario, parse_override

    values, origins = {}, {}
    for text in overrides:
        key, value = parse_override(text)
        values[key], origins[key] = value, f"--set {text}"
    for key, (label, value) in options.items():
        if value is not None:
            values[key], origins[key] = value, f"{label} {value}"
    return load_scenario(config, values, origins)


def refuse_poses(scenario, command: str) -> None:
    """``motion.kind: poses`` is a log for ``align imu`` (then ``align calibrate``): a command that runs
    the filter along it refuses it in one line, as it refuses the raw-count keys ``imu.*_lsb_*``
    (the hand rotations turn at up to 2Θ/rotation_s,
    180 °/s for 180° in 2 s, 7° per 25 Hz step, and a hand-calibrated part's percent scale errors
    and degree misalignments are beyond the filter's small-error model)."""
    if scenario.motion.kind == "poses":
        raise BadInput(f"motion.kind: poses: a hand-placed pose log for align imu (then align calibrate); "
                       f"align {command} cannot run the filter along it (hand rotations at up to 180 °/s and "
                       "percent-level sensor errors are beyond its small-error model)")
    for key in ("gyro_lsb_dps", "accel_lsb_mg"):
        if getattr(scenario.imu, key) is not None:
            raise BadInput(f"imu.{key}: the resolution of a log align imu writes (raw counts); align {command} "
                           "does not model quantisation: leave it out")


def scenario_inputs(config: Path, label: str = "the scenario") -> list[tuple[str, Path]]:
    """The scenario file and its ``base:`` files, labelled for :func:`check_distinct`."""
    from insalign.scenario.config import scenario_files

    files = scenario_files(config)
    return [(label, files[0])] + [(f"{label}'s base file", f) for f in files[1:]]


def regular_file(path: Path, what: str) -> None:
    """Refuse a path that exists but is not a regular file (FIFO, device, directory): h5py would
    block on a FIFO. A missing file is left to the reader ("no such file")."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return
    except OSError as err:
        raise BadInput(f"{path}: {err.strerror or err}") from None
    if stat.S_ISDIR(mode):
        raise BadInput(f"{path}: is a directory, expected {what}")
    if not stat.S_ISREG(mode):
        raise BadInput(f"{path}: is {file_kind(mode)}, expected {what} (only regular files are read)")


def check_writable(target: Path) -> None:
    """Refuse a results path that cannot be created, before anything is computed: a name too
    long for the file system (with ``.partial`` appended), a parent that is a file, a directory
    that refuses new files (read-only, a pseudo-file system such as /proc, no permission)."""
    import tempfile

    def exists(p: Path) -> bool:
        try:
            return p.exists()
        except OSError:                     # e.g. a component longer than the file system allows
            return False

    probe = target.parent if str(target.parent) else Path(".")
    while not exists(probe) and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise BadInput(f"{target}: parent {probe} is not a directory")
    try:
        name_max = os.pathconf(probe, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    below = target.relative_to(probe).parts if target.is_relative_to(probe) else (target.name,)
    for i, part in enumerate(below):
        last = i == len(below) - 1
        n = len(os.fsencode(part + (".partial" if last else "")))
        if n > name_max:
            short = Path(*(q if len(q) <= 40 else f"{q[:20]}…{q[-8:]}" for q in target.parts))
            raise BadInput(f"{short}: a name of {n} bytes{' with .partial appended' if last else ''}; "
                           f"the file system allows {name_max}")
    try:                                    # the only reliable test (root passes os.access)
        with tempfile.TemporaryFile(dir=probe, prefix=".insalign-probe-"):
            pass
    except OSError as err:
        raise BadInput(f"{target}: cannot create files in {probe} ({err.strerror or err})") from None
