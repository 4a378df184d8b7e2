"""UV-C safety and sign-off in the page: banner, surface name, arming delay, person in the area, Resume, dialogs.

The banner says when the lamp is on, the countdown runs or an interlock holds the job; Approve and Reject ask
the operator's name once per tab, and approving a FAIL asks for a written reason.
"""

from __future__ import annotations

import logging
from typing import Any

import viser

from app.exceptions import UvAppError
from app.ui.panel import guarded, notify_error
from app.ui.session import Phase, Session

log = logging.getLogger(__name__)

BANNER_STYLE = ("padding:10px 12px;border-radius:6px;font-weight:700;font-size:15px;color:white;"
                "text-align:center;margin-bottom:4px;background:{bg}")  # fmt: skip


def banner_html(status: Any, area_cause: str | None) -> str:
    """The banner for the interlocks' status (``app.job.interlocks.GuardStatus`` or None when no run)."""

    def box(bg: str, text: str) -> str:
        return f"<div class='uvbot-banner' style='{BANNER_STYLE.format(bg=bg)}'>{text}</div>"

    if status is None or status.state in ("idle", "done"):
        return box("#c25e00", f"⛔ Person in the area: {area_cause}") if area_cause else ""
    if status.state == "arming":
        if status.cause:
            return box("#c25e00", f"⚠ ARMING HELD — {status.cause}")
        return box("#c25e00", f"⚠ ARMING — UV-C lamp on in {status.countdown_s:.0f} s: LEAVE THE AREA")
    if status.state == "held":
        tail = "area clear: press Resume" if status.resumable else "lamp off, motion paused"
        return box("#b00020", f"⛔ HELD BY INTERLOCK — {status.cause} · {tail}")
    if status.lamp_on:
        return box("#7b00b0", "☢ UV-C LAMP ON — keep out of the area")
    return box("#1f5fbf", "Robot moving — lamp off")


class SafetyPanel:
    """The banner (top of the menu) and the "Safety and sign-off" folder; decisions go through dialogs."""

    def __init__(self, server: viser.ViserServer, session: Session) -> None:
        """Build the widgets (call before the main menu so the banner is on top)."""
        gui = server.gui
        self.server, self.session = server, session
        self.gui_banner = gui.add_html("", order=-1000.0)
        with gui.add_folder("Safety and sign-off"):
            self.gui_surface = gui.add_text("Surface name", initial_value="", hint="e.g. ward 3, bed table 2")
            self.gui_arming = gui.add_number(
                "Arming delay [s]", initial_value=float(session.interlock_params.arming_delay_s), min=0.0, max=120.0,
                step=0.1,
            )  # fmt: skip
            self.gui_person = gui.add_checkbox("Person in the area (simulated)", initial_value=False)
            self.gui_resume = gui.add_button("Resume", color="orange", disabled=True)
            self.gui_lamp_hours = gui.add_markdown("")
        self.operators: dict[int, str] = {}
        """Operator name per browser tab (asked once per tab)."""
        self.dialog: dict[str, Any] | None = None
        """The last dialog opened (its handles; tests answer it like the page)."""
        self._banner = ""
        s = session
        self.gui_surface.on_update(guarded("Surface name", lambda: s.set_surface(self.gui_surface.value)))
        self.gui_arming.on_update(guarded("Arming delay", lambda: s.set_arming_delay(float(self.gui_arming.value))))
        self.gui_person.on_update(guarded("Person in the area", lambda: s.person_in_area(self.gui_person.value)))
        self.gui_resume.on_click(guarded("Resume", s.resume))

    # ---- showing --------------------------------------------------------------------------------
    def show(self) -> None:
        """The banner and Resume from the running job's interlocks (called at the live rate)."""
        s = self.session
        execution = s.execution if s.phase == Phase.EXECUTING else None
        status = execution.interlocks.status if execution is not None and execution.interlocks is not None else None
        html = banner_html(status, s.area.cause)
        if html != self._banner:
            self._banner = self.gui_banner.content = html
        resumable = status is not None and status.state == "held" and status.resumable
        if self.gui_resume.disabled == resumable:
            self.gui_resume.disabled = not resumable

    def show_settings(self) -> None:
        """The arming delay as the session has it (set from the command line or another tab)."""
        delay = float(self.session.interlock_params.arming_delay_s)
        if float(self.gui_arming.value) != delay:
            self.gui_arming.value = delay

    def show_lamp_hours(self, lamp: str) -> None:
        """The lamp's hours counter from the history."""
        try:
            hours = self.session.station.lamp_hours(lamp)
        except Exception:  # a history that is down must not break the page
            log.exception("lamp hours unavailable")
            return
        self.gui_lamp_hours.content = f"Lamp **{lamp}**: {hours:.2f} h on (history)"

    # ---- decisions ------------------------------------------------------------------------------
    def on_decision(self, verdict: str) -> Any:
        """The Approve / Reject callback: asks the operator's name once per tab, and a reason to approve a FAIL."""

        def callback(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self._decide(event.client, verdict)

        return callback

    def _decide(self, client: viser.ClientHandle, verdict: str) -> None:
        name = self.operators.get(client.client_id)
        if name is None:
            self._ask_operator(client, verdict)
            return
        report = self.session.run_report or {}
        failed = report.get("verdict", "pass") != "pass" or (
            self.session.result is not None and not self.session.result.executed.verdict.passed
        )
        if verdict == "approved" and failed:
            self._ask_reason(client, name)
            return
        self._try(client, "Approve" if verdict == "approved" else "Reject",
                  lambda: self.session.decide(verdict, operator=name))  # fmt: skip

    def _try(self, client: viser.ClientHandle, title: str, action: Any) -> bool:
        try:
            action()
        except UvAppError as exc:
            notify_error(client, title, exc)
            return False
        except Exception as exc:
            log.exception("%s failed", title)
            notify_error(client, title, exc)
            return False
        return True

    def _ask_operator(self, client: viser.ClientHandle, verdict: str) -> None:
        with client.gui.add_modal("Operator") as modal:
            client.gui.add_markdown("Your name signs this tab's decisions (certificate and history).")
            text = client.gui.add_text("Operator name", initial_value="")
            ok = client.gui.add_button("Sign in", color="green")
        self.dialog = {"kind": "operator", "modal": modal, "text": text, "ok": ok}

        def sign_in(_: viser.GuiEvent) -> None:
            name = str(text.value).strip()
            if not name:
                client.add_notification(title="Operator", body="enter your name to sign", color="red",
                                        with_close_button=True, auto_close_seconds=8.0)  # fmt: skip
                return
            self.operators[client.client_id] = name
            modal.close()
            self._decide(client, verdict)

        ok.on_click(sign_in)

    def _ask_reason(self, client: viser.ClientHandle, operator: str) -> None:
        with client.gui.add_modal("Approve a FAILED run?") as modal:
            client.gui.add_markdown(
                "This run **FAILED** (some of the region is below D_req, or it was stopped). Approving it needs a"
                " written reason; it goes on the certificate and into the history."
            )
            text = client.gui.add_text("Reason", initial_value="", multiline=True)
            ok = client.gui.add_button("Approve despite FAIL", color="orange")
            cancel = client.gui.add_button("Cancel")
        self.dialog = {"kind": "reason", "modal": modal, "text": text, "ok": ok, "cancel": cancel}

        def approve(_: viser.GuiEvent) -> None:
            reason = str(text.value)
            if self._try(client, "Approve despite FAIL",
                         lambda: self.session.decide("approved", operator=operator, reason=reason)):  # fmt: skip
                modal.close()

        ok.on_click(approve)
        cancel.on_click(lambda _: modal.close())
