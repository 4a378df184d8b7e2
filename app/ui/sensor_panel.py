"""UV sensor panel: connect to the sensor bar (or the demo's simulated one), live measured vs model bars, CSV export.

The bar lies on the planned region where ``sensor_bar_on_region`` puts it (through the region's centre along
the lanes; the CLI's ``--sensor-bar`` run places it the same way), fixed at "Connect". The simulated bar
(port "simulated") prints the board's protocol on a pseudo-terminal and is read through pyserial like the
real board; it sees the lamp where the executing robot actually put it (FK of the simulated joint states)
at the robot's clock. The model's bars come from the same accumulator as the dose map
(``predicted_sensor_dose_j_per_m2``), fed the executed lamp path so far, and the whole executed path at
the end.
"""

from __future__ import annotations

import logging
import tempfile
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import plotly.graph_objects as go
import viser

from app.dose.sensor_compare import SensorComparison, compare_sensors, predicted_sensor_dose_j_per_m2
from app.exceptions import InputError
from app.sensors.recordings import recording_from_reader, write_sensor_csv
from app.sensors.serial_reader import SensorArrayReader
from app.sensors.sim_bar import SimulatedSensorArray, sensor_bar_on_region
from app.ui.panel import wire
from app.ui.session import Phase, Session

if TYPE_CHECKING:
    from app.dose.lamp import Lamp
    from app.job import JobExecution

log = logging.getLogger(__name__)

SIMULATED = "simulated"
REFRESH_HZ = 2.0
FloatArray = npt.NDArray[np.float64]


class _RobotClock:
    """Simulated time for the virtual board: the robot's time in the current run, after all earlier runs."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.offset_s = 0.0
        self._seen: JobExecution | None = None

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

    def __init__(self, server: viser.ViserServer, session: Session) -> None:
        """Build the folder; the bar is placed on the planned region at "Connect"."""
        self.server, self.session = server, session
        self.positions_m: FloatArray | None = None
        """Where the bar lies, shape (N, 3) [m], world frame; None while connected without a plan (no model)."""
        self._markers: viser.PointCloudHandle | None = None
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
        self._thread = threading.Thread(target=self._refresh_loop, name="uvbot-sensors", daemon=True)
        self._thread.start()

    # ---- connect / disconnect -------------------------------------------------------------------
    def connect(self) -> None:
        """Open the port (starting the simulated board first for "simulated")."""
        if self.reader is not None:
            raise InputError("already connected: disconnect first")
        port = self.gui_port.value.strip()
        count = int(self.gui_count.value)
        plan = self.session.plan
        if port == SIMULATED and plan is None:
            raise InputError("plan a region first: the simulated bar lies on the planned region")
        self.positions_m = None if plan is None else sensor_bar_on_region(plan.region, count=count)
        if port == SIMULATED:
            assert self.positions_m is not None
            self.sim = SimulatedSensorArray(
                self._lamp(), self.positions_m, self.clock.lamp_state, clock=self.clock
            ).start()
            port = self.sim.device_path
        try:
            self.reader = SensorArrayReader(port, baud=int(self.gui_baud.value), count=count).start()
        except Exception:
            self._close_sim()
            raise
        self._show_markers()
        self.gui_connect.disabled, self.gui_disconnect.disabled, self.gui_export.disabled = True, False, False

    def disconnect(self) -> None:
        """Close the port (and stop the simulated board)."""
        if self.reader is not None:
            self.reader.stop()
        self.reader = None
        self._close_sim()
        if self._markers is not None:
            self._markers.remove()
            self._markers = None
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

    def _lamp(self) -> Lamp:
        from app.formats.lamp_files import load_lamp

        return load_lamp(self.session.settings.lamp)

    def _show_markers(self) -> None:
        """The bar's sensors as orange points just above the surface."""
        if self.positions_m is None:
            return
        self._markers = self.server.scene.add_point_cloud(
            "/sensors/bar", self.positions_m.astype(np.float32) + np.array([0, 0, 0.004], np.float32), (255, 140, 0),
            point_size=0.015,
        )  # fmt: skip

    # ---- live chart -----------------------------------------------------------------------------
    def predicted_j_per_m2(self, count: int) -> FloatArray:
        """The model at the sensors, from the lamp poses the robot actually made (so far, or the whole run)."""
        s, bar = self.session, self.positions_m
        if bar is None or count != len(bar) or s.plan is None:
            return np.zeros(count)
        plan = s.plan
        if s.result is not None:
            return predicted_sensor_dose_j_per_m2(plan.lamp, s.result.executed_path, bar)
        if s.phase != Phase.EXECUTING or s.execution is None:
            return np.zeros(count)
        so_far = s.execution.executed_path_so_far()
        if so_far is None or so_far.times_s.size < 2:
            return np.zeros(count)
        return predicted_sensor_dose_j_per_m2(plan.lamp, so_far, bar)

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
