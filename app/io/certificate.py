"""The dose certificate: one A4 page (PDF, and the same figure as the report's PNG) drawn with matplotlib.

It is drawn from the report folder's own files (``report.json`` and the dose map ``.npz``), so the page
shows exactly what the folder holds: the dose map to scale with the region's outline, objects outlined,
the colour bar with D_req marked and under-dosed (and, when the verdict provides them, unreachable) cells
marked; the job's parameters, events and verdict; the sign-off; the SHA-256 of the data files.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from app.io.manifest import data_sha256, write_manifest

FloatArray = npt.NDArray[np.float64]
PAGE_IN = (8.27, 11.69)
"""A4 portrait [in]."""
PNG_DPI = 110
CERTIFICATE = "certificate.pdf"
PICTURE = "heatmap.png"
UNDER_RGB = "#e01e3c"
UNREACHABLE_RGB = "#7a7a7a"
OBJECT_HEIGHT_M = 0.02
"""Surface points higher than this above the plane are objects standing on it (as the verdict's support band)."""


def _grid_frame(npz: Any) -> tuple[FloatArray, tuple[int, int], float]:
    T = np.asarray(npz["T_world_grid"], dtype=np.float64)
    rows, cols = (int(v) for v in np.asarray(npz["grid_shape"]).reshape(2))
    return np.asarray(np.linalg.inv(T), dtype=np.float64), (rows, cols), float(np.asarray(npz["grid_cell_m"]))


def _to_grid(T_grid_world: FloatArray, points_m: FloatArray) -> FloatArray:
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    return p @ T_grid_world[:3, :3].T + T_grid_world[:3, 3]


def _status(report: dict[str, Any]) -> tuple[str, str]:
    """The headline and its colour."""
    so = report.get("sign_off")
    if so is None:
        return "NOT APPROVED — no sign-off", "#b00020"
    d = so["decision"]
    colour = {"approved": "#1b7f1b", "rejected": "#b00020"}.get(d, "#c25e00")
    return f"{d.upper()} by {so['operator']}", colour


def _draw_map(ax: Any, fig: Any, report: dict[str, Any], npz: Any) -> None:
    d_req = float(report["required_dose_j_per_m2"])
    T_gw, (rows, cols), cell = _grid_frame(npz)
    dose = np.asarray(npz["grid_dose_j_per_m2"], dtype=np.float64).reshape(rows, cols)
    inside = np.asarray(npz["grid_inside"], dtype=bool).reshape(rows, cols)
    extent = (-cell / 2, (cols - 0.5) * cell, -cell / 2, (rows - 0.5) * cell)
    shown = np.where(inside, dose, np.nan)
    img = ax.imshow(shown, origin="lower", extent=extent, cmap="viridis", vmin=0.0, vmax=2.0 * d_req,
                    interpolation="nearest")  # fmt: skip
    ax.imshow(np.where(inside, np.nan, dose), origin="lower", extent=extent, cmap="viridis", vmin=0.0,
              vmax=2.0 * d_req, alpha=0.25, interpolation="nearest")  # fmt: skip
    rr, cc = np.mgrid[0:rows, 0:cols]
    judged = report.get("executed", report.get("predicted", {})).get("judged_on", "")
    if "surface_points_m" in npz and judged == "real surface points":
        _mark_surface(ax, npz, T_gw, d_req)
    else:
        under = inside & (dose < d_req)
        if under.any():
            ax.scatter(cc[under] * cell, rr[under] * cell, s=4, marker="x", c=UNDER_RGB, linewidths=0.6,
                       label=f"below D_req ({int(under.sum())} cells)")  # fmt: skip
        if "grid_unreachable" in npz:
            unreach = np.asarray(npz["grid_unreachable"], dtype=bool).reshape(rows, cols) & inside
            if unreach.any():
                ax.scatter(cc[unreach] * cell, rr[unreach] * cell, s=5, marker="s", c=UNREACHABLE_RGB,
                           label=f"unreachable ({int(unreach.sum())} cells)")  # fmt: skip
    corners = report.get("region_corners_world_m")
    if corners:
        uv = _to_grid(T_gw, np.asarray(corners))
        ring = np.vstack([uv, uv[:1]])
        ax.plot(ring[:, 0], ring[:, 1], color="black", lw=1.4, label="marked region")
    if "surface_points_m" in npz:
        sp = _to_grid(T_gw, np.asarray(npz["surface_points_m"]))
        obj = sp[:, 2] > OBJECT_HEIGHT_M
        if obj.any():
            mask = np.zeros((rows, cols), dtype=float)
            c = np.clip(np.round(sp[obj, 0] / cell).astype(int), 0, cols - 1)
            r = np.clip(np.round(sp[obj, 1] / cell).astype(int), 0, rows - 1)
            mask[r, c] = 1.0
            if rows > 1 and cols > 1:
                ax.contour(cc * cell, rr * cell, mask, levels=[0.5], colors="white", linewidths=1.0,
                           linestyles="--")  # fmt: skip
                ax.plot([], [], color="white", ls="--", lw=1.0, label="objects on the surface")
    ax.set_xlabel("u along the surface [m]")
    ax.set_ylabel("v along the surface [m]")
    ax.set_aspect("equal")
    ax.set_facecolor("#f4f4f4")
    from mpl_toolkits.axes_grid1 import make_axes_locatable

    bar = fig.colorbar(img, cax=make_axes_locatable(ax).append_axes("right", size="4%", pad=0.12))
    bar.set_label(f"dose [J/m²]   (red line: D_req = {d_req:.1f} J/m²)")
    bar.ax.axhline(d_req, color="red", lw=2.5)
    ax.legend(loc="upper right", fontsize=6, framealpha=0.8, facecolor="#bbbbbb")


def _mark_surface(ax: Any, npz: Any, T_grid_world: FloatArray, d_req: float) -> None:
    """Under-dosed (and, when given, unreachable) points of the real surface the verdict was judged on."""
    uv = _to_grid(T_grid_world, np.asarray(npz["surface_points_m"]))
    inside = np.asarray(npz["surface_inside"], dtype=bool)
    under = inside & (np.asarray(npz["surface_dose_j_per_m2"]) < d_req)
    unreach = np.zeros_like(inside)
    if "surface_unreachable" in npz:
        unreach = np.asarray(npz["surface_unreachable"], dtype=bool) & inside
        if unreach.any():
            ax.scatter(uv[unreach, 0], uv[unreach, 1], s=4, marker="s", c=UNREACHABLE_RGB,
                       label=f"unreachable ({int(unreach.sum())} surface points)")  # fmt: skip
    under &= ~unreach
    if under.any():
        ax.scatter(uv[under, 0], uv[under, 1], s=3, marker="x", c=UNDER_RGB, linewidths=0.5,
                   label=f"below D_req ({int(under.sum())} surface points)")  # fmt: skip


def _fmt_s(seconds: float | None) -> str:
    if seconds is None:
        return "—"
    m, s = divmod(float(seconds), 60.0)
    return f"{int(m)} min {s:.0f} s" if m >= 1 else f"{s:.1f} s"


def _lines(report: dict[str, Any], hashes: dict[str, str]) -> tuple[list[str], list[str], list[str]]:
    """(parameters, verdict and sign-off, events and hashes) as text lines."""
    job = report.get("job", {})
    judged = report.get("executed", report.get("predicted", {}))
    pathogen = report.get("pathogen") or {}
    lamp = report.get("lamp", {})
    params = [
        f"Surface: {job.get('surface', '—')}",
        f"Pathogen: {pathogen.get('name', 'custom rate constant')}",
        f"k = {report['k_m2_per_j']:.4g} m²/J   reduction {report['reduction_percent']:g} %",
        f"D_req = {report['required_dose_j_per_m2']:.1f} J/m²",
        f"Lamp: {lamp.get('name', '—')} ({lamp.get('wavelength_nm', 0):.0f} nm),"
        f" {job.get('lamp_hours_before', 0.0):.2f} h before this job",
        f"Height: {report.get('height_m', 0.0) * 100:.0f} cm   speed rule {report.get('speed_rule')}",
        f"Robot: {job.get('robot', 'sim')}",
        f"Start: {job.get('started_utc') or '—'}",
        f"End: {job.get('ended_utc') or '—'}",
        f"Duration: {_fmt_s(judged.get('duration_s'))}   lamp on {_fmt_s(job.get('lamp_on_s'))}",
        f"Interruptions: {job.get('interruptions', 0)}",
    ]
    verdict = report.get("verdict", "fail").upper()
    so = report.get("sign_off")
    outcome = [
        f"Verdict: {verdict}" + (f" ({report['verdict_reason']})" if report.get("verdict_reason") else ""),
        f"min {judged.get('min_dose_j_per_m2', 0):.1f}   mean {judged.get('mean_dose_j_per_m2', 0):.1f}"
        f"   max {judged.get('max_dose_j_per_m2', 0):.1f} J/m²",
        f"Coverage {100 * judged.get('coverage_fraction', 0):.2f} % of the region at ≥ D_req"
        f" (judged on the {judged.get('judged_on', 'region grid')})",
        f"Area below D_req: {judged.get('failing_area_m2', 0) * 1e4:.1f} cm²",
        "",
        f"Operator: {so['operator']}" if so else "Operator: — (not signed)",
        f"Decision: {so['decision']} at {so['at_utc']}" if so else "Decision: not approved",
    ]
    if so and so.get("reason"):
        outcome.append(f"Reason: {so['reason']}")
    events = [
        f"{(e.get('at_utc') or '')[:19]}  {e['kind']}: {e['detail']}"
        for e in job.get("events", [])
        if e["kind"] not in ("arming",)
    ]
    tail = ["Events:", *(events[:8] or ["(none recorded)"])]
    if len(events) > 8:
        tail.append(f"… and {len(events) - 8} more (report.json)")
    tail += ["", "SHA-256 of the data files:", *(f"{h}  {name}" for name, h in hashes.items())]
    return params, outcome, tail


def render_certificate(report: dict[str, Any], npz: Any, hashes: dict[str, str], *, fmt: str) -> bytes:
    """The certificate page as PDF (``fmt="pdf"``) or PNG bytes."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=PAGE_IN)
    title, colour = _status(report)
    fig.text(0.06, 0.965, "UV-C disinfection certificate", fontsize=16, weight="bold")
    fig.text(0.06, 0.94, title, fontsize=12, weight="bold", color=colour)
    fig.text(0.94, 0.965, f"verdict {report.get('verdict', 'fail').upper()}", fontsize=14, weight="bold",
             ha="right", color="#1b7f1b" if report.get("verdict") == "pass" else "#b00020")  # fmt: skip
    ax = fig.add_axes((0.1, 0.55, 0.72, 0.36))
    _draw_map(ax, fig, report, npz)
    params, outcome, tail = _lines(report, hashes)
    fig.text(0.06, 0.50, "\n".join(params), fontsize=8.5, va="top", linespacing=1.5)
    fig.text(0.52, 0.50, "\n".join(outcome), fontsize=8.5, va="top", linespacing=1.5, wrap=True)
    fig.text(0.06, 0.245, "\n".join(tail), fontsize=6.5, va="top", family="monospace", linespacing=1.4)
    fig.text(0.06, 0.02, f"uvbot · report created {report.get('created_utc', '')}", fontsize=6, color="#777")
    buf = io.BytesIO()
    if fmt == "pdf":
        fig.savefig(buf, format="pdf", metadata={"Title": "UV-C disinfection certificate"})
    else:
        fig.savefig(buf, format="png", dpi=PNG_DPI)
    return buf.getvalue()


def write_certificate(folder: Path) -> dict[str, str]:
    """Draw the certificate of a report folder (certificate.pdf, heatmap.png) and write its SHA256SUMS.

    Returns:
        {file name: SHA-256} of every file of the folder.
    """
    import matplotlib

    from app.io.font_cache import cached_font_subsets, font_cache_dir

    folder = Path(folder)
    report = json.loads((folder / "report.json").read_text())
    name = "dose_executed.npz" if (folder / "dose_executed.npz").is_file() else "dose_predicted.npz"
    hashes = data_sha256(folder)
    with (
        np.load(folder / name) as npz,
        matplotlib.rc_context({"pdf.fonttype": 42, "font.family": "DejaVu Sans"}),
        cached_font_subsets(font_cache_dir()),  # the PDF's font subsets, cut once (app/io/font_cache.py)
    ):
        for fmt, fname in (("pdf", CERTIFICATE), ("png", PICTURE)):
            _replace_bytes(folder / fname, render_certificate(report, npz, hashes, fmt=fmt))
    return write_manifest(folder)


def _replace_bytes(path: Path, data: bytes) -> None:
    """Write a file aside, then rename it over the old one (a reader never sees half a certificate)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
