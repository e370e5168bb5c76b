"""``align calibrate LOG``: scale factors, misalignments and biases of both triads (and the
accelerometers' k₂) from a log of static poses joined by rotations, without a turntable (thin:
options, messages, the table; the work is in analysis.static_poses and physics.calibration)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from insalign.cli.common import BadInput
from insalign.core.files import check_distinct, check_target

#: (attribute, label, SI per printed unit, unit, axis names) of the table's rows, in order
ROWS = (("accel_scale", "accel scale factor", 1e-6, "ppm", "xyz"),
        ("accel_misalignment", "accel misalignment", None, "arcsec", ("yx", "zx", "zy")),
        ("accel_bias", "accel bias", None, "mg", "xyz"),
        ("accel_k2", "accel k2", None, "µg/g²", "xyz"),
        ("gyro_scale", "gyro scale factor", 1e-6, "ppm", "xyz"),
        ("gyro_misalignment", "gyro misalignment", None, "arcsec", ("xy", "xz", "yx", "yz", "zx", "zy")),
        ("gyro_bias", "gyro bias", None, "°/h", "xyz"))


def calibrate(
    data: Annotated[Path, typer.Argument(help="IMU log of static poses joined by rotations: the HDF5 of align imu "
                                              "or a CSV (docs/process.md, docs/calibrate.md)")],
    *,
    scenario_path: Annotated[Path | None, typer.Option("--scenario", help="scenario YAML: its site gives |g| "
                                                                          "(else standard gravity); with --filter "
                                                                          "its IMU spec and priors")] = None,
    calibration_out: Annotated[Path | None, typer.Option("--calibration-out", help="calibration file "
                                                         "(default: DATA.calibration.yaml)")] = None,
    filter_: Annotated[bool, typer.Option("--filter", help="then the EKF through the rotations (a turntable or "
                                                           "indexed-fixture log; needs --scenario)")] = False,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="with --filter: results file (default: "
                                                                 "DATA.calibrated.h5)")] = None,
    k2: Annotated[bool, typer.Option("--k2", help="fit the accelerometers' g² coefficients too")] = False,
    min_pose_s: Annotated[float, typer.Option("--min-pose-s", help="shortest static pose kept, s")] = 1.0,
    gyro_unit: Annotated[str | None, typer.Option("--gyro-unit", help="unit of bare CSV gyro columns")] = None,
    accel_unit: Annotated[str | None, typer.Option("--accel-unit", help="unit of bare CSV accel columns")] = None,
    calibration: Annotated[Path | None, typer.Option("--calibration", help="a previous calibration file: the log is "
                                                     "compensated with it first, the result composed")] = None,
    force: Annotated[bool, typer.Option("--force", help="overwrite an existing calibration file")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no table")] = False,
):
    """Calibrate an IMU from static poses (IMU-TK): scale factors, misalignments, biases, k₂; writes a calibration
    file that align process --calibration applies."""
    import math

    if not (math.isfinite(min_pose_s) and min_pose_s > 0):
        raise BadInput(f"--min-pose-s {min_pose_s:g}: expected a number of seconds > 0")
    target = calibration_out or data.with_name(data.stem + ".calibration.yaml")
    if out is not None and not filter_:
        raise BadInput(f"--out {out}: the results file is the filter stage's: add --filter")
    if filter_ and scenario_path is None:
        raise BadInput("--filter: the filter stage takes its IMU spec and priors from a scenario: add --scenario")
    results = (out or data.with_name(data.stem + ".calibrated.h5")) if filter_ else None
    inputs = [("the IMU log", data)] + ([("the calibration file", calibration)] if calibration is not None else [])
    site = scenario = None
    if scenario_path is not None:
        from insalign.scenario.config import load_scenario, scenario_files

        scenario = load_scenario(scenario_path)
        site = scenario.site.model_dump()
        files = scenario_files(scenario_path)
        inputs += [("the scenario", files[0])] + [("the scenario's base file", f) for f in files[1:]]
    check_distinct(inputs, [("--calibration-out", target)] + ([("--out", results)] if filter_ else []))
    if filter_:
        from insalign.engine.calibrate_log import check_priors

        check_priors(scenario, k2)
        check_target(results, force, "results go to a regular file", replaced_on_success=True)
    if target.suffix.lower() not in (".yaml", ".yml"):
        raise BadInput(f"--calibration-out {target}: expected a .yaml file name")
    if data.is_dir():
        raise BadInput(f"{data}: is a directory, expected an IMU log (HDF5 or CSV)")
    if data.exists() and not data.is_file():
        from insalign.core.files import file_kind

        raise BadInput(f"{data}: is {file_kind(data.stat().st_mode)}, expected an IMU log "
                       "(only regular files are read)")
    check_target(target, force, "expected a file name", directory="expected a file name", replaced_on_success=True)

    from insalign.analysis.static_poses import calibrate_log, log_rates
    from insalign.core.notice import slow_notice
    from insalign.io.logs import read_log

    previous = None
    if calibration is not None:              # read (and refused) before the log
        from insalign.analysis.static_poses import compensate_log, read_calibration
        from insalign.cli.common import regular_file

        regular_file(calibration, "a calibration file (YAML)")
        previous = read_calibration(calibration)
    with slow_notice(f"calibrate: reading {data.name} …", not quiet):
        log = read_log(data, gyro_unit=gyro_unit, accel_unit=accel_unit)
    if previous is not None:
        compensate_log(log, previous)
    site = site or log.site
    dt, rate, force_ = log_rates(log)
    if filter_:
        from insalign.engine.calibrate_log import check_log_against, slew_check
        from insalign.scenario.plan import make_plan

        check_log_against(log, scenario)
        slew_check(rate, dt, str(data), noisy=bool(max(make_plan(scenario).gyro_noise_rps) > 0))
    gravity = _gravity(site)
    latitude = None if site is None else math.radians(site["latitude_deg"])
    with slow_notice(f"calibrate: {log.n} samples: static poses, accelerometer and gyro fits …", not quiet):
        if filter_:
            from insalign.analysis.calibration_filter import least_squares_stage

            ls = least_squares_stage(rate, force_, dt, gravity_mps2=gravity, min_pose_s=min_pose_s,
                                     latitude_rad=latitude, where=str(data))
            res, seg, lsq = ls.fit, ls.segmentation, ls.calibration
        else:
            res = calibrate_log(rate, force_, dt, gravity_mps2=gravity, min_pose_s=min_pose_s, k2=k2,
                                where=str(data), latitude_rad=latitude)
            seg, lsq = res.segmentation, res.calibration
    _provenance(lsq, log, site, len(seg.poses))
    lsq.provenance["accel_k2_fitted"] = bool(k2)     # with --filter: by the EKF (the LSQ fits none)
    from insalign.core.files import atomic_write
    from insalign.physics.calibration import to_yaml

    final, stage, comb = lsq, None, None
    notes = [] if res is None else list(res.notes)
    if filter_:
        notes += [ls.note] if ls.note else []
        final, stage, comb = _filter(ls, log, scenario, results, k2, quiet)
    if previous is not None:                 # docs/calibrate.md: starting from a previous calibration
        from insalign.physics.calibration import compose

        final = compose(previous, final)
        final.provenance["previous_calibration"] = {"file": calibration.name,
                                                    "sha256": _sha256(calibration)}
    text = to_yaml(final)
    with atomic_write(target) as tmp:
        tmp.write_text(text)
    for note in notes:
        typer.echo(f"note: {data}: {note}", err=True)
    if not quiet:
        _table(res, seg, final, log, dt, gravity, k2, earth=site is not None, combined=comb)
    if stage is not None:
        typer.echo(f"results: {results}  (the filter stage over {stage.plan.n_steps * stage.plan.step_dt_s:g} s; "
                   "align summary / align plot read it)")
    typer.echo(f"calibration: {target}  (align process --calibration {target} applies it)")


def _filter(ls, log, scenario, results: Path, k2: bool, quiet: bool):
    """The filter stage (docs/calibrate.md): the log compensated with the least-squares terms, the EKF
    through the rotations, the two combined; writes the results file. Returns the final calibration,
    the stage and the combination."""
    from insalign.analysis.calibration_filter import results_header, run_filter_stage
    from insalign.core.notice import announce_compiles, slow_notice
    from insalign.engine.calibrate_log import write_stage

    announce_compiles(not quiet)
    with slow_notice(f"calibrate: the filter stage: INS and EKF through {len(ls.segmentation.poses)} poses …",
                     not quiet):
        comb, stage = run_filter_stage(ls, log, scenario, k2=k2)
    write_stage(stage, log, results, results_header(comb))
    return comb.calibration, stage, comb


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def _gravity(site: dict | None) -> float:
    from insalign.core import units
    from insalign.core.earth import normal_gravity

    if site is None:
        return units.STANDARD_GRAVITY
    return normal_gravity(site["latitude_deg"] * units.DEG, site["height_m"])


def _provenance(cal, log, site, n_poses: int) -> None:
    import datetime

    from insalign import __version__

    cal.provenance = {"log": log.path.name, "log_sha256": log.sha256(),
                      "site": None if site is None else {k: float(site[k]) for k in
                                                         ("latitude_deg", "longitude_deg", "height_m")},
                      "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                      "insalign_version": __version__, "n_poses": int(n_poses)}


def _scale(attr: str, per: float | None) -> float:
    from insalign.core import units
    from insalign.physics.calibration import UG_PER_G2

    if per is not None:
        return per
    return {"accel_misalignment": units.ARCSEC, "gyro_misalignment": units.ARCSEC, "accel_bias": units.MILLI_G,
            "accel_k2": UG_PER_G2, "gyro_bias": units.DEG_PER_HOUR}[attr]


def _table(res, seg, cal, log, dt: float, gravity: float, k2: bool, *, earth: bool, combined=None) -> None:
    """The terms (estimate, σ, unit), the correlations that matter, the least-squares checks; with
    the filter stage the combined terms, and "not calibrated by this sequence" where σ/σ₀ > 0.5."""
    import numpy as np

    from insalign.analysis.static_poses import correlations
    from insalign.core import units

    dur = (seg.poses[:, 1] - seg.poses[:, 0]) * dt
    typer.echo(f"{log.path.name}: {log.n} samples at {1 / dt:.6g} Hz; {len(seg.poses)} static poses "
               f"({dur.min():.3g}–{dur.max():.3g} s), {len(seg.poses) - 1} rotations; |g| = {gravity:.6g} m/s²")
    typer.echo(f"{'term':22s} {'axis':>4s} {'estimate':>14s} {'σ':>11s}  unit")
    ratio = None
    if combined is not None and combined.prior_covariance is not None:
        from insalign.analysis.calibration_filter import SLICES

        s0 = np.sqrt(np.diag(combined.prior_covariance))
        s1 = np.sqrt(np.diag(combined.residual_covariance))
        ratio = {a: np.where(s0[sl] > 0, s1[sl] / np.where(s0[sl] > 0, s0[sl], 1.0), 0.0) for a, sl in SLICES.items()}
    for attr, label, per, unit, axes in ROWS:
        if attr == "accel_k2" and not k2:
            continue
        s = _scale(attr, per)
        for i, (a, v, sg) in enumerate(zip(axes, getattr(cal, attr), cal.sigma[attr], strict=True)):
            flag = ""
            if ratio is not None and attr in ratio and ratio[attr][i] > 0.5 and not attr.endswith("bias"):
                flag = f"  not calibrated by this sequence (σ/σ₀ {ratio[attr][i]:.2f})"
            typer.echo(f"{label:22s} {a:>4s} {v / s:+14.6g} {sg / s:11.3g}  {unit}{flag}")
    if combined is None:
        pairs = correlations(res.accel, at_least=0.3) + correlations(res.gyro, at_least=0.3)
    else:
        from insalign.analysis.calibration_filter import correlations as final_correlations

        pairs = final_correlations(combined.covariance)
        typer.echo(f"estimate: {'least squares + ' if res is not None else ''}the EKF's residual; σ: the EKF's "
                   "(docs/calibrate.md)")
    pairs.sort(key=lambda p: -abs(p[2]))
    typer.echo("largest correlations: " + ("; ".join(f"{a} / {b} {r:+.2f}" for a, b, r in pairs[:4])
                                           or "none above 0.3"))
    if res is not None:
        worst = float(np.max(np.abs(res.gravity_error_mps2) / res.gravity_sigma_mps2))
        typer.echo(f"check{' (least squares)' if combined is not None else ''}: every pose's |f| − g within "
                   f"{worst:.2f} σ of its mean (largest {np.max(np.abs(res.gravity_error_mps2)) / units.MILLI_G:.3g} "
                   "mg); rotations: gyro-integrated gravity direction within "
                   f"{np.degrees(res.rotation_error_rad.max()):.3g}° of the accelerometers'; residual scale s² "
                   f"{res.accel.s2:.3g} (accel), {res.gyro.s2:.3g} (gyro)")
    rate_text = "Earth rate: see the note" if earth else "no site given: Earth rate not removed"
    if combined is not None:
        rate_text = "the EKF's INS holds the Earth rate"
    typer.echo("model: f̃ = (I + M_a) f + b_a + k₂ f², ω̃ = (I + M_g) ω + b_g; body frame = the accelerometer triad's; "
               f"{rate_text} (docs/calibrate.md)")


def register(app: typer.Typer) -> None:
    app.command("calibrate")(calibrate)
