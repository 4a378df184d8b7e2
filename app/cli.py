"""The ``uvbot`` command line: required dose, plan (and execute) a job, serve the web app, read UV sensors."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.exceptions import InputError, UvAppError
from app.signals import sigterm_as_interrupt

if TYPE_CHECKING:
    from app.cli_progress import CliProgress
    from app.job.scene import Scene


class _Parser(argparse.ArgumentParser):
    """argparse that exits with code 2 and one line on bad input (its default), never a traceback."""


def parse_corners(text: str) -> np.ndarray:
    """Parse "x,y,z x,y,z ..." into (P, 3) corners [m]."""
    corners = []
    for token in text.replace(";", " ").split():
        parts = token.split(",")
        try:
            xyz = [float(v) for v in parts]
        except ValueError:
            raise InputError(f"corner {token!r} is not three numbers x,y,z (metres, base frame)") from None
        if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
            raise InputError(f"corner {token!r} must be three finite numbers x,y,z (metres, base frame)")
        corners.append(xyz)
    if len(corners) < 3:
        raise InputError(f"{len(corners)} corner(s) given in {text!r}: a region needs at least 3 corners")
    return np.asarray(corners)


def _reduction(text: str) -> float:
    from app.dose.pathogens import survival_fraction

    survival_fraction(text)
    return float(text)


def _add_dose_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--k", type=str, help="custom UV rate constant k [m²/J]")
    g.add_argument(
        "--pathogen", help="a pathogen of the library (e.g. 'Ebola Sudan (seed paper)', 'Staphylococcus aureus')"
    )
    p.add_argument("--reduction", required=True, type=str, help="disinfection rate in percent, in (0, 100), e.g. 99.9")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(prog="uvbot", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    d = sub.add_parser("dose", help="the UV dose that a reduction needs")
    _add_dose_args(d)
    d.add_argument("--lamp", default=None, help="lamp (for the wavelength check; default: JobRequest.lamp)")

    p = sub.add_parser("plan", help="plan (and with --execute, run) a disinfection job; writes a report")
    p.add_argument("--scene", default="demo", help="'demo' or a point cloud file (.pcd .ply .xyz .npz)")
    p.add_argument(
        "--cloud-to-base", default=None, help="'x y z roll pitch yaw' of the cloud frame in base_link [m, rad]"
    )
    p.add_argument("--corners", required=True, help="'x,y,z x,y,z ...' in base_link [m], or 'auto'")
    _add_dose_args(p)
    # Defaults None: JobRequest's field defaults apply (the one place they are written).
    p.add_argument("--lamp", default=None, help="a built-in lamp or a lamp file (.csv profile, .ies)")
    p.add_argument("--height", type=float, default=None, help="working distance lamp → surface [m]")
    p.add_argument("--speed-rule", choices=["optimal", "paper"], default=None)
    p.add_argument("--margin", type=float, default=None, help="safety margin on the planned minimum dose (≥ 1)")
    p.add_argument("--cell", type=float, default=None, help="dose grid cell size [m]")
    p.add_argument("--base", default=None, help="'x y yaw' base pose by hand [m, m, rad] (default: planned)")
    p.add_argument("--execute", action="store_true", help="run the plan on the simulated robot")
    p.add_argument("--no-robot", action="store_true", help="plan the lamp path only (no base placement, IK, execution)")
    p.add_argument(
        "--sensor-bar",
        action="store_true",
        help="with --execute: measure the run with a simulated 15-sensor UV bar read over serial",
    )
    p.add_argument("--lamp-decay", action="store_true", help="apply the lamp's measured output decay")
    p.add_argument(
        "--no-shadow-passes", action="store_true",
        help="plan the lanes only (faster): shadowed real-surface points are reported, not dosed",
    )  # fmt: skip
    p.add_argument(
        "--parts", action="store_true",
        help="cover the region part by part from fixed base poses instead of driving the base along the lanes",
    )  # fmt: skip
    p.add_argument("--adaptive-speed", action="store_true", help="slow down as the lamp fades (with --lamp-decay)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sensors")
    p.add_argument("--out", type=Path, default=None, help="report folder (default: a new one under --reports)")
    from app.history.commands import add_history_parsers, add_plan_args

    add_plan_args(p)
    from app.ros.cli import add_robot_args, add_robot_parsers

    add_robot_args(p)

    s = sub.add_parser("serve", help="start the supervisor web app")
    s.add_argument("--scene", default="demo")
    s.add_argument("--cloud-to-base", default=None)
    s.add_argument("--host", default="127.0.0.1", help="interface to bind (localhost unless asked)")
    s.add_argument("--port", type=int, default=8080)
    add_robot_args(s)
    from app.history.commands import add_serve_args

    add_serve_args(s)

    w = sub.add_parser(
        "warm-up", help="compile the beam kernels and load the models now, so that the first plan is fast"
    )
    w.add_argument("--scene", default="demo", help="'demo', a point cloud file, or 'none' (no world model)")

    from app.sensors.cli import add_sensors_parser

    add_sensors_parser(sub)
    add_history_parsers(sub)
    add_robot_parsers(sub)
    return parser


def _cmd_dose(args: argparse.Namespace) -> int:
    from app.formats.lamp_files import load_lamp
    from app.job.request import JobRequest, resolve_required_dose

    lamp = load_lamp(args.lamp or JobRequest.lamp)
    reduction = _reduction(args.reduction)
    k = None if args.k is None else _k(args.k)
    pathogen, k, dose, warnings = resolve_required_dose(
        pathogen=args.pathogen, k_m2_per_j=k, reduction_percent=reduction, lamp=lamp
    )
    name = "custom" if pathogen is None else pathogen.name
    out = {
        "pathogen": name,
        "k_m2_per_j": k,
        "reduction_percent": reduction,
        "required_dose_j_per_m2": dose,
        "warnings": warnings,
    }
    if args.json:
        print(json.dumps(out, allow_nan=False))
    else:
        print(f"{name}: k = {k:.4g} m²/J, {reduction:g} % reduction needs D = {dose:.1f} J/m² ({dose / 10:.2f} mJ/cm²)")
        for w in warnings:
            print(f"warning: {w}")
    return 0


def _given(**values: Any) -> dict[str, Any]:
    """The options given on the command line; the others take JobRequest's defaults."""
    return {name: v for name, v in values.items() if v is not None}


def _parse_base(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    try:
        x, y, yaw = (float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise InputError(f"--base {text!r} must be three numbers 'x y yaw' [m, m, rad]") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise InputError(f"--base {text!r} must be three finite numbers 'x y yaw' [m, m, rad]")
    return (x, y, yaw)


def _cmd_plan(args: argparse.Namespace) -> int:
    from app.cli_progress import CliProgress

    reduction = _reduction(args.reduction)
    if args.execute:  # the run is recorded: a history that cannot be opened is said now, not after the job
        from app.history.store import JobHistory

        JobHistory(args.db).close()
    # A progress bar on a terminal only: --json and a pipe get the output alone.
    with CliProgress(enabled=not args.json and sys.stdout.isatty()) as progress:
        return _plan_steps(args, reduction, progress)


def _plan_steps(args: argparse.Namespace, reduction: float, progress: CliProgress) -> int:
    from app.io.report import build_report, report_json
    from app.job import JobRequest, execute_job, plan_job
    from app.job.ros_scene import robot_and_scene

    # What the plan would wait for first (pathogen table, robot model, TOPP-RA, compiled kernels) loads on
    # the other core meanwhile; imports are locked per module, so the plan just finds them loaded.
    threading.Thread(target=_prefetch, name="uvbot-prefetch", daemon=True).start()
    with progress.step(f"loading the scene ({args.scene})"):
        backend, scene = robot_and_scene(
            args.robot, args.robot_profile, args.scene, cloud_to_base=args.cloud_to_base, seed=args.seed
        )
    if args.corners.strip().lower() == "auto":
        from app.world.surface_helpers import auto_corners

        corners = auto_corners(scene.cloud)
    else:
        corners = parse_corners(args.corners)
    request = JobRequest(
        corners_world_m=corners,
        reduction_percent=reduction,
        k_m2_per_j=None if args.k is None else float(_k(args.k)),
        pathogen=args.pathogen,
        **_given(
            lamp=args.lamp,
            height_m=args.height,
            speed_rule=args.speed_rule,
            safety_margin=args.margin,
            cell_m=args.cell,
        ),
        base_pose_xy_yaw=_parse_base(args.base),
        use_robot=not args.no_robot,
        drive_along=not args.parts,
        lamp_decay=args.lamp_decay,
        shadow_passes=not args.no_shadow_passes,
        adaptive_speed=args.adaptive_speed,
    )
    with progress.step("planning: lanes, speed, base, arm, predicted dose"):
        plan = plan_job(scene, request)
    scene.save_cache()  # the shadow tests' per-point table, for the next run on this scene (app/job/scene_cache.py)
    result = None
    if args.execute and args.no_robot:
        raise InputError("--execute needs the robot: drop --no-robot")
    run_error: Exception | None = None
    execution = None
    if args.execute:
        from app.history.commands import guard_for

        guard = guard_for(args, backend)
        execution = execute_job(plan, time_scale=math.inf, scene=scene, interlocks=guard, backend=backend)
        progress.watch(execution, planned_s=plan.planned_duration_s, required_dose_j_per_m2=plan.required_dose_j_per_m2)
        try:
            result = execution.wait()
        except Exception as exc:  # a fault mid-run: report the dose delivered so far, then the error
            result, run_error = execution.result, exc
            if result is None:
                raise
    sensors = None
    if args.sensor_bar:
        if result is None:
            raise InputError("--sensor-bar measures an executed run: add --execute")
        from app.sensors.sim_run import measure_run_with_sensor_bar

        sensors = measure_run_with_sensor_bar(
            plan.lamp, plan.region, result.executed_path, plan.required_dose_j_per_m2,
            lamp_decay=plan.request.lamp_decay, seed=args.seed,
        )  # fmt: skip
    from app.history.commands import write_and_record

    with progress.step("writing the report"):
        report = build_report(plan, result, sensors=sensors)
        report, out, recorded = write_and_record(args, plan, result, execution, report)
    progress.close()
    if args.json:
        print(report_json(report))
    else:
        print(_summary(report, out))
        if recorded is not None:
            print(recorded)
    if run_error is not None:
        print(f"uvbot plan: error: the run stopped on an error: {run_error}", file=sys.stderr)
        return EXIT_FAULT
    return EXIT_FAIL if report["verdict"] != "pass" else 0


def _prefetch() -> None:
    """``warm_up`` without a scene, errors left to the plan (which meets them again and reports them)."""
    from app.job import warm_up

    with contextlib.suppress(Exception):
        warm_up(None)


def _k(text: str) -> float:
    from app.dose.pathogens import check_k

    return check_k(text)


def _summary(r: dict, out: Path) -> str:
    lines = [
        f"required dose  {r['required_dose_j_per_m2']:.1f} J/m²"
        f"  (k = {r['k_m2_per_j']:.4g} m²/J, {r['reduction_percent']:g} %)",
        f"region         {r['region_area_m2']:.3f} m², plane RMS {r['plane_rms_m'] * 1000:.1f} mm,"
        + (
            f" drive-along from {r['parts']} side(s)" if r["base_motion"] == "drive_along" else f" {r['parts']} part(s)"
        ),
        f"plan           {r['speed_rule']}: {min(r['lane_speeds_m_per_s'] or [r['speed_m_per_s']]):.3f}"
        f"–{r['speed_m_per_s']:.3f} m/s,"
        f" lanes {r['lane_spacing_m'] * 100:.1f} cm apart, {r['path_length_m']:.2f} m,"
        f" {r['planned_duration_s']:.1f} s, reachable {r['reachable_fraction'] * 100:.1f} %",
    ]
    for key in ("predicted", "executed"):
        if key in r:
            b = r[key]
            lines.append(
                f"{key:<14} min {b['min_dose_j_per_m2']:.1f}  mean {b['mean_dose_j_per_m2']:.1f}"
                f"  max {b['max_dose_j_per_m2']:.1f} J/m², coverage {b['coverage_fraction'] * 100:.2f} %"
                f" ({b['judged_on']})"
            )
    lines.append(
        f"verdict        {r['verdict'].upper()}"
        + (f", failing area {r['failing_area_m2'] * 1e4:.1f} cm²" if r["verdict"] != "pass" else "")
    )
    final = r.get("executed", r.get("predicted", {}))
    if final.get("unreachable_by_light_cells"):  # reported apart, not failed (issue 13)
        lines.append(
            f"unreachable    {final['unreachable_by_light_cells']} surface points no lamp pose lights,"
            f" {final['unreachable_by_light_area_m2'] * 1e4:.1f} cm² (listed in cells.csv, marked in the picture)"
        )
    if "sensors" in r:
        s = r["sensors"]
        lines.append(f"UV sensors     {s['verdict']} (measured/model ratio {s['ratio_min']} … {s['ratio_max']})")
    lines += [f"note: {n}" for n in [*r.get("notes", []), *r.get("verdict_notes", [])]]
    lines += [f"warning: {w}" for w in r["warnings"]]
    lines.append(f"report         {out / 'report.json'}")
    return "\n".join(lines)


def _cmd_warm_up(args: argparse.Namespace) -> int:
    """Run what the first plan would wait for; numba keeps the compiled kernels on disk for later runs."""
    import time

    from app.job import warm_up
    from app.job.scene import load_scene

    t0 = time.perf_counter()
    scene = None if args.scene == "none" else load_scene(args.scene)
    warm_up(scene)
    if scene is not None:
        _warm_shadow_table(scene)
        scene.save_cache()
    print(f"warmed up in {time.perf_counter() - t0:.1f} s (compiled kernels are cached on disk)")
    return 0


def _warm_shadow_table(scene: Scene) -> None:
    """The mesh occluder's per-point table for the real surface under the scene's suggested corners (kept on disk).

    The first plan there would otherwise compute it (~10 s for the demo table).
    """
    from app.job.maps import surface_samples_3d
    from app.planning.region import make_region
    from app.world.surface_helpers import auto_corners

    with contextlib.suppress(UvAppError):  # no suggested corners: the first plan builds it
        samples = surface_samples_3d(scene, make_region(auto_corners(scene.cloud)))
        if samples is not None:
            above = samples.points_m.mean(axis=0, keepdims=True) + np.array([0.0, 0.0, 0.4])
            scene.occluder.visible(above, samples.points_m)


def _cmd_serve(args: argparse.Namespace) -> int:
    from app.ui.server import serve

    serve(args.scene, cloud_to_base=args.cloud_to_base, host=args.host, port=args.port, robot=args.robot,
          robot_profile=args.robot_profile, report_root=args.reports, db=args.db,
          arming_delay_s=args.arming_delay)  # fmt: skip
    return 0


EXIT_FAULT, EXIT_BAD_INPUT, EXIT_FAIL = 1, 2, 3
"""Exit codes: 0 done (and, for a verdict, PASS); 1 a fault (the robot, the disk, a bug); 2 bad input (one line
naming the value); 3 done, verdict FAIL (``plan``; ``sensors`` below --required); 130 interrupted."""


def _check_plan_args(args: argparse.Namespace) -> None:
    """What needs no plan, checked before the scene is loaded and the job planned (a late refusal loses the run)."""
    from app.io.report_folder import check_out_dir

    if args.execute and args.no_robot:
        raise InputError("--execute needs the robot: drop --no-robot")
    if args.sensor_bar and not args.execute:
        raise InputError("--sensor-bar measures an executed run: add --execute")
    _parse_base(args.base)
    if args.corners.strip().lower() != "auto":
        parse_corners(args.corners)
    if args.out is not None:  # else a new folder in the data directory (app.history.commands.report_dir_for)
        check_out_dir(args.out)


@contextlib.contextmanager
def _stdout_for_results() -> Iterator[None]:
    """Point file descriptor 1 at stderr while a command runs, keeping ``sys.stdout`` for our results.

    Libraries that write to the C-level stdout (Open3D's coloured warnings, viser's banner) then cannot
    break ``--json`` output. In-process callers whose stdout is not descriptor 1 (pytest's capsys) are left as is.
    """
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        fd = -1
    if fd != 1:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    real = sys.stdout
    sys.stdout = open(saved, "w", encoding=real.encoding, errors=real.errors, buffering=1, closefd=False)
    try:
        yield
    finally:
        sys.stdout.flush()
        sys.stdout = real
        os.dup2(saved, 1)
        os.close(saved)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``uvbot``; returns the exit code (see ``EXIT_FAIL``; 2 for bad input)."""
    with _stdout_for_results(), sigterm_as_interrupt():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "plan":
            _check_plan_args(args)
        from app.history.commands import run_history, run_verify

        commands = {"dose": _cmd_dose, "plan": _cmd_plan, "serve": _cmd_serve, "warm-up": _cmd_warm_up,
                    "history": run_history, "verify": run_verify}  # fmt: skip
        command = commands.get(args.command)
        if command is not None:
            return command(args)
        if args.command in ("robot", "sim-robot"):
            from app.ros.cli import run_robot_command

            return run_robot_command(args)
        from app.sensors.cli import run_sensors

        return run_sensors(args)
    except UvAppError as exc:
        print(f"uvbot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"uvbot {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a fault: one line, no traceback (UVBOT_TRACEBACK=1 shows it)
        if os.environ.get("UVBOT_TRACEBACK"):
            raise
        print(f"uvbot {args.command}: fault: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAULT


if __name__ == "__main__":
    sys.exit(main())
