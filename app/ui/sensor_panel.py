"""UV sensor panel: connect to the sensor bar (or the demo's simulated one), live measured vs model bars, CSV export.

The simulated bar (port "simulated") prints the board's protocol on a pseudo-terminal and is read through
pyserial like the real board. It sees the planned lamp path at the executing robot's clock (the
simulator's joint-state stream is not exposed pose by pose); the model's bars come from the same
accumulator as the dose map (``predicted_sensor_dose_j_per_m2``), fed the planned path up to the robot's time,
and the executed path at the end.
"""

from __future__ import annotations

import logging
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import plotly.graph_objects as go
import viser

from app.dose.sensor_compare import SensorComparison, compare_sensors, predicted_sensor_dose_j_per_m2
from app.exceptions import InputError
from app.sensors.recordings import recording_from_reader, write_sensor_csv
from app.sensors.serial_reader import SensorArrayReader
from app.sensors.sim_bar import SimulatedSensorArray, default_sensor_bar
from app.ui.panel import wire
from app.ui.session import Phase, Session

log = logging.getLogger(__name__)

SIMULATED = "simulated"
REFRESH_HZ = 2.0
FloatArray = npt.NDArray[np.float64]


class _RobotClock:
    """Simulated time for the virtual board: the robot's time in the current run, after all earlier runs."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.offset_s = 0.0
        self._seen: Any = None

    def __call__(self) -> float:
        ex = self.session.execution
        if ex is None:
            return self.offset_s
        if ex is not self._seen:  # a new run: earlier runs' time is behind us
            if self._seen is not None:
                self.offset_s += float(self._seen.state.robot_time_s)
            self._seen = ex
        return self.offset_s + float(ex.state.robot_time_s)

    def lamp_state(self, time_s: float) -> tuple[FloatArray, FloatArray, bool]:
        """The lamp where the robot actually put it (FK of the simulated joint states)."""
        ex = self.session.execution
        if ex is None:
            return np.zeros(3), np.array([0.0, 0.0, -1.0]), False
        return ex.lamp_state_at(time_s - self.offset_s)


class SensorPanel:
    """The "UV sensors" folder and its live bar chart."""

    def __init__(self, server: viser.ViserServer, session: Session, *, bar_center_m: npt.ArrayLike) -> None:
        """Build the folder; the simulated bar lies along y through ``bar_center_m`` (the demo table's centre)."""
        self.server, self.session = server, session
        self.positions_m = default_sensor_bar(center_m=bar_center_m, direction=(0.0, 1.0, 0.0))
        self.reader: SensorArrayReader | None = None
        self.sim: SimulatedSensorArray | None = None
        self.clock = _RobotClock(session)
        self.comparison: SensorComparison | None = None
        self._stop = threading.Event()
        gui = server.gui
        with gui.add_folder("UV sensors", expand_by_default=False):
            self.gui_port = gui.add_text(
                "Port", initial_value=SIMULATED, hint="'simulated', a device, loop://, socket://"
            )
            self.gui_baud = gui.add_number("Baud", initial_value=19200, step=1)
            self.gui_count = gui.add_number("Sensors", initial_value=15, min=1, max=64, step=1)
            self.gui_connect = gui.add_button("Connect")
            self.gui_disconnect = gui.add_button("Disconnect", disabled=True)
            self.gui_export = gui.add_button("Export CSV", disabled=True)
            self.gui_status = gui.add_markdown("not connected")
            self.gui_plot = gui.add_plotly(self._figure(np.zeros(15), np.zeros(15), 1.0), aspect=0.7)
        wire(self.gui_connect, "Connect sensors", self.connect)
        wire(self.gui_disconnect, "Disconnect sensors", self.disconnect)
        self.gui_export.on_click(self._export)
        self.markers = server.scene.add_point_cloud(
            "/sensors/bar", self.positions_m.astype(np.float32) + np.array([0, 0, 0.004], np.float32), (255, 140, 0),
            point_size=0.015, visible=False,
        )  # fmt: skip
        self._thread = threading.Thread(target=self._refresh_loop, name="uvbot-sensors", daemon=True)
        self._thread.start()

    # ---- connect / disconnect -------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port (starting the simulated board first for "simulated")."""
        if self.reader is not None:
            raise InputError("already connected: disconnect first")
        port = self.gui_port.value.strip()
        count = int(self.gui_count.value)
        if port == SIMULATED:
            if count != len(self.positions_m):
                raise InputError(f"the simulated bar has {len(self.positions_m)} sensors; set Sensors to that")
            lamp = self._lamp()
            self.sim = SimulatedSensorArray(lamp, self.positions_m, self.clock.lamp_state, clock=self.clock).start()
            port = self.sim.device_path
        try:
            self.reader = SensorArrayReader(port, baud=int(self.gui_baud.value), count=count).start()
        except Exception:
            self._close_sim()
            raise
        self.markers.visible = self.sim is not None
        self.gui_connect.disabled, self.gui_disconnect.disabled, self.gui_export.disabled = True, False, False

    def disconnect(self) -> None:
        """Close the port (and stop the simulated board)."""
        if self.reader is not None:
            self.reader.stop()
        self.reader = None
        self._close_sim()
        self.markers.visible = False
        self.gui_connect.disabled, self.gui_disconnect.disabled = False, True
        self.gui_status.content = "not connected"

    def close(self) -> None:
        """Stop the refresh thread and disconnect."""
        self._stop.set()
        self.disconnect()

    def _close_sim(self) -> None:
        if self.sim is not None:
            self.sim.stop()
        self.sim = None

    def _lamp(self) -> Any:
        from app.formats.lamp_files import load_lamp

        return load_lamp(self.session.settings.lamp)

    # ---- live chart -----------------------------------------------------------------------------
    def predicted_j_per_m2(self, count: int) -> FloatArray:
        """The model at the sensors, from the lamp poses the robot actually made (so far, or the whole run)."""
        s = self.session
        if count != len(self.positions_m) or s.plan is None:
            return np.zeros(count)
        plan = s.plan
        if s.result is not None:
            return predicted_sensor_dose_j_per_m2(plan.lamp, s.result.executed_path, self.positions_m)
        if s.phase != Phase.EXECUTING or s.execution is None:
            return np.zeros(count)
        so_far = s.execution.executed_path_so_far()
        if so_far is None or so_far.times_s.size < 2:
            return np.zeros(count)
        return predicted_sensor_dose_j_per_m2(plan.lamp, so_far, self.positions_m)

    def _refresh_loop(self) -> None:
        while not self._stop.wait(1.0 / REFRESH_HZ):
            if self.reader is None:
                continue
            try:
                self.refresh()
            except Exception:
                log.exception("sensor panel refresh failed")

    def refresh(self) -> None:
        """Read a snapshot, compare with the model and D_req, redraw the bars and the status line."""
        reader = self.reader
        if reader is None:
            return
        snap = reader.snapshot()
        required_dose_j_per_m2 = self.session.settings.required_dose_j_per_m2
        measured = snap.dose_j_per_m2
        predicted = self.predicted_j_per_m2(snap.count)
        self.comparison = compare_sensors(measured, predicted, required_dose_j_per_m2)
        below = int(self.comparison.below_required.sum())
        self.gui_status.content = (
            f"{'connected' if snap.connected else '**disconnected**'} · {snap.lines_ok} lines"
            f" ({snap.lines_bad} bad, {snap.resets} resets, {snap.reconnects} reconnects) · "
            f"{below} of {snap.count} below D_req"
            + (f"  \n<small>{snap.last_error}</small>" if snap.last_error else "")
        )
        self.gui_plot.figure = self._figure(measured, predicted, required_dose_j_per_m2)

    @staticmethod
    def _figure(measured: FloatArray, predicted: FloatArray, required_dose_j_per_m2: float) -> go.Figure:
        x = np.arange(1, len(measured) + 1)
        fig = go.Figure(
            [
                go.Bar(x=x, y=measured, name="measured", marker_color="#1f77b4"),
                go.Bar(x=x, y=predicted, name="model", marker_color="#9ecae1"),
            ]
        )
        fig.add_hline(
            y=required_dose_j_per_m2,
            line_dash="dash",
            line_color="red",
            annotation_text=f"D_req {required_dose_j_per_m2:.1f}",
        )
        fig.update_layout(
            barmode="group", margin={"l": 30, "r": 10, "t": 10, "b": 30}, legend={"orientation": "h", "y": 1.1},
            xaxis_title="sensor", yaxis_title="dose [J/m²]",
        )  # fmt: skip
        return fig

    def _export(self, event: viser.GuiEvent) -> None:
        from app.ui.panel import notify_error

        try:
            if self.reader is None:
                raise InputError("connect the sensors first")
            path = Path(tempfile.mkdtemp(prefix="uvbot-sensors-")) / "sensors.csv"
            write_sensor_csv(path, recording_from_reader(self.reader))
            if event.client is not None:
                event.client.send_file_download("uv_sensors.csv", path.read_bytes())
        except Exception as exc:
            if not isinstance(exc, InputError):
                log.exception("sensor export failed")
            notify_error(event.client, "Export CSV", exc)
