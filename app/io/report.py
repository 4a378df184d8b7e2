"""Run reports at the edge: report.json, dose maps (.npz), a heat-map PNG and a CSV of cells, one whole folder."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.formats.lamp_files import lamp_to_dict
from app.io.report_folder import check_out_dir, staged_folder

if TYPE_CHECKING:  # the job package loads the planners: for the signatures only
    from app.job import DoseMaps, ExecutionResult, JobPlan


def _verdict_block(maps: DoseMaps) -> dict[str, Any]:
    v = maps.verdict
    out = v.to_dict()
    out["judged_on"] = "real surface points" if maps.surface_verdict is not None else "region grid on the plane"
    out["grid"] = maps.grid_verdict.to_dict()
    if maps.surface_verdict is not None:
        out["surface"] = maps.surface_verdict.to_dict()
    return out


def build_report(
    plan: JobPlan,
    result: ExecutionResult | None = None,
    *,
    supervisor: str | None = None,
    note: str = "",
    sensors: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The JSON-ready report of a job (``result`` None: the plan alone).

    ``verdict`` is "pass" only if every cell of the region reached D_req in the executed map (the
    predicted one when not executed).
    """
    req = plan.request
    robot = plan.robot
    judged = result.executed if result is not None else plan.predicted
    v = judged.verdict
    report: dict[str, Any] = {
        "created_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "pathogen": None
        if plan.pathogen is None
        else {
            "name": plan.pathogen.name,
            "medium": plan.pathogen.medium,
            "wavelength_nm": plan.pathogen.wavelength_nm,
            "reference": plan.pathogen.reference,
        },
        "k_m2_per_j": plan.k_m2_per_j,
        "reduction_percent": req.reduction_percent,
        "required_dose_j_per_m2": plan.required_dose_j_per_m2,
        "lamp": lamp_to_dict(plan.lamp),
        "height_m": req.height_m,
        "speed_rule": req.speed_rule,
        "safety_margin": req.safety_margin,
        "speed_m_per_s": plan.speed_m_per_s,
        "lane_spacing_m": plan.lane_spacing_m,
        "path_length_m": plan.path_length_m,
        "planned_duration_s": plan.planned_duration_s,
        "plane_rms_m": plan.region.plane.rms_m,
        "region_area_m2": plan.region.area_m2,
        "region_corners_world_m": np.asarray(plan.region.corners_world_m).tolist(),
        "reachable_fraction": 1.0 if robot is None else robot.reachable_fraction,
        "base_poses_xy_yaw": [] if robot is None else [list(p) for p in robot.base_poses_xy_yaw],
        "parts": len(plan.coverage),
        "base_motion": "none" if robot is None else robot.mode,
        "lane_speeds_m_per_s": [ln.speed_m_per_s for c in plan.coverage for ln in c.lanes],
        "warnings": list(plan.warnings),
        "notes": list(plan.notes),
        "predicted": _verdict_block(plan.predicted),
        "planning_time_s": plan.planning_time_s,
    }
    if result is not None:
        report["executed"] = {
            **_verdict_block(result.executed),
            "duration_s": result.duration_s,
            "stopped_early": result.stopped_early,
            "notes": list(result.notes),
        }
    if sensors is not None:
        report["sensors"] = sensors
    report["verdict"] = "pass" if v.passed and not (result is not None and result.stopped_early) else "fail"
    report["failing_area_m2"] = v.failing_area_m2
    if result is not None and result.stopped_early:
        report["verdict_reason"] = "execution was stopped before the end"
    if sensors is not None:
        below = [s["sensor"] for s in sensors.get("sensors", []) if s.get("below_required")]
        if below:
            report["verdict_notes"] = [f"UV sensor(s) {below} measured less than D_req"]
    if supervisor is not None:
        report["supervisor"] = {
            "decision": supervisor,
            "note": note,
            "at_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        }
    return report


def _write_bytes(path: Path, data: bytes) -> None:
    """Write a file of a stage folder and make it reach the disk (a full disk raises here, not later)."""
    with path.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def json_safe(value: Any) -> Any:
    """``value`` with numpy scalars and arrays as Python ones and non-finite floats as None (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def report_json(report: dict[str, Any], *, indent: int | None = None) -> str:
    """The report as strict JSON: never ``Infinity`` or ``NaN`` (a non-finite figure is ``null``)."""
    return json.dumps(json_safe(report), indent=indent, allow_nan=False)


def _npz_bytes(maps: DoseMaps) -> bytes:
    arrays: dict[str, np.ndarray] = {
        "grid_points_m": maps.grid.points_m,
        "grid_dose_j_per_m2": maps.grid_dose_j_per_m2,
        "grid_inside": maps.grid.region_mask,
        "grid_shape": np.asarray(maps.grid.grid_shape or (0, 0)),
        "grid_cell_m": np.asarray(maps.grid.cell_m or 0.0),
        "T_world_grid": maps.grid.T_world_grid if maps.grid.T_world_grid is not None else np.eye(4),
    }
    if maps.surface is not None and maps.surface_dose_j_per_m2 is not None:
        arrays.update(
            surface_points_m=maps.surface.points_m,
            surface_normals=maps.surface.normals,
            surface_area_m2=maps.surface.area_m2,
            surface_dose_j_per_m2=maps.surface_dose_j_per_m2,
            surface_inside=maps.surface.region_mask,
        )
        if maps.surface.unreachable is not None:  # the report's picture marks them apart (issue 13)
            arrays["surface_unreachable"] = maps.surface.unreachable
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # pyright: ignore[reportArgumentType]
    return buf.getvalue()


def _cells_csv(maps: DoseMaps, required_dose_j_per_m2: float) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["x_m", "y_m", "z_m", "dose_j_per_m2", "inside_region", "below_required", "source", "status"])
    for p, d, inside in zip(maps.grid.points_m, maps.grid_dose_j_per_m2, maps.grid.region_mask, strict=True):
        below = bool(inside and d < required_dose_j_per_m2)
        status = "outside" if not inside else "below_required" if below else "dosed"
        w.writerow([f"{p[0]:.4f}", f"{p[1]:.4f}", f"{p[2]:.4f}", f"{d:.3f}", int(inside), int(below), "grid", status])
    # The real surface's points (the verdict's when there is a world model): dosed, below D_req though a lamp
    # can light them (a plan failure), unreachable by light (reported apart), or an object's (shown apart).
    if maps.surface is not None and maps.surface_dose_j_per_m2 is not None:
        region = maps.surface.region_mask
        lost = maps.surface.unreachable if maps.surface.unreachable is not None else np.zeros_like(region)
        for k, (p, d) in enumerate(zip(maps.surface.points_m, maps.surface_dose_j_per_m2, strict=True)):
            below = bool(region[k] and not lost[k] and d < required_dose_j_per_m2)
            status = ("object" if not region[k] else "unreachable_by_light" if lost[k]
                      else "below_required" if below else "dosed")  # fmt: skip
            w.writerow([f"{p[0]:.4f}", f"{p[1]:.4f}", f"{p[2]:.4f}", f"{d:.3f}", int(region[k]), int(below), "surface",
                        status])  # fmt: skip
    return buf.getvalue().encode()


def _heatmap_png(maps: DoseMaps, required_dose_j_per_m2: float) -> bytes:
    from app.io.dose_image import HeatmapStyle, grid_image, png_bytes

    return png_bytes(
        grid_image(maps.grid, maps.grid_dose_j_per_m2, HeatmapStyle(required_dose_j_per_m2=required_dose_j_per_m2))
    )


def _write_files(
    folder: Path, plan: JobPlan, result: ExecutionResult | None, report: dict[str, Any], *, images: bool
) -> None:
    required_dose_j_per_m2 = plan.required_dose_j_per_m2
    _write_bytes(folder / "dose_predicted.npz", _npz_bytes(plan.predicted))
    final = result.executed if result is not None else plan.predicted
    if result is not None:
        _write_bytes(folder / "dose_executed.npz", _npz_bytes(result.executed))
    if images:
        _write_bytes(folder / "cells.csv", _cells_csv(final, required_dose_j_per_m2))
    _write_bytes(folder / "report.json", report_json(report, indent=2).encode())
    if images:  # the certificate (PDF) and its picture (heatmap.png) are drawn from the files just written
        from app.io.certificate import write_certificate

        write_certificate(folder)


def write_report(
    out_dir: Path,
    plan: JobPlan,
    result: ExecutionResult | None = None,
    report: dict[str, Any] | None = None,
    *,
    images: bool = True,
) -> dict[str, Any]:
    """Write a job's report folder ``out_dir`` whole: built beside it, then swapped in (see app.io.report_folder).

    The files: report.json, dose_predicted.npz (+ dose_executed.npz), and with ``images`` a CSV of cells,
    the dose certificate (certificate.pdf, the same page as heatmap.png) and SHA256SUMS. An earlier
    report in ``out_dir`` is replaced as a whole (no stale dose_executed.npz beside a plan-only report).

    Returns:
        The report as written (strict JSON values: a non-finite figure is None).

    Raises:
        InputError: ``out_dir`` cannot take a report (see :func:`check_out_dir`).
    """
    check_out_dir(Path(out_dir))
    report = build_report(plan, result) if report is None else report
    with staged_folder(Path(out_dir)) as stage:
        _write_files(stage, plan, result, report, images=images)
    return json_safe(report)


def write_report_folder(parent: Path, plan: JobPlan, result: ExecutionResult | None, report: dict[str, Any]) -> Path:
    """A new report folder ``parent/<UTC time>_<decision>``, published atomically (built aside, then renamed)."""
    parent = Path(parent)
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%S_%fZ")
    decision = report.get("supervisor", {}).get("decision", "report")
    final = parent / f"{stamp}_{decision}"
    with staged_folder(final) as stage:
        _write_files(stage, plan, result, report, images=True)
    return final
