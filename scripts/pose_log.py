#!/usr/bin/env python
"""Write a simulated hand-placed MEMS pose log (CSV, rates in rad/s and specific force in m/s²) and
its truth as a calibration file, for ``align calibrate`` (docs/calibrate.md).

    python scripts/pose_log.py poses.csv [--poses 30] [--seed 1] [--truth truth.yaml]
"""

import argparse

import numpy as np

from insalign.core import units
from insalign.physics.calibration import to_yaml
from insalign.physics.pose_log import mems_truth, simulate_pose_log, write_pose_csv


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="CSV log to write")
    ap.add_argument("--poses", type=int, default=30, help="number of static poses")
    ap.add_argument("--pose-s", type=float, nargs=2, default=(3.0, 10.0), help="shortest and longest dwell, s")
    ap.add_argument("--rotation-s", type=float, default=2.0, help="duration of each rotation, s")
    ap.add_argument("--rate-hz", type=float, default=100.0, help="sample rate, Hz")
    ap.add_argument("--seed", type=int, default=1, help="seed of the numpy Generator")
    ap.add_argument("--truth", help="also write the truth as a calibration file (YAML)")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    truth = mems_truth(rng)                     # ±5 % scale factors, 1–2° misalignments, MEMS biases
    log = simulate_pose_log(a.poses, tuple(a.pose_s), a.rotation_s, a.rate_hz, truth,
                            noise=(0.3 * units.DEG / 60.0, 0.1 / 60.0),    # ARW 0.3 °/√h, VRW 0.1 (m/s)/√h
                            seed=rng, counts=(0.01 * units.DEG, 1e-3 * units.STANDARD_GRAVITY))
    print(f"pose log: {write_pose_csv(a.out, log)} ({len(log.time_s)} samples, {a.poses} poses)")
    if a.truth:
        truth.provenance = {"log": a.out, "simulated": True, "seed": a.seed}
        with open(a.truth, "w") as fh:
            fh.write(to_yaml(truth))
        print(f"truth: {a.truth}")


if __name__ == "__main__":
    main()
