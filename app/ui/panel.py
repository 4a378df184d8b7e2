"""The menu: surface marking, pathogen and dose target, lamp and path settings, the job buttons, the verdict."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import viser

from app.dose.pathogens import SEED_PATHOGEN, STANDARD_REDUCTIONS_PERCENT, Pathogen, pathogen_library
from app.exceptions import InputError, UvAppError
from app.formats.lamp_files import BUILTIN_LAMPS
from app.ui.session import SPEED_CHOICES, JobSettings, Phase

if TYPE_CHECKING:
    from app.job import ExecutionResult, JobPlan
    from app.ui.session import Decision

log = logging.getLogger(__name__)

SPEED_RULES = ("optimal", "paper")
RATE_LABELS = tuple(f"{p:g} %" for p in STANDARD_REDUCTIONS_PERCENT)
K_RANGE_M2_PER_J = (0.0005, 3.0)
SPEED_LABELS = tuple(f"×{c:g}" for c in SPEED_CHOICES)
PLAN_HINT_NO_CORNERS = 'Mark the surface first: click "Suggested corners" (or click at least 3 corners on it)'
PLAN_HINT = "Plan lanes, speed, the base and the arm's motion for the marked surface, with the predicted dose"


def notify_error(client: viser.ClientHandle | None, title: str, exc: BaseException) -> None:
    """Show an error in the page of the tab that caused it (never a traceback)."""
    if client is None:
        return
    if isinstance(exc, UvAppError):
        body = str(exc)
    else:
        body = f"{type(exc).__name__}: {str(exc)[:200]} — see the server log; the app keeps running."
    client.add_notification(title=title, body=body, color="red", with_close_button=True, auto_close_seconds=12.0)


def chosen(handle: Any, what: str) -> str:
    """A dropdown's or button group's value, refused unless it is one of its options (a page sends no other)."""
    value = handle.value
    if value not in handle.options:
        raise InputError(f"{what} {value!r} is not one of {list(handle.options)}")
    return value


def guarded(title: str, action: Callable[[], object]) -> Callable[[viser.GuiEvent], None]:
    """A GUI callback that runs ``action`` and turns any error into a notification in the caller's tab."""

    def callback(event: viser.GuiEvent) -> None:
        try:
            action()
        except UvAppError as exc:
            notify_error(event.client, title, exc)
        except Exception as exc:
            log.exception("%s failed", title)
            notify_error(event.client, title, exc)

    return callback


def pathogen_markdown(p: Pathogen, lamp_wavelength_nm: float | None) -> str:
    """k, medium, wavelength, reference and caveats of a pathogen entry."""
    text = (
        f"k = **{p.k_m2_per_j:.4g} m²/J** · {p.medium} · {p.wavelength_nm:.0f} nm"
        f" ({p.measurements} measurement{'s' if p.measurements != 1 else ''})  \n"
        f"<small>{p.reference[:220]}</small>"
    )
    if lamp_wavelength_nm is not None:
        for w in p.warnings_for(lamp_wavelength_nm):
            text += f"  \n⚠ <small>{w}</small>"
    return text


class Panel:
    """All GUI handles (shared by every tab) and how they show the session's state."""

    def __init__(self, server: viser.ViserServer, *, has_voxels: bool) -> None:
        """Build the menu with default values."""
        gui = server.gui
        self.server = server
        self.library = pathogen_library()
        defaults = JobSettings()
        self._paced = False
        with gui.add_folder("Surface"):
            self.gui_click_mode = gui.add_checkbox("Click adds corners", initial_value=True)
            self.gui_region_text = gui.add_markdown("0 corner(s): click on the surface to add at least 3")
            self.gui_suggest = gui.add_button(
                "Suggested corners", color="blue", hint="Start here: corners on the table the camera sees"
            )
            self.gui_snap = gui.add_button("Snap to surface")
            self.gui_remove_last = gui.add_button("Remove last corner")
            self.gui_clear = gui.add_button("Clear corners")
            self.gui_voxels = gui.add_checkbox("Voxel view", initial_value=False, disabled=not has_voxels)
        with gui.add_folder("Dose target"):
            self.gui_pathogen = gui.add_dropdown("Pathogen", tuple(self.library), initial_value=defaults.pathogen)
            self.gui_pathogen_info = gui.add_markdown(pathogen_markdown(self.library[SEED_PATHOGEN], None))
            self.gui_pathogen_query = gui.add_text(
                "Find pathogen", initial_value="", hint="covid, E. coli, MRSA, C. diff"
            )
            self.gui_pathogen_find = gui.add_button("Find", hint="the CLI's --pathogen matching; sets the dropdown")
            self.gui_k = gui.add_slider(
                "k [m²/J]", min=K_RANGE_M2_PER_J[0], max=K_RANGE_M2_PER_J[1], step=0.0005,
                initial_value=defaults.k_m2_per_j,
            )  # fmt: skip
            self.gui_rate = gui.add_button_group("Disinfection rate", RATE_LABELS)
            self.gui_rate_text = gui.add_markdown("")
            self.gui_dose_text = gui.add_markdown("")
        with gui.add_folder("Lamp and path", expand_by_default=False):
            self.gui_lamp = gui.add_dropdown("Lamp", BUILTIN_LAMPS, initial_value=defaults.lamp)
            self.gui_height = gui.add_slider(
                "Height [m]", min=0.10, max=0.60, step=0.01, initial_value=defaults.height_m
            )
            self.gui_speed_rule = gui.add_dropdown("Speed rule", SPEED_RULES, initial_value=defaults.speed_rule)
            self.gui_shadow_passes = gui.add_checkbox(
                "Shadow passes", initial_value=defaults.shadow_passes,
                hint="Tilted passes for the points the lanes leave in shadow (object feet); off: faster, reported only",
            )  # fmt: skip
            self.gui_initial_pose = gui.add_button("Initial pose")
            self.gui_tuck = gui.add_button("Tuck arm")
        with gui.add_folder("Job"):
            self.gui_plan = gui.add_button("Plan path", color="blue", disabled=True, hint=PLAN_HINT_NO_CORNERS)
            self.gui_plan_hint = gui.add_markdown(f"<small>{PLAN_HINT_NO_CORNERS}</small>")
            self.gui_execute = gui.add_button("Execute path", color="green", disabled=True)
            self.gui_speed = gui.add_dropdown("Simulation speed", SPEED_LABELS, initial_value=SPEED_LABELS[0])
            self.gui_speed_text = gui.add_markdown("")
            self.gui_stop = gui.add_button("Stop", color="red", disabled=True)
            self.gui_progress = gui.add_progress_bar(0.0)
            self.gui_phase_text = gui.add_markdown("**idle**")
            self.gui_plan_text = gui.add_markdown("")
            self.gui_result_text = gui.add_markdown("")
            self.gui_legend = gui.add_html("")
            self.gui_touch_up = gui.add_button("Touch up", disabled=True)
            self.gui_approve = gui.add_button("Approve", color="green", disabled=True)
            self.gui_reject = gui.add_button("Reject", color="red", disabled=True)

    def speed_factor(self) -> float:
        """The simulation speed chosen in the dropdown (×1, ×5, ×20)."""
        return float(chosen(self.gui_speed, "simulation speed").lstrip("×"))

    def show_speed(self, time_scale: float, *, paced: bool) -> None:
        """Which speed the next run goes at; a paced (real) robot offers only ×1."""
        self._paced = paced
        label = f"×{time_scale:g}"
        with self.server.atomic():
            if label in SPEED_LABELS and self.gui_speed.value != label:
                self.gui_speed.value = label
            self.gui_speed.disabled = paced
            self.gui_speed_text.content = (
                "<small>a real robot runs at ×1</small>"
                if paced
                else f"<small>the next run: **×{time_scale:g}**"
                " (same motion, same dose; the simulator's clock runs faster)</small>"
            )

    def rate_percent(self) -> float:
        """The disinfection rate of the button group's last click [%]."""
        return float(chosen(self.gui_rate, "disinfection rate").split()[0])

    def show_settings(self, s: JobSettings, lamp_wavelength_nm: float | None) -> None:
        """Show the session's settings (so a new tab and the other tabs agree)."""
        with self.server.atomic():
            self.gui_pathogen.value = s.pathogen
            self.gui_k.value = s.k_m2_per_j
            self.gui_lamp.value = s.lamp
            self.gui_height.value = s.height_m
            self.gui_speed_rule.value = s.speed_rule
            self.gui_shadow_passes.value = s.shadow_passes
            if s.pathogen in self.library:
                self.gui_pathogen_info.content = pathogen_markdown(self.library[s.pathogen], lamp_wavelength_nm)
            self.gui_rate_text.content = f"Selected: **{s.reduction_percent:g} %** ({_log_reduction(s):.0f}-log)"
            self.gui_dose_text.content = f"Required dose D_req = **{s.required_dose_j_per_m2:.1f} J/m²**"

    def show_phase(self, phase: Phase, *, has_plan: bool, corners: int, planning: str = "") -> None:
        """Enable exactly the buttons that make sense in this phase; ``planning``: what a waiting click says."""
        executing = phase == Phase.EXECUTING
        with self.server.atomic():
            self.gui_phase_text.content = f"**{phase.value}**"
            self.gui_plan.disabled = executing or corners < 3
            hint = PLAN_HINT_NO_CORNERS if corners < 3 else "" if executing else PLAN_HINT
            self.gui_plan.hint = hint or "The robot is executing: stop it first"
            hint_text = PLAN_HINT_NO_CORNERS if corners < 3 else planning
            self.gui_plan_hint.content = f"<small>{hint_text}</small>" if hint_text else ""
            self.gui_speed.disabled = executing or self._paced
            self.gui_execute.disabled = phase != Phase.PLANNED or not has_plan
            self.gui_stop.disabled = not executing
            self.gui_touch_up.disabled = phase != Phase.DONE
            self.gui_approve.disabled = phase != Phase.DONE
            self.gui_reject.disabled = phase != Phase.DONE
            for h in (self.gui_suggest, self.gui_snap, self.gui_remove_last, self.gui_clear, self.gui_initial_pose,
                      self.gui_tuck):  # fmt: skip
                h.disabled = executing
            self.gui_progress.animated = executing

    def show_plan_text(self, text: str) -> None:
        """The plan's summary (speed, lanes, time, reachability)."""
        self.gui_plan_text.content = text

    def show_result_text(self, text: str) -> None:
        """The verdict's summary (coverage, minimum dose, area below D_req, decision)."""
        self.gui_result_text.content = text

    def show_progress(self, fraction: float) -> None:
        """Progress bar, 0…1."""
        self.gui_progress.value = float(min(100.0, max(0.0, 100.0 * fraction)))


def _log_reduction(s: JobSettings) -> float:
    return -math.log10(1.0 - s.reduction_percent / 100.0)


def wire(handle: Any, title: str, action: Callable[[], object]) -> None:
    """Connect a button (click) or an input (update) to an action, guarded."""
    cb = guarded(title, action)
    if isinstance(handle, (viser.GuiButtonHandle, viser.GuiButtonGroupHandle)):
        handle.on_click(cb)
    else:
        handle.on_update(cb)


def plan_summary(plan: JobPlan) -> str:
    """Markdown for a plan: speed, lanes, path, time estimate, predicted verdict and warnings."""
    v = plan.predicted.verdict
    speeds = [ln.speed_m_per_s for c in plan.coverage for ln in c.lanes] or [plan.speed_m_per_s]
    drive_along = plan.robot is not None and plan.robot.mode == "drive_along"
    how = f"base drives the lanes from {len(plan.coverage)} side(s)" if drive_along else f"{len(plan.coverage)} part(s)"
    lines = [
        f"**Plan** · D_req {plan.required_dose_j_per_m2:.1f} J/m² · speed {min(speeds) * 1000:.0f}–"
        f"{max(speeds) * 1000:.0f} mm/s · lanes {plan.lane_spacing_m * 100:.1f} cm apart · {how}",
        f"path {plan.path_length_m:.2f} m · estimated time **{_duration(plan.planned_duration_s)}**"
        f" · planned in {plan.planning_time_s:.2f} s",
        f"predicted: coverage {100 * v.coverage_fraction:.1f} % · min {v.min_dose_j_per_m2:.1f} J/m²",
    ]
    if plan.robot is not None:
        lines.append(f"reachable {100 * plan.robot.reachable_fraction:.1f} % of the lamp poses")
        for k, part in enumerate(plan.robot.parts):
            failed = part.timed.ik.failures()
            if failed:
                why = ", ".join(f"{len(ix)} × {reason}" for reason, ix in failed.items())
                lines.append(f"<span style='color:#d01010'>part {k + 1}: unreachable lamp poses ({why})</span>")
    lines += [f"⚠ <small>{w}</small>" for w in plan.warnings]
    lines += [f"<small style='color:#666'>· {n}</small>" for n in plan.notes]
    return "  \n".join(lines)


def result_summary(result: ExecutionResult, decision: Decision | None) -> str:
    """Markdown for an executed run: coverage %, minimum dose, area below D_req, and the supervisor's decision."""
    v = result.executed.verdict
    head = "**PASS**" if v.passed else "**FAIL**"
    lines = [
        f"{head} · Coverage {100 * v.coverage_fraction:.1f} %",
        f"min dose {v.min_dose_j_per_m2:.1f} J/m² · mean {v.mean_dose_j_per_m2:.1f} J/m²"
        f" · below D_req {v.failing_area_m2 * 1e4:.1f} cm²",
        f"ran {_duration(result.duration_s)}" + (" · **stopped early**" if result.stopped_early else ""),
    ]
    lines += [f"<small>{n}</small>" for n in result.notes]
    if decision is not None:
        lines.append(f"**{decision.verdict}** at {decision.timestamp} → `{decision.report_dir}`")
    return "  \n".join(lines)


def _duration(seconds: float) -> str:
    m, s = divmod(float(seconds), 60.0)
    return f"{int(m)} min {s:.0f} s" if m >= 1 else f"{s:.1f} s"
