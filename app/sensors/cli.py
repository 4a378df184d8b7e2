"""`uvbot sensors`: read the UV sensor array (or replay a recording) and report each sensor's dose."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.exceptions import InputError, UvAppError
from app.sensors.recordings import SensorReplay, read_sensor_csv, recording_from_reader, replay_chunks, write_sensor_csv
from app.sensors.serial_reader import PORT_HELP, SensorArrayReader, SensorSnapshot
from app.sensors.stream import MODES
from app.signals import sigterm_as_interrupt

PROG = "uvbot sensors"
EXIT_FAIL = 3
"""Exit code of a run that read fine but failed --required (as ``uvbot plan``'s FAIL verdict)."""


def add_sensors_parser(subparsers: argparse._SubParsersAction[Any]) -> argparse.ArgumentParser:
    """Add the ``sensors`` subcommand to a ``uvbot`` parser; its ``func`` default is :func:`run_sensors`."""
    p = subparsers.add_parser(
        "sensors",
        help="read the UV sensor array (or replay a recording) and print each sensor's dose",
        description="Read the UV sensor array's line stream and print each sensor's final dose, with pass/fail "
        "against --required. Exit code 0: read (and passed), 3: a sensor is below --required, 2: bad input,"
        " 1: a fault (the CSV could not be written).",
    )
    src = p.add_argument_group("source")
    src.add_argument("--port", help=f"serial port: {PORT_HELP}")
    src.add_argument("--replay", metavar="FILE.csv", help="play a recorded run through a pseudo-terminal instead")
    src.add_argument("--speed", type=float, default=1.0, help="replay speed: 1 = recorded pace (default), 20 = faster")
    p.add_argument("--baud", type=int, default=19200, help="baud rate (default 19200, the paper's board)")
    p.add_argument("--count", type=int, default=15, help="sensors per line (default 15)")
    p.add_argument("--mode", choices=MODES, default="dose", help="lines hold cumulative doses (default) or irradiance")
    p.add_argument("--unit", help="printed unit: J/m2 or mJ/cm2 (dose), mW/cm2 (default) or W/m2 (irradiance)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C, or replay end)")
    p.add_argument("--required", type=float, metavar="D", help="required dose D_req [J/m²] for pass/fail")
    p.add_argument("--csv", metavar="OUT", help="export the run (time and each sensor's dose per line) to CSV")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=run_sensors)
    return p


def _check_args(args: argparse.Namespace) -> None:
    if (args.port is None) == (args.replay is None):
        raise InputError("give exactly one of --port PORT or --replay FILE.csv")
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise InputError(f"--duration {args.duration} is not allowed: it must be a number of seconds > 0")
    if args.required is not None and not (args.required > 0 and math.isfinite(args.required)):
        raise InputError(f"--required {args.required} is not allowed: it must be a dose in J/m² > 0")
    if not (args.speed > 0):
        raise InputError(f"--speed {args.speed} is not allowed: it must be > 0 (1 = recorded pace, 20 = faster)")
    if not (1 <= args.count <= 256):
        raise InputError(f"--count {args.count} is not allowed: it must be the number of sensors per line, 1..256")
    if args.csv is not None and not Path(args.csv).resolve().parent.is_dir():
        raise InputError(f"--csv {args.csv}: the folder {Path(args.csv).resolve().parent} does not exist")


def _read(args: argparse.Namespace) -> tuple[SensorArrayReader, str]:
    """Read the stream until the duration, the replay's end or Ctrl-C; returns the stopped reader."""
    replay = None
    if args.replay is not None:
        replay = SensorReplay(replay_chunks(read_sensor_csv(args.replay)), speed=args.speed)
        url, source = replay.device_path, f"replay of {args.replay} at {args.speed:g}×"
    else:
        url, source = args.port, args.port
    reader = SensorArrayReader(url, baud=args.baud, count=args.count, mode=args.mode, unit=args.unit, label=source)
    try:
        reader.start()
        with contextlib.suppress(KeyboardInterrupt), sigterm_as_interrupt():  # Ctrl-C or SIGTERM: stop, report
            _wait(args, replay, reader)
    finally:
        reader.stop()
        if replay is not None:
            replay.stop()
    return reader, source


def _wait(args: argparse.Namespace, replay: SensorReplay | None, reader: SensorArrayReader) -> None:
    """Until the replay's end, the duration, or (raised from here) Ctrl-C / SIGTERM."""
    if replay is not None:
        replay.start()
        limit = args.duration if args.duration is not None else replay.duration_s + 5.0
        replay.wait(limit)
        reader.wait_for_lines(replay.expected_lines, max(0.0, limit - replay.duration_s) + 1.0)
    else:
        if args.duration is None and not args.json:
            print(f"{PROG}: reading {args.port} until Ctrl-C ...", file=sys.stderr)
        deadline = time.monotonic() + (args.duration if args.duration is not None else math.inf)
        while time.monotonic() < deadline:
            time.sleep(min(0.1, max(0.0, deadline - time.monotonic())))


def _result(args: argparse.Namespace, snap: SensorSnapshot, source: str) -> dict[str, object]:
    dose = snap.dose_j_per_m2
    below = None if args.required is None else (dose < args.required)
    return {
        "source": source,
        "mode": args.mode,
        "count": snap.count,
        "lines_ok": snap.lines_ok,
        "lines_bad": snap.lines_bad,
        "resets": snap.resets,
        "resyncs": snap.resyncs,
        "disconnects": snap.disconnects,
        "reconnects": snap.reconnects,
        "dose_j_per_m2": [round(float(x), 4) for x in dose],
        "min_j_per_m2": round(float(dose.min()), 4),
        "mean_j_per_m2": round(float(dose.mean()), 4),
        "max_j_per_m2": round(float(dose.max()), 4),
        "required_j_per_m2": args.required,
        "below_required": None if below is None else [int(i) + 1 for i in np.flatnonzero(below)],
        "passed": None if below is None else not bool(below.any()),
        "csv": args.csv,
    }


def _print_table(res: dict[str, object]) -> None:
    dose = res["dose_j_per_m2"]
    req = res["required_j_per_m2"]
    assert isinstance(dose, list)
    print(
        f"UV sensors, {res['source']}: {res['lines_ok']} lines ok, {res['lines_bad']} bad, "
        f"{res['resets']} board resets, {res['reconnects']} reconnects"
    )
    print("sensor  dose J/m²" + (f"  vs {req:g} J/m²" if req is not None else ""))
    for i, d in enumerate(dose):
        mark = "" if req is None else ("  pass" if d >= req else "  FAIL")
        print(f"{i + 1:6d}  {d:9.2f}{mark}")
    line = f"min {res['min_j_per_m2']:.2f}  mean {res['mean_j_per_m2']:.2f}  max {res['max_j_per_m2']:.2f} J/m²"
    if req is not None:
        low = res["below_required"]
        assert isinstance(low, list)
        line += (
            f" — all {len(dose)} sensors ≥ {req:g} J/m²: PASS"
            if not low
            else f" — {len(low)} sensors below {req:g} J/m² ({', '.join(f'#{i}' for i in low)}): FAIL"
        )
    print(line)
    if res["csv"]:
        print(f"exported {res['csv']}")


def run_sensors(args: argparse.Namespace) -> int:
    """Run ``uvbot sensors``; returns the exit code (0 ok/passed, 3 below --required, 2 bad input, 1 fault)."""
    try:
        _check_args(args)
        reader, source = _read(args)
        snap = reader.snapshot()
        snap.raise_if_unusable()
        res = _result(args, snap, source)
    except UvAppError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    csv_error = None
    if args.csv is not None:
        try:
            write_sensor_csv(args.csv, recording_from_reader(reader), comment=f"{PROG} {source}")
        except UvAppError as exc:  # the doses were read: print them all the same
            csv_error, res["csv"] = exc, None
    if args.json:
        print(json.dumps(res))
    else:
        _print_table(res)
    if csv_error is not None:
        print(f"{PROG}: error: {csv_error}", file=sys.stderr)
        return 1
    return EXIT_FAIL if res["passed"] is False else 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry for testing: ``python -m app.sensors.cli sensors --port ...``."""
    parser = argparse.ArgumentParser(prog="uvbot")
    sub = parser.add_subparsers(dest="command", required=True)
    add_sensors_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
