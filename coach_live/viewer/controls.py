"""User input: the on-screen control panel (level buttons, sensitivity slider, expert-time
button), the view buttons (auto / front / side / top, bottom right of the expert view), the
driver buttons above the panel (live only: heading reset, recalibration) with the live expert
capture button beside them, and the keys.  Also where the views go (:func:`viewports`).

Window-system independent: the glfw loop (``app.py``) translates its events into calls here,
and tests can call the same functions with synthetic positions.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..model import GROUP_LEVELS
from .camera import OrbitCamera
from .hud import cell_width
from .scene import ViewState

if TYPE_CHECKING:
    from .hud import HudInfo

Rect = tuple[float, float, float, float]  # x, y (top-left), w, h in window pixels

PANEL_H = 40
SENSITIVITY_MAX = 0.5  # metres at the slider's right end
SENSITIVITY_STEP = 0.01
SENSITIVITY_LABEL = "sensitivity"
#: The expert-time button's label per mode (``ViewState.expert_time``), and the word before it.
EXPERT_TIME_LABELS = {"aligned": "aligned", "own": "own time"}
EXPERT_TIME_CAPTION = "expert"
#: Driver commands (engine control commands the engine forwards to the performer's driver) →
#: their button labels, right to left from the window's right edge, just above the panel.
DRIVER_BUTTONS = {"recalibrate": "recalibrate", "reset_heading": "reset heading"}
#: The camera view buttons (``camera.view`` names → labels), left to right.
VIEW_BUTTONS = {"auto": "auto", "front": "front", "side": "side", "top": "top"}
#: The live expert capture button's label (key X): the engine stores the last repetition as an expert.
CAPTURE_LABEL = "capture expert"
_BUTTON_H = 24.0


def _button_w(label: str) -> float:
    """A button's width: its label in the HUD font plus 6 px each side."""
    return 12.0 + cell_width() * len(label)


def _expert_button_w() -> float:
    return max(_button_w(v) for v in EXPERT_TIME_LABELS.values())


def _expert_block_w() -> float:
    """Room the right end of the panel keeps for the caption and the expert-time button."""
    return cell_width() * len(EXPERT_TIME_CAPTION) + 8 + _expert_button_w() + 10


def viewports(size: tuple[int, int], layout: str) -> dict[str, tuple[int, int, int, int]]:
    """Expert above learner (``stacked``) or left of it (``side``), both above the control panel."""
    w, h = size
    usable = max(2, h - PANEL_H)
    if layout == "side":
        return {"expert": (0, 0, w // 2, usable), "learner": (w // 2, 0, w - w // 2, usable)}
    return {"expert": (0, 0, w, usable // 2), "learner": (0, usable // 2, w, usable - usable // 2)}


def _inside(r: Rect, x: float, y: float) -> bool:
    return r[0] <= x <= r[0] + r[2] and r[1] <= y <= r[1] + r[3]


@dataclass
class Panel:
    """Layout of the bottom control panel for a window of ``width`` x ``height`` pixels."""

    width: int
    height: int
    layout: str = "stacked"

    @property
    def area(self) -> Rect:
        return (0.0, float(self.height - PANEL_H), float(self.width), float(PANEL_H))

    def level_buttons(self) -> dict[str, Rect]:
        y = self.height - PANEL_H + 8
        out, x = {}, 10.0
        for level in GROUP_LEVELS:
            w = _button_w(level)
            out[level] = (x, float(y), w, 24.0)
            x += w + 6
        return out

    def slider_track(self) -> Rect:
        """The sensitivity slider's track: right of the level buttons and its label."""
        last = list(self.level_buttons().values())[-1]
        x0 = last[0] + last[2] + 12 + cell_width() * len(SENSITIVITY_LABEL) + 10
        w = max(80.0, self.width - x0 - 230.0 - _expert_block_w())
        return (x0, float(self.height - PANEL_H / 2 - 3), w, 6.0)

    def slider_hit(self) -> Rect:
        x, y, w, h = self.slider_track()
        return (x - 8, y - 12, w + 16, h + 24)

    def knob_x(self, sensitivity: float) -> float:
        x, _, w, _ = self.slider_track()
        return x + w * min(max(sensitivity / SENSITIVITY_MAX, 0.0), 1.0)

    def value_at(self, px: float) -> float:
        x, _, w, _ = self.slider_track()
        return round(min(max((px - x) / w, 0.0), 1.0) * SENSITIVITY_MAX, 3)

    def expert_time_button(self) -> Rect:
        """The button that switches the expert view between aligned and its own time."""
        w = _expert_button_w()
        return (self.width - 10 - w, float(self.height - PANEL_H + 8), w, 24.0)

    def driver_buttons(self) -> dict[str, Rect]:
        """The driver command buttons (live views only), at the bottom right of the learner view:
        it is there in both layouts, and nothing else is drawn there live."""
        out, x = {}, float(self.width - 10)
        y = float(self.height - PANEL_H - 8 - 24)
        for op, label in DRIVER_BUTTONS.items():
            w = _button_w(label)
            x -= w
            out[op] = (x, y, w, 24.0)
            x -= 6
        return out

    def capture_button(self) -> Rect:
        """The live expert capture button: left of the driver buttons on their row, or above
        their right end where that row would reach out of the learner view."""
        w, row = _button_w(CAPTURE_LABEL), float(self.height - PANEL_H - 8 - _BUTTON_H)
        x = min(r[0] for r in self.driver_buttons().values()) - 6 - w
        if x < viewports((self.width, self.height), self.layout)["learner"][0] + 10:
            return (self.width - 10 - w, row - _BUTTON_H - 6, w, _BUTTON_H)
        return (x, row, w, _BUTTON_H)

    def view_buttons(self) -> dict[str, Rect]:
        """The camera view buttons, at the bottom right of the expert view (above the timeline)."""
        x, y, w, h = viewports((self.width, self.height), self.layout)["expert"]
        right, top = float(x + w - 10), float(y + h - 16 - _BUTTON_H)
        widths = [_button_w(label) for label in VIEW_BUTTONS.values()]
        left = right - sum(widths) - 6 * (len(widths) - 1)
        out = {}
        for name, bw in zip(VIEW_BUTTONS, widths):
            out[name] = (left, top, bw, _BUTTON_H)
            left += bw + 6
        return out

    def timeline_track(self) -> Rect:
        """The scrub bar of recorded sources, just above the panel."""
        return (10.0, float(self.height - PANEL_H - 12), float(self.width - 20), 6.0)

    def timeline_fraction(self, px: float) -> float:
        x, _, w, _ = self.timeline_track()
        return min(max((px - x) / w, 0.0), 1.0)

    def hit(self, x: float, y: float, timeline: bool = False, driver: bool = False) -> str | None:
        """What a click at (x, y) lands on: ``"slider"``, ``"level:<name>"``, ``"expert_time"``,
        ``"view:<name>"``, ``"timeline"`` (recorded sources only), ``"driver:<command>"`` and
        ``"capture"`` (live sources only), ``"panel"`` or None."""
        if driver:
            for op, r in self.driver_buttons().items():
                if _inside(r, x, y):
                    return f"driver:{op}"
            if _inside(self.capture_button(), x, y):
                return "capture"
        for name, r in self.view_buttons().items():
            if _inside(r, x, y):
                return f"view:{name}"
        if timeline:
            tx, ty, tw, th = self.timeline_track()
            if _inside((tx - 4, ty - 6, tw + 8, th + 12), x, y):
                return "timeline"
        if _inside(self.slider_hit(), x, y):
            return "slider"
        for level, r in self.level_buttons().items():
            if _inside(r, x, y):
                return f"level:{level}"
        if _inside(self.expert_time_button(), x, y):
            return "expert_time"
        if _inside(self.area, x, y):
            return "panel"
        return None


#: Keys the viewer understands (names as :func:`handle_key` takes them) → action names.
KEYMAP = {
    "L": "level", "[": "sens_down", "]": "sens_up", "SPACE": "pause", "R": "reset_view",
    "S": "screenshot", "?": "help", "/": "help", "F": "follow", "V": "layout", "G": "ghost",
    ",": "step_back", ".": "step_forward", "-": "slower", "=": "faster", "E": "expert_time", "ESCAPE": "quit",
    "H": "reset_heading", "C": "recalibrate", "X": "capture_expert", "K": "key_frames",
    "A": "angle",
    "0": "view:auto", "1": "view:front", "2": "view:side", "3": "view:top",
}


def capture_name(expert: str | None, performer: str, now: time.struct_time | None = None) -> str:
    """``<expert>_<performer>_<HHMMSS>``: the name a live capture stores the take under (the
    expert's stored name, or its file's stem, in lower-case letters, digits and ``_``)."""
    stem = re.sub(r"[^a-z0-9_]+", "_", Path(expert).stem.lower()).strip("_") if expert else ""
    who = re.sub(r"[^a-z0-9_]+", "_", performer.lower()).strip("_") or "performer"
    return f"{stem or 'expert'}_{who}_{time.strftime('%H%M%S', now or time.localtime())}"


def ask_capture(source: object, info: HudInfo, now: time.struct_time | None = None) -> dict | None:
    """Ask the engine (through ``source.send_control``, which never blocks) to store the shown
    performer's last repetition as a new expert: ``{"cmd": "capture_expert", "performer": PID,
    "name": NAME, "rep": -1}`` (-1: the last finished one).  The HUD notice names it at once and
    the engine's answer replaces it (``sources.ControlClient``).  Returns the request, or None
    when nothing was sent (a recording, or no performer on screen yet: the notice says so)."""
    send = getattr(source, "send_control", None)
    performer = getattr(source, "performer", None)
    if send is None:
        info.notice = "no engine to ask: capturing an expert needs a live view"
        return None
    if performer is None:
        info.notice = "no performer on screen yet: wait for the first frames, then try again"
        return None
    spec = getattr(source, "expert_spec", None)
    name = capture_name(spec() if spec is not None else None, performer, now)
    request = {"cmd": "capture_expert", "performer": performer, "name": name, "rep": -1}
    send(request)
    info.notice = f"capturing expert {name} ..."
    return request


def driver_request(action: str | None, performer: str | None) -> dict | None:
    """The engine control request of a driver action (key H or C, or a driver button) for
    ``performer`` (None: every performer the engine serves), or None for any other action."""
    if action not in DRIVER_BUTTONS:
        return None
    return {"cmd": action, **({"performer": performer} if performer else {})}


def ask_driver(action: str | None, source: object, info: HudInfo) -> bool:
    """Send a driver action to the engine through ``source`` (its ``send_control``, which never
    blocks), for the performer it shows (never to every performer: nothing is sent before one
    is on screen); True when one was sent.  The answer comes back as the
    HUD notice (:meth:`~coach_live.viewer.sources.LiveSource.fill`); a source without an engine
    (a recording) says so there instead."""
    performer = getattr(source, "performer", None)
    request = driver_request(action, performer)
    if request is None:
        return False
    send = getattr(source, "send_control", None)
    if send is None:
        info.notice = "no engine to ask: heading reset and recalibration need a live view"
        return False
    if performer is None:  # the view follows the first performer it hears from: none yet
        info.notice = "no performer on screen yet: wait for the first frames, then try again"
        return False
    send(request)
    return True


def handle_key(key: str, state: ViewState, camera: OrbitCamera) -> str | None:
    """Apply a key to the view state and camera; returns the action name (the caller handles
    the ones that reach outside: pause, screenshot, stepping, speed, quit, the driver
    commands, see :func:`driver_request`, and the expert capture, :func:`ask_capture`), or None."""
    action = KEYMAP.get(key)
    if action == "level":
        state.cycle_level()
    elif action == "sens_down":
        state.sensitivity = round(max(0.0, state.sensitivity - SENSITIVITY_STEP), 3)
    elif action == "sens_up":
        state.sensitivity = round(min(SENSITIVITY_MAX, state.sensitivity + SENSITIVITY_STEP), 3)
    elif action == "reset_view":
        camera.reset()
    elif action == "help":
        state.show_help = not state.show_help
    elif action == "follow":
        camera.follow = not camera.follow
    elif action == "layout":
        state.layout = "side" if state.layout == "stacked" else "stacked"
    elif action == "ghost":
        state.show_ghost = not state.show_ghost
    elif action == "key_frames":
        state.show_key_frames = not state.show_key_frames
    elif action == "angle":
        state.cycle_angle()
    elif action == "expert_time":
        state.toggle_expert_time()
    elif action is not None and action.startswith("view:"):
        camera.view = action.split(":", 1)[1]
    return action
