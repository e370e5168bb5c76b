#!/usr/bin/env python
"""The README's `align design` table (markdown on stdout) from the JSON of `align design`.

    align design --scenario configs/default.yaml --target heading_deg=0.1 --target tilt_arcmin=1 \\
        --imu preset:consumer-mems,preset:industrial-mems,preset:tactical,preset:navigation \\
        --latitude-deg -60,-23.2,0,45,70 --procedure static,two-position,magnetometer \\
        --max-time-s 1800 --plot docs/figures/design.png --force --json -q > design.json
    python scripts/design_table.py design.json

One row per IMU × procedure, one column per latitude: the time to every target after the TRIAD
window, or "never" and why (the one-attitude floor, or σ at the end of the budget).
"""

from __future__ import annotations

import json
import sys


def cell(c: dict) -> str:
    if c["met"]:
        t = c["time_s"]
        return f"{t:.3g} s" if t < 120 else f"{t / 60:.3g} min"
    return f"never: {c['short_reason'] or c['reason']}"


def main(path: str) -> None:
    with open(path) as f:
        d = json.load(f)
    inp = d["inputs"]
    lats = inp["latitudes_deg"]
    by = {(c["imu"], c["label"], c["latitude_deg"]): c for c in d["cases"]}
    targets = ", ".join(f"{k} = {v:g}" for k, v in inp["targets"].items())
    print(f"Time to {targets} (every target held to the end of {inp['max_time_s']:g} s; after the "
          f"{inp['triad_window_s']:g} s TRIAD window):\n")
    print("| IMU | procedure | " + " | ".join(f"{lat:g}°" for lat in lats) + " |")
    print("|---|---|" + "---:|" * len(lats))
    for imu in inp["imus"]:
        for proc in inp["variants"]:
            cells = [cell(by[(imu["label"], proc, lat)]) for lat in lats]
            print(f"| `{imu['label']}` | {proc} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "design.json")
