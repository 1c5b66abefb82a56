"""The glfw window loop: events → controls, source → scene → renderer → swap.

Needs an X display (or Xvfb).  Never open it in a process that already made an EGL
standalone context (Mesa refuses the mix); headless work goes through ``headless.py``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from ..errors import CoachLiveError
from .camera import OrbitCamera
from .controls import Panel, ask_capture, ask_driver, handle_key
from .hud import HudInfo
from .owntime import ExpertTime
from .pacing import FramePacer
from .recent import Recent
from .scene import ViewState
from .sources import next_feedback


class DisplayError(CoachLiveError):
    """No window can be opened here."""


class ViewerApp:
    """One window showing a source (:class:`~coach_live.viewer.sources.LiveSource` or a Timeline)."""

    def __init__(self, source, size: tuple[int, int] = (1280, 720), title: str = "coach-live view",
                 screenshot_dir: str | Path = ".", visible: bool = True):
        import glfw
        import moderngl

        if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            raise DisplayError("no display to open a window on (DISPLAY is not set); use --headless, "
                               "or run under 'xvfb-run -a'")
        if not glfw.init():
            raise DisplayError("glfw could not initialise the display; use --headless")
        self.glfw = glfw
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        glfw.window_hint(glfw.VISIBLE, visible)
        self.window = glfw.create_window(size[0], size[1], title, None, None)
        if not self.window:
            glfw.terminate()
            raise DisplayError("could not open an OpenGL 3.3 window; use --headless")
        glfw.make_context_current(self.window)
        glfw.swap_interval(0)
        self.ctx = moderngl.create_context()
        from .renderer import Renderer

        self.renderer = Renderer(self.ctx)
        self.source = source
        self.state = ViewState.coach()
        self.camera = OrbitCamera()
        self.expert_time = ExpertTime()  # the CLI gives it the expert's motion for own time
        self.recent = Recent()  # the frames drawn before: paths, stillness, the default view
        self.info = HudInfo()
        self.screenshot_dir = Path(screenshot_dir)
        self.feedback = None
        self.frames = 0
        self._fps_t, self._fps_n = time.monotonic(), 0
        self._press: tuple[float, float] | None = None
        self._drag_slider = False
        self._drag_timeline = False
        self._cursor = (0.0, 0.0)
        self.quit = False
        self._redraw = True  # an input event changed the picture since the last frame
        glfw.set_framebuffer_size_callback(self.window, self._on_redraw)
        glfw.set_window_refresh_callback(self.window, self._on_redraw)
        glfw.set_key_callback(self.window, self.on_key)
        glfw.set_char_callback(self.window, self.on_char)
        glfw.set_mouse_button_callback(self.window, self.on_mouse)
        glfw.set_cursor_pos_callback(self.window, self.on_cursor)
        glfw.set_scroll_callback(self.window, self.on_scroll)

    # -- geometry helpers -----------------------------------------------------------------
    def size(self) -> tuple[int, int]:
        return tuple(self.glfw.get_framebuffer_size(self.window))  # type: ignore[return-value]

    def _to_pixels(self, x: float, y: float) -> tuple[float, float]:
        ww, wh = self.glfw.get_window_size(self.window)
        fw, fh = self.size()
        return x * fw / max(ww, 1), y * fh / max(wh, 1)

    # -- events ---------------------------------------------------------------------------
    def _on_redraw(self, *_args) -> None:
        self._redraw = True

    def on_char(self, _win, codepoint: int) -> None:
        self._redraw = True
        ch = chr(codepoint)
        if ch in "?/[],.-=0123":
            self._action(ch)
        elif ch.isalpha():
            self._action(ch.upper())

    def on_key(self, _win, key: int, _scancode: int, action: int, _mods: int) -> None:
        glfw = self.glfw
        if action not in (glfw.PRESS, glfw.REPEAT):
            return
        self._redraw = True
        names = {glfw.KEY_SPACE: "SPACE", glfw.KEY_ESCAPE: "ESCAPE", glfw.KEY_LEFT: ",", glfw.KEY_RIGHT: "."}
        if key in names:
            self._action(names[key])

    def _action(self, key: str) -> None:
        before = (self.state.level, self.state.sensitivity)
        action = handle_key(key, self.state, self.camera)
        timeline = getattr(self.source, "timeline", None)
        if action == "pause":
            if timeline is not None:
                timeline.paused = not timeline.paused
            else:
                self.info.paused = not self.info.paused
        elif action == "screenshot":
            self.screenshot()
        elif action == "quit":
            self.quit = True
        elif timeline is not None and action in ("step_back", "step_forward"):
            timeline.step(-1 if action == "step_back" else 1)
        elif timeline is not None and action in ("slower", "faster"):
            timeline.faster(0.5 if action == "slower" else 2.0)
        elif action == "capture_expert":
            ask_capture(self.source, self.info)
        else:
            ask_driver(action, self.source, self.info)
        self._controls_changed(before)

    def _controls_changed(self, before: tuple[str, float]) -> None:
        send = getattr(self.source, "send_control", None)
        if send is None:
            return
        if self.state.level != before[0]:
            send({"cmd": "set_level", "value": self.state.level})
        if self.state.sensitivity != before[1]:
            send({"cmd": "set_sensitivity", "value": self.state.sensitivity})

    def on_mouse(self, _win, button: int, action: int, _mods: int) -> None:
        glfw = self.glfw
        if button != glfw.MOUSE_BUTTON_LEFT:
            return
        self._redraw = True
        x, y = self._cursor
        panel = Panel(*self.size(), layout=self.state.layout)
        timeline = getattr(self.source, "timeline", None)
        if action == glfw.PRESS:
            hit = panel.hit(x, y, timeline=timeline is not None and timeline.duration > 0,
                            driver=hasattr(self.source, "send_control"))
            before = (self.state.level, self.state.sensitivity)
            if hit == "timeline":
                self._drag_timeline = True
                timeline.scrub(panel.timeline_fraction(x) * timeline.duration)
            elif hit == "slider":
                self._drag_slider = True
                self.state.sensitivity = panel.value_at(x)
            elif hit and hit.startswith("level:"):
                self.state.level = hit.split(":", 1)[1]
            elif hit == "expert_time":
                self.state.toggle_expert_time()
            elif hit and hit.startswith("driver:"):
                ask_driver(hit.split(":", 1)[1], self.source, self.info)
            elif hit == "capture":
                ask_capture(self.source, self.info)
            elif hit and hit.startswith("view:"):
                self.camera.view = hit.split(":", 1)[1]
            elif hit is None:
                self._press = (x, y)
            self._controls_changed(before)
        elif action == glfw.RELEASE:
            if self._press is not None and np.hypot(x - self._press[0], y - self._press[1]) < 4:
                self.click(x, y)
            self._press, self._drag_slider, self._drag_timeline = None, False, False

    def on_cursor(self, _win, wx: float, wy: float) -> None:
        x, y = self._to_pixels(wx, wy)
        px, py = self._cursor
        self._cursor = (x, y)
        self._redraw = self._redraw or self._drag_timeline or self._drag_slider or self._press is not None
        if self._drag_timeline:
            timeline = self.source.timeline
            timeline.scrub(Panel(*self.size()).timeline_fraction(x) * timeline.duration)
        elif self._drag_slider:
            before = (self.state.level, self.state.sensitivity)
            self.state.sensitivity = Panel(*self.size()).value_at(x)
            self._controls_changed(before)
        elif self._press is not None:
            self.camera.orbit(-(x - px) * 0.01, (y - py) * 0.01)

    def on_scroll(self, _win, _dx: float, dy: float) -> None:
        self._redraw = True
        self.camera.zoom(0.9 ** dy)

    def click(self, x: float, y: float) -> str | None:
        """A click on a joint toggles its arrow (and tells the engine); returns the arrow's name."""
        hit = self.renderer.pick(x, y)
        if hit is None or self.feedback is None:
            return None
        joints = tuple(self.feedback.joints)
        name = self.state.toggle_joint(hit[1], joints)
        send = getattr(self.source, "send_control", None)
        if send is not None and name is not None:
            from ..model import Skeleton

            for j in Skeleton(joints).groups(self.state.level)[name]:
                send({"cmd": "set_joint", "joint": j, "enabled": j not in self.state.hidden_joints})
        return name

    # -- frames ---------------------------------------------------------------------------
    def screenshot(self) -> Path:
        from PIL import Image

        w, h = self.size()
        raw = self.ctx.screen.read(components=3, alignment=1)
        img = np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3)[::-1]
        self.screenshot_dir.mkdir(parents=True, exist_ok=True)
        path = self.screenshot_dir / time.strftime("coach-live-%Y%m%d-%H%M%S.png")
        Image.fromarray(img).save(path)
        self.info.notice = f"saved {path}"
        return path

    def draw_frame(self) -> None:
        """Poll the source, render, swap: when ``swap_buffers`` returns the frame is shown."""
        now = time.monotonic()
        self.feedback = next_feedback(self.source, self.info, self.feedback, now)
        scene = self.expert_time.scene(self.feedback, self.state, self.info, self.source, self.recent)
        self.ctx.screen.use()
        self.renderer.render(self.size(), scene, self.state, self.camera, self.info)
        self.glfw.swap_buffers(self.window)
        self.frames += 1
        self._fps_n += 1
        if now - self._fps_t >= 0.5:
            self.info.fps = self._fps_n / (now - self._fps_t)
            self._fps_t, self._fps_n = now, 0

    def _pump(self) -> bool:
        """Process window events; True when one changed what the next frame shows (or quits)."""
        self.glfw.poll_events()
        redraw, self._redraw = self._redraw, False
        return redraw or self.quit or bool(self.glfw.window_should_close(self.window))

    def run(self, max_frames: int | None = None) -> int:
        """Loop until the window closes, Esc, or ``max_frames``; returns 0.  Each frame starts
        when :class:`FramePacer` says: at once when new feedback or input arrives, otherwise on
        the idle / playback clock."""
        glfw = self.glfw
        pacer = FramePacer(self.source)
        try:
            while not glfw.window_should_close(self.window) and not self.quit:
                pacer.wait(self._pump)
                if glfw.window_should_close(self.window) or self.quit:
                    break
                self.draw_frame()
                if max_frames is not None and self.frames >= max_frames:
                    break
        finally:
            self.close()
        return 0

    def close(self) -> None:
        if self.window is not None:
            self.glfw.destroy_window(self.window)
            self.window = None
            self.glfw.terminate()
