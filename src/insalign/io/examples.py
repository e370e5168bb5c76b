"""The scenario files shipped with the package (``configs/`` of the source tree: the default
scenario, the IMU presets, the assignment sweep) and ``align examples``, which copies them out.

In the wheel they are package data under ``insalign/configs``; in a source checkout that path is
a link to the repository's ``configs/`` (one copy of every file)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from insalign.core.files import atomic_write, check_distinct, check_target, write_together


def shipped() -> dict[str, bytes]:
    """Relative path (``imu/tactical.yaml``) → content of every shipped scenario file, sorted."""
    root = resources.files("insalign") / "configs"
    out: dict[str, bytes] = {}

    def walk(node, prefix: str) -> None:
        for child in sorted(node.iterdir(), key=lambda c: c.name):
            if child.is_dir():
                walk(child, f"{prefix}{child.name}/")
            elif child.name.endswith(".yaml"):
                out[prefix + child.name] = child.read_bytes()

    if root.is_dir():
        walk(root, "")
    return out


def copy_examples(dest: str | Path, force: bool = False) -> list[Path]:
    """Write every shipped file under ``dest`` (folders created), all or none: an existing file
    is refused without ``force`` before anything is written. Returns the paths written."""
    dest = Path(dest)
    files = shipped()
    targets = [(f"the example {rel}", dest / rel) for rel in files]
    root = resources.files("insalign") / "configs"
    sources = [(f"the shipped {rel}", Path(str(root / rel))) for rel in files] if isinstance(root, Path) else []
    check_distinct(sources, targets)                 # e.g. `align examples configs` in the source tree
    for _label, path in targets:
        check_target(path, force, "expected a folder to copy the examples into")
    with write_together():
        for rel, data in files.items():
            with atomic_write(dest / rel) as tmp:
                tmp.write_bytes(data)
    return [p for _label, p in targets]
