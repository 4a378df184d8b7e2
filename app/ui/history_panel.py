"""The History folder: past jobs and their verdicts; open one to see its certificate's picture, download its PDF."""

from __future__ import annotations

import io
import logging
from typing import Any, cast

import numpy as np
import viser
from PIL import Image

from app.exceptions import InputError
from app.ui.panel import guarded, notify_error

log = logging.getLogger(__name__)
NONE = "—"


def jobs_markdown(rows: list[dict[str, Any]]) -> str:
    """A short table of jobs (newest first)."""
    if not rows:
        return "No jobs recorded yet."
    lines = ["| job | when (UTC) | surface | verdict | decision |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['id']} | {r['created_utc'][:16].replace('T', ' ')} | {r['surface'][:22]} |"
            f" {(r['verdict'] or NONE).upper()} | {r['decision'] or 'not approved'} |"
        )
    return "\n".join(lines)


def job_label(r: dict[str, Any]) -> str:
    """The dropdown's label of a job."""
    return f"#{r['id']} · {r['surface'][:24]} · {(r['verdict'] or NONE).upper()}"


class HistoryPanel:
    """Lists the station's recorded jobs; shows and serves one job's certificate."""

    def __init__(self, server: viser.ViserServer, station: Any) -> None:
        """Build the folder (collapsed) for a ``app.history.station.Station``."""
        gui = server.gui
        self.station = station
        self._ids: dict[str, int] = {}
        with gui.add_folder("History", expand_by_default=False):
            self.gui_table = gui.add_markdown("")
            self.gui_job = cast("viser.GuiDropdownHandle[str]", gui.add_dropdown("Job", (NONE,)))
            self.gui_open = gui.add_button("Open job")
            self.gui_details = gui.add_markdown("")
            self.gui_image = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="dose certificate", visible=False)
            self.gui_download = gui.add_button("Download certificate (PDF)", disabled=True)
        self.gui_open.on_click(guarded("Open job", self.open_selected))
        self.gui_download.on_click(self._download)
        self.opened: int | None = None

    def refresh(self) -> None:
        """Re-read the latest jobs."""
        try:
            rows = self.station.jobs()
        except Exception:
            log.exception("history unavailable")
            self.gui_table.content = "History unavailable (see the server log)."
            return
        self.gui_table.content = jobs_markdown(rows)
        self._ids = {job_label(r): int(r["id"]) for r in rows}
        options = tuple(self._ids) or (NONE,)
        self.gui_job.options = options
        if self.gui_job.value not in options:
            self.gui_job.value = options[0]

    def open_selected(self) -> None:
        """Show the selected job's certificate picture and details."""
        job_id = self._ids.get(self.gui_job.value)
        if job_id is None:
            raise InputError("no job selected: the history is empty")
        self.open(job_id)

    def open(self, job_id: int) -> None:
        """Show one job."""
        job = self.station.job(job_id)
        png = self.station.job_file(job_id, "heatmap.png")
        fig = job.get("figures") or {}
        events = [f"{e['kind']}: {e['detail']}" for e in job.get("events", []) if e["kind"] != "arming"]
        self.gui_details.content = "  \n".join(
            [
                f"**#{job_id} · {job['surface']}** · {job['robot']} · {(job['verdict'] or NONE).upper()}"
                f" · min {fig.get('min_dose_j_per_m2') or 0:.1f} J/m² (D_req {job['required_dose_j_per_m2']:.1f})",
                f"decision: {job['decision'] or 'not approved'}"
                + (f" by {job['operator']}" if job["operator"] else "")
                + (f" — {job['decision_reason']}" if job["decision_reason"] else ""),
                *(f"<small>{e}</small>" for e in events[:6]),
            ]
        )
        if png is not None:
            self.gui_image.image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        self.gui_image.visible = png is not None
        self.opened = job_id
        self.gui_download.disabled = self.station.job_file(job_id, "certificate.pdf") is None

    def _download(self, event: viser.GuiEvent) -> None:
        if event.client is None or self.opened is None:
            return
        try:
            pdf = self.station.job_file(self.opened, "certificate.pdf")
            if pdf is None:
                raise InputError(f"job {self.opened} has no certificate (its report folder is gone)")
            event.client.send_file_download(f"uvbot_job{self.opened}_certificate.pdf", pdf)
        except Exception as exc:
            notify_error(event.client, "Download certificate", exc)
