"""User input: the on-screen control panel (level buttons, sensitivity slider, expert-time
button), the driver buttons above it (live only: heading reset, recalibration) and the keys.

Window-system independent: the glfw loop (``app.py``) translates its events into calls here,
and tests can call the same functions with synthetic positions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..model import GROUP_LEVELS
from .camera import OrbitCamera
from .scene import ViewState

if TYPE_CHECKING:
    from .hud import HudInfo

Rect = tuple[float, float, float, float]  # x, y (top-left), w, h in window pixels

PANEL_H = 40
SENSITIVITY_MAX = 0.5  # metres at the slider's right end
SENSITIVITY_STEP = 0.01
#: The expert-time button's label per mode (``ViewState.expert_time``), and the word before it.
EXPERT_TIME_LABELS = {"aligned": "aligned", "own": "own time"}
EXPERT_TIME_CAPTION = "expert"
_EXPERT_BUTTON_W = 12.0 + 9.0 * max(len(v) for v in EXPERT_TIME_LABELS.values())
#: Room the right end of the panel keeps for the caption and the expert-time button.
_EXPERT_BLOCK_W = 9.0 * len(EXPERT_TIME_CAPTION) + 8 + _EXPERT_BUTTON_W + 10
#: Driver commands (engine control commands the engine forwards to the performer's driver) →
#: their button labels, right to left from the window's right edge, just above the panel.
DRIVER_BUTTONS = {"recalibrate": "recalibrate", "reset_heading": "reset heading"}


def _inside(r: Rect, x: float, y: float) -> bool:
    return r[0] <= x <= r[0] + r[2] and r[1] <= y <= r[1] + r[3]


@dataclass
class Panel:
    """Layout of the bottom control panel for a window of ``width`` x ``height`` pixels."""

    width: int
    height: int

    @property
    def area(self) -> Rect:
        return (0.0, float(self.height - PANEL_H), float(self.width), float(PANEL_H))

    def level_buttons(self) -> dict[str, Rect]:
        y = self.height - PANEL_H + 8
        out, x = {}, 10.0
        for level in GROUP_LEVELS:
            w = 12.0 + 9.0 * len(level)
            out[level] = (x, float(y), w, 24.0)
            x += w + 6
        return out

    def slider_track(self) -> Rect:
        x0 = 330.0
        w = max(80.0, self.width - x0 - 230.0 - _EXPERT_BLOCK_W)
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
        return (self.width - 10 - _EXPERT_BUTTON_W, float(self.height - PANEL_H + 8), _EXPERT_BUTTON_W, 24.0)

    def driver_buttons(self) -> dict[str, Rect]:
        """The driver command buttons (live views only), at the bottom right of the learner view:
        it is there in both layouts, and nothing else is drawn there live."""
        out, x = {}, float(self.width - 10)
        y = float(self.height - PANEL_H - 8 - 24)
        for op, label in DRIVER_BUTTONS.items():
            w = 12.0 + 9.0 * len(label)
            x -= w
            out[op] = (x, y, w, 24.0)
            x -= 6
        return out

    def timeline_track(self) -> Rect:
        """The scrub bar of recorded sources, just above the panel."""
        return (10.0, float(self.height - PANEL_H - 12), float(self.width - 20), 6.0)

    def timeline_fraction(self, px: float) -> float:
        x, _, w, _ = self.timeline_track()
        return min(max((px - x) / w, 0.0), 1.0)

    def hit(self, x: float, y: float, timeline: bool = False, driver: bool = False) -> str | None:
        """What a click at (x, y) lands on: ``"slider"``, ``"level:<name>"``, ``"expert_time"``,
        ``"timeline"`` (recorded sources only), ``"driver:<command>"`` (live sources only),
        ``"panel"`` or None."""
        if driver:
            for op, r in self.driver_buttons().items():
                if _inside(r, x, y):
                    return f"driver:{op}"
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
    "H": "reset_heading", "C": "recalibrate",
}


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
    the ones that reach outside: pause, screenshot, stepping, speed, quit, and the driver
    commands, see :func:`driver_request`), or None."""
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
    elif action == "expert_time":
        state.toggle_expert_time()
    return action
