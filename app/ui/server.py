"""The supervisor web app: one viser server, one session, views that render from it, callbacks that wire to it."""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import viser

from app import job
from app.dose.pathogens import find_pathogen
from app.exceptions import InputError, UvAppError
from app.formats.lamp_files import load_lamp
from app.geometry import rotation_to_wxyz
from app.job.ros_scene import load_job_scene, robot_backend, watch_area
from app.robot.kinematics import INITIAL_POSE, TUCK_POSE
from app.ui import memory
from app.ui.heatmap import HeatmapLayer, HeatmapStyle, legend_html
from app.ui.history_panel import HistoryPanel
from app.ui.listen import check_listen_address, moved_port_note
from app.ui.panel import Panel, notify_error, plan_summary, result_summary, wire
from app.ui.region_editor import RegionEditor, pick_cloud_point
from app.ui.safety_panel import SafetyPanel
from app.ui.scene_view import SceneView, first_view
from app.ui.sensor_panel import SensorPanel
from app.ui.session import Phase, Session, Topic
from app.ui.surface_mesh import SurfaceDoseMesh
from app.world.cloud_io import voxel_downsample
from app.world.surface_helpers import auto_corners, snap_to_surface

log = logging.getLogger(__name__)

PATH_RGB = (30, 90, 255)
"""The lanes (lamp on)."""
TRANSFER_RGB = (150, 170, 220)
"""The lamp path's moves with the lamp off."""
PATH_NODE = "/plan/path"
TRANSFER_NODE = "/plan/transfer"
UNREACHABLE_RGB = (230, 20, 20)
ROBOT_EVERY_N_TICKS = 2
"""The robot is redrawn every other live tick (5 Hz): moving its ~30 links is the page's dearest update (a
software-rendered page drew 10 fps with robot and heat map every tick, 26 fps with the robot every other one)."""
DISPLAY_MIN_VOXEL_M = 0.015
"""The finest voxel the page draws the cloud at (picking and the physics use the full cloud)."""
DISPLAY_MAX_POINTS = 20_000
"""At most this many cloud points in the page. In software WebGL each point costs the page ~3 µs a frame,
the dearest thing it draws: the demo cloud at 1.5 cm (39 200 points) took ~130 ms a frame, at 2 cm
(15 000 points) ~55 ms, while the whole scene without the cloud takes ~60 ms."""
DISPLAY_POINT_SIZE_PER_VOXEL = 0.87
"""Point sprite edge / voxel edge: the sprites just close the gaps between voxels."""
LOCALHOST = ("127.0.0.1", "localhost", "::1")


@dataclasses.dataclass(kw_only=True)
class PlanTiming:
    """When the last "Plan path" click reached the server and when its drawings left it.

    Wall-clock instants (``time.time()`` [s]), comparable with the page's clock on the same machine
    (``performance.timeOrigin + performance.now()``): the benchmark splits the click → path latency
    into the server's share and the page's with them.
    """

    received_at_s: float
    """The click's callback started."""
    preview_sent_at_s: float | None = None
    """The lanes' preview was handed to the websocket (one atomic batch)."""
    preview_segments: int = 0
    """Line segments of the preview's lanes node (``PATH_NODE``)."""
    plan_sent_at_s: float | None = None
    """The full plan (path, base poses, dose map, summary) was handed to the websocket."""
    plan_segments: int = 0
    """Line segments of the plan's lanes node."""


class UvApp:
    """The web app on a running viser server: builds the page, keeps it in step with the session."""

    def __init__(
        self, server: viser.ViserServer, scene: Any, *, report_root: Path, time_scale: float = 1.0, history: Any = None
    ) -> None:
        """Build the page for a loaded scene (``app.job.load_scene``); runs go into ``history`` (a JobHistory)."""
        self.server = server
        self.scene = scene
        self.session = Session(scene, report_root=report_root, time_scale=time_scale, history=history)
        cloud, voxel_m = display_cloud(scene.cloud)  # what the browser draws; picking uses the full cloud
        colors = cloud.colors_rgb if cloud.colors_rgb is not None else np.full(cloud.points_m.shape, 160, np.uint8)
        # The first plan should not wait for the pathogen table, the robot model or the world model.
        threading.Thread(target=job.warm_up, args=(scene,), name="uvbot-warm", daemon=True).start()
        self.view = SceneView(
            server,
            cloud_points_m=cloud.points_m,
            cloud_colors=colors,
            point_size_m=DISPLAY_POINT_SIZE_PER_VOXEL * voxel_m,
            voxel_centers_m=scene.voxels.voxel_centers_m(),
            voxel_size_m=scene.voxel_resolution_m,
        )
        self._first_view()
        self.editor = RegionEditor(server, scene.cloud.points_m)
        self.safety = SafetyPanel(server, self.session)  # first: its banner heads the menu
        self.panel = Panel(server, has_voxels=True)
        self.heatmap = HeatmapLayer(server)
        self.surface_mesh = SurfaceDoseMesh(server)
        self.sensors = SensorPanel(server, self.session)
        self.history = HistoryPanel(server, self.session.station)
        self._path_nodes: list[Any] = []
        self._lanes_drawn = 0
        self._q = np.asarray(INITIAL_POSE, dtype=np.float64)
        self._lamp_cache: dict[str, Any] = {}
        self.plan_timing: PlanTiming | None = None
        self._live_ticks = 0
        # The session publishes from the UI's callbacks, the preview thread and the planning thread: one
        # render at a time, so two of them never clear and redraw the same scene nodes at once.
        self._render_lock = threading.RLock()
        self._wire()
        self.session.subscribe(self._render)
        self.view.set_robot(self._q, np.eye(4))
        self.view.set_base_handle(np.eye(4))
        for topic in (Topic.SETTINGS, Topic.CORNERS, Topic.PHASE, Topic.RESULT):
            self._render(topic)

    # ---- wiring (each callback calls the session or a view in 1–3 lines) -----------------------
    def _wire(self) -> None:
        p, s = self.panel, self.session
        wire(p.gui_suggest, "Suggested corners", self._suggest)
        wire(p.gui_snap, "Snap to surface", self._snap)
        wire(p.gui_remove_last, "Remove corner", s.remove_corner)
        wire(p.gui_clear, "Clear corners", lambda: s.set_corners(np.zeros((0, 3))))
        wire(p.gui_voxels, "Voxel view", lambda: self.view.set_voxel_view(p.gui_voxels.value))
        # One field per widget: re-showing the session's values in the widgets is then a no-op, not a loop.
        wire(p.gui_k, "k", lambda: s.update_settings(k_m2_per_j=float(p.gui_k.value)))
        wire(p.gui_rate, "Disinfection rate", lambda: s.update_settings(reduction_percent=p.rate_percent()))
        wire(p.gui_lamp, "Lamp", lambda: s.update_settings(lamp=p.gui_lamp.value))
        wire(p.gui_height, "Height", lambda: s.update_settings(height_m=float(p.gui_height.value)))
        wire(p.gui_speed_rule, "Speed rule", lambda: s.update_settings(speed_rule=p.gui_speed_rule.value))
        wire(p.gui_shadow_passes, "Shadow passes",
             lambda: s.update_settings(shadow_passes=bool(p.gui_shadow_passes.value)))  # fmt: skip
        wire(p.gui_pathogen, "Pathogen", self._pick_pathogen)
        wire(p.gui_pathogen_find, "Find pathogen", self._find_pathogen)
        wire(p.gui_plan, "Plan path", self._plan)
        wire(p.gui_speed, "Simulation speed", lambda: s.set_time_scale(p.speed_factor()))
        wire(p.gui_execute, "Execute path", s.execute)
        wire(p.gui_stop, "Stop", s.stop)
        wire(p.gui_touch_up, "Touch up", s.touch_up)
        p.gui_approve.on_click(self.safety.on_decision("approved"))  # asks the operator (and a FAIL's reason)
        p.gui_reject.on_click(self.safety.on_decision("rejected"))
        wire(p.gui_initial_pose, "Initial pose", lambda: self._pose(INITIAL_POSE))
        wire(p.gui_tuck, "Tuck arm", lambda: self._pose(TUCK_POSE))
        self.editor.on_corner_moved = self._corner_moved
        self.view.on_base_moved(self._base_moved)
        self.server.scene.on_click()(self._clicked)

    def close(self) -> None:
        """Stop the run, the sensors and the timers (the server itself is stopped by its owner)."""
        self.sensors.close()
        self.session.close()

    def _first_view(self) -> None:
        """A new tab opens looking at the robot and the surface it would disinfect (not the whole room)."""
        try:
            corners = auto_corners(self.scene.cloud)
        except UvAppError:  # no table in front of the robot: look ahead of it
            corners = None
        position, look_at = first_view(corners)
        camera = self.server.initial_camera
        camera.position, camera.look_at, camera.up = tuple(position), tuple(look_at), (0.0, 0.0, 1.0)

    def _suggest(self) -> None:
        self.session.set_corners(auto_corners(self.scene.cloud))

    def _snap(self) -> None:
        if not self.session.corners:
            raise InputError("snap needs a click on the surface first: click a point of it, then 'Snap to surface'")
        self.session.set_corners(snap_to_surface(self.scene.cloud, np.mean(self.session.corners, axis=0)).corners_m)

    def _pick_pathogen(self) -> None:
        entry = find_pathogen(self.panel.gui_pathogen.value)  # the CLI's matching: an unknown name is refused
        self.session.update_settings(pathogen=entry.name, k_m2_per_j=entry.k_m2_per_j)

    def _find_pathogen(self) -> None:
        entry = find_pathogen(self.panel.gui_pathogen_query.value)  # ambiguous or unknown: the notification says
        self.session.update_settings(pathogen=entry.name, k_m2_per_j=entry.k_m2_per_j)

    def _plan(self) -> None:
        self.plan_timing = PlanTiming(received_at_s=time.time())
        self.session.make_plan()

    def _pose(self, q: npt.NDArray[np.float64]) -> None:
        if self.session.phase == Phase.EXECUTING:
            raise InputError("the robot is executing: stop it before moving the arm")
        self._q = np.asarray(q, dtype=np.float64)
        self.view.set_robot(
            self._q,
            self.session.base_pose if self.session.base_pose is not None else np.eye(4),  # base at start
        )

    def _clicked(self, event: viser.SceneClickEvent) -> None:
        if not self.panel.gui_click_mode.value:
            return
        try:
            p = pick_cloud_point(event.ray_origin, event.ray_direction, self.editor.cloud_points_m)
            if p is None:
                raise InputError("no point of the cloud under the click; click on the surface itself")
            self.session.add_corner(p)
        except Exception as exc:
            if not isinstance(exc, UvAppError):
                log.exception("click failed")
            notify_error(event.client, "Add corner", exc)

    def _corner_moved(self, index: int, p_world_m: npt.NDArray[np.float64]) -> None:
        try:
            self.session.move_corner(index, p_world_m)
        except UvAppError:
            self._render(Topic.CORNERS)  # put the handle back where the session has it

    def _base_moved(self, T_world_base: npt.NDArray[np.float64]) -> None:
        try:
            self.session.set_base_pose(T_world_base)
            self.view.set_robot(self._q, T_world_base)
        except UvAppError:
            self.view.set_base_handle(self.session.base_pose if self.session.base_pose is not None else np.eye(4))

    # ---- rendering (from the session only) ----------------------------------------------------
    def _render(self, topic: Topic) -> None:
        with self._render_lock:
            self._render_locked(topic)

    def _render_locked(self, topic: Topic) -> None:
        s = self.session
        self._render_safety(topic)
        if topic == Topic.CORNERS:
            _, status = self.editor.render(list(s.corners))
            self.panel.gui_region_text.content = status
        elif topic == Topic.SETTINGS:
            self.panel.show_speed(s.time_scale, paced=s.paced)
            lamp = self._lamp(s.settings.lamp)
            self.panel.show_settings(s.settings, None if lamp is None else lamp.wavelength_nm)
            if lamp is not None:
                self.view.set_cone(lamp.footprint_radius_m(s.settings.height_m), s.settings.height_m)
            self.panel.gui_legend.content = legend_html(
                HeatmapStyle(required_dose_j_per_m2=s.settings.required_dose_j_per_m2)
            )
        elif topic == Topic.PHASE:
            self.panel.show_phase(s.phase, has_plan=s.plan is not None, corners=len(s.corners), planning=s.planning)
            if s.plan is None:
                self._clear_plan()
        elif topic == Topic.PLAN:
            self._show_plan(s.plan)
        elif topic == Topic.PREVIEW and s.preview is not None:
            self._show_preview(s.preview)
        elif topic == Topic.LIVE:
            self._show_live()
        elif topic == Topic.RESULT:
            self.panel.show_result_text(result_summary(s.result, s.decision) if s.result is not None else "")
        elif topic == Topic.ERROR and s.last_error is not None:
            for client in self.server.get_clients().values():
                notify_error(client, "Execution", s.last_error)

    def _render_safety(self, topic: Topic) -> None:
        """The banner and Resume (live), the lamp's hours (settings), the history's list (results)."""
        if topic in (Topic.LIVE, Topic.PHASE):
            self.safety.show()
        if topic == Topic.SETTINGS:
            self.safety.show_settings()
        if topic in (Topic.SETTINGS, Topic.RESULT):
            self.safety.show_lamp_hours(self.session.settings.lamp)
        if topic == Topic.RESULT:
            self.history.refresh()

    def _lamp(self, name: str) -> Any:
        if name not in self._lamp_cache:
            try:
                self._lamp_cache[name] = load_lamp(name)
            except UvAppError:
                self._lamp_cache[name] = None
        return self._lamp_cache[name]

    def _clear_plan(self) -> None:
        for node in self._path_nodes:
            node.remove()
        self._path_nodes.clear()
        self.heatmap.clear()
        self.surface_mesh.clear()
        self.panel.show_plan_text("")
        self.panel.show_result_text("")
        self.panel.show_progress(0.0)

    def _show_preview(self, path: Any) -> None:
        with self.server.atomic():
            self._clear_plan()
            self._path_nodes.extend(self._path_lines(path))
            self.panel.show_plan_text("Lanes shown; placing the base and solving the arm's motion …")
        # Sent now, not at the next message window: viser drops a node's unsent message when a newer one for
        # the same node (the plan's path) replaces it.
        self.server.flush()
        if self.plan_timing is not None:
            self.plan_timing.preview_sent_at_s, self.plan_timing.preview_segments = time.time(), self._lanes_drawn

    def _path_lines(self, path: Any) -> list[Any]:
        """The lamp path as two single-colour line nodes: the lanes (lamp on) and the moves between them.

        Single-colour lines share the shader the region's outline has already compiled in the page; a
        per-vertex-coloured line needs its own, and compiling it cost the first plan's frame ~0.2 s in
        software WebGL.
        """
        on = path.lamp_on if path.lamp_on is not None else np.ones(path.times_s.shape, bool)
        keep = display_samples(path.positions_m, on)
        pts, on = path.positions_m[keep], on[keep]
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
        lit = on[:-1]
        self._lanes_drawn = int(lit.sum())
        nodes = []
        for name, mask, rgb in ((PATH_NODE, lit, PATH_RGB), (TRANSFER_NODE, ~lit, TRANSFER_RGB)):
            if mask.any():
                nodes.append(
                    self.server.scene.add_line_segments(
                        name, segs[mask], colors=rgb, thickness=3.0, thickness_units="screen"
                    )
                )
        return nodes

    def _show_plan(self, plan: Any) -> None:
        with self.server.atomic():
            self._clear_plan()
            self._path_nodes.extend(self._path_lines(plan.planned_path))
            for k, part in enumerate(plan.robot.parts if plan.robot is not None else ()):
                self._path_nodes.extend(self._draw_part(k, part))
            self.panel.show_plan_text(plan_summary(plan))
            self._show_dose(plan.predicted.grid, plan.predicted.grid_dose_j_per_m2, plan.required_dose_j_per_m2)
            self._show_surface(plan, plan.predicted.surface_dose_j_per_m2, force=True)
        if self.plan_timing is not None and self.plan_timing.plan_sent_at_s is None:
            self.plan_timing.plan_sent_at_s, self.plan_timing.plan_segments = time.time(), self._lanes_drawn

    def _draw_part(self, k: int, part: Any) -> list[Any]:
        """A part's base pose (a frame with its number) and, if some lamp poses are unreachable, its lanes in red."""
        frame = self.server.scene.add_frame(
            f"/plan/base{k}", axes_length=0.25, axes_radius=0.008, wxyz=rotation_to_wxyz(part.T_world_base[:3, :3]),
            position=part.T_world_base[:3, 3],
        )  # fmt: skip
        self.server.scene.add_label(f"/plan/base{k}/label", f"base {k + 1}")
        nodes: list[Any] = [frame]
        if part.timed.ik.failures():
            w = part.coverage.waypoints.positions_m
            segs = np.stack([w[:-1], w[1:]], axis=1)
            nodes.append(
                self.server.scene.add_line_segments(
                    f"/plan/unreachable{k}", segs, colors=UNREACHABLE_RGB, thickness=4.0, thickness_units="screen"
                )
            )
        return nodes

    def _show_dose(self, samples: Any, dose: npt.ArrayLike, required_dose_j_per_m2: float) -> None:
        self.heatmap.show(samples, dose, HeatmapStyle(required_dose_j_per_m2=required_dose_j_per_m2))

    def _show_surface(self, plan: Any, dose: Any, *, force: bool = False) -> None:
        """The real surface's dose on the reconstructed mesh, with failing and unreachable points (≤ 2.5 Hz)."""
        surface = plan.predicted.surface
        occ = getattr(self.scene, "occluder", None) if surface is not None else None
        if dose is not None and surface is not None and hasattr(occ, "vertices_m"):
            style = HeatmapStyle(required_dose_j_per_m2=plan.required_dose_j_per_m2)
            mesh_vertices_m, mesh_triangles = occ.vertices_m, occ.triangles  # type: ignore[union-attr]
            self.surface_mesh.show(mesh_vertices_m, mesh_triangles, surface, dose, style, force=force)

    def _show_live(self) -> None:
        s = self.session
        execution, plan = s.execution, s.plan
        if execution is None or plan is None:
            return
        self._live_ticks += 1
        with self.server.atomic():
            self._show_dose(plan.predicted.grid, execution.dose_j_per_m2, plan.required_dose_j_per_m2)
            acc = execution.acc_surface
            self._show_surface(plan, None if acc is None else acc.dose_j_per_m2, force=execution.state.finished)
            state = execution.state
            if state.q is not None and (self._live_ticks % ROBOT_EVERY_N_TICKS == 0 or state.finished):
                self.view.set_robot(state.q, state.T_world_base)
            self.panel.show_progress(state.progress_fraction)


def display_cloud(
    cloud: Any, *, max_points: int = DISPLAY_MAX_POINTS, min_voxel_m: float = DISPLAY_MIN_VOXEL_M
) -> tuple[Any, float]:
    """The cloud the page draws and its voxel edge [m].

    One point per voxel, voxels grown in 15 % steps from ``min_voxel_m`` until at most ``max_points``
    remain: a big scan is drawn coarser, a small one at ``min_voxel_m``.

    Raises:
        InputError: ``max_points`` < 1 or ``min_voxel_m`` not > 0.
    """
    if max_points < 1:
        raise InputError(f"the page must draw at least 1 cloud point; got max_points={max_points}")
    if not (np.isfinite(min_voxel_m) and min_voxel_m > 0):
        raise InputError(f"display voxel must be > 0 m; got {min_voxel_m}")
    voxel_m = float(min_voxel_m)
    while True:
        down = voxel_downsample(cloud, voxel_m)
        if len(down.points_m) <= max_points:
            return down, voxel_m
        voxel_m *= 1.15


def display_samples(positions_m: npt.NDArray[np.float64], lamp_on: npt.NDArray[np.bool_], *, step_m: float = 0.01):
    """Indices of a timed path worth drawing: one sample per ``step_m`` of arc length, every lamp switch, the ends.

    The timed path has a sample every few milliseconds (thousands of segments); drawn as thick lines they
    would cost every frame of a software-rendered page far more than they show.
    """
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions_m, axis=0), axis=1))])
    bucket = np.floor(arc / step_m)
    keep = np.flatnonzero(np.diff(bucket, prepend=-1.0) != 0)
    switches = np.flatnonzero(np.diff(lamp_on.astype(np.int8)) != 0)
    return np.unique(np.concatenate([keep, switches, switches + 1, [len(arc) - 1]]))


def notify_all(server: viser.ViserServer, title: str, message: str) -> None:
    """Show a notification in every open tab (the robot's connection lost, reconnected)."""
    for client in server.get_clients().values():
        client.add_notification(title, message, auto_close_seconds=8.0)


def start(
    scene_spec: str = "demo",
    *,
    cloud_to_base: str | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    report_root: Path | None = None,
    time_scale: float = 1.0,
    db: str | None = None,
    robot: str = "sim",
    robot_profile: str | None = None,
) -> tuple[viser.ViserServer, UvApp]:
    """Load the scene, start the viser server and build the page; returns at once (for tests and the bench).

    Report folders go under ``report_root`` (default: the data directory's ``reports``, never /tmp); the jobs
    into the history at ``db`` (default: $UVBOT_DB, else SQLite in the data directory).
    """
    from app.history import JobHistory, reports_dir

    check_listen_address(host, port)  # before viser, which hangs on a bad host or port
    backend = robot_backend(robot, robot_profile)  # None: the simulated Fetch
    scene = load_job_scene(scene_spec, backend, cloud_to_base=cloud_to_base)
    server = viser.ViserServer(host=host, port=port, verbose=False)
    # A closed tab leaves tens of MB in garbage cycles and glibc's heap: release them (app/ui/memory.py).
    memory.limit_allocator_retention()
    server.on_client_disconnect(lambda _: memory.schedule_release())
    server.gui.configure_theme(control_width="large", dark_mode=False)
    root = Path(report_root) if report_root is not None else reports_dir()
    app = UvApp(server, scene, report_root=root, time_scale=time_scale, history=JobHistory(db))
    if backend is not None:  # a Fetch on ROS: runs in real time; its connection's news goes to every tab
        app.session.backend, app.session.paced = backend, backend.paced
        backend.bridge.on_event(lambda message: notify_all(server, "Robot", message))
        watch_area(backend, app.session.area)  # its presence topic / base laser hold the job like the button
    return server, app


def serve(
    scene_spec: str = "demo",
    *,
    cloud_to_base: str | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    report_root: Path | None = None,
    db: str | None = None,
    robot: str = "sim",
    robot_profile: str | None = None,
    arming_delay_s: float | None = None,
) -> None:
    """`uvbot serve`: start the app and block until Ctrl-C. Binds localhost unless another host is asked for."""
    check_listen_address(host, port)
    if host not in LOCALHOST:
        print(f"warning: serving on {host}: anyone who can reach this address can drive the robot")
    server, app = start(scene_spec, cloud_to_base=cloud_to_base, host=host, port=port, report_root=report_root, db=db,
                        robot=robot, robot_profile=robot_profile)  # fmt: skip
    if arming_delay_s is not None:
        app.session.set_arming_delay(arming_delay_s)
    note = moved_port_note(port, server.get_port())
    if note is not None:
        print(note)
    print(f"uvbot: open http://{'127.0.0.1' if host in LOCALHOST else host}:{server.get_port()} in a browser")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.close()
        server.stop()
