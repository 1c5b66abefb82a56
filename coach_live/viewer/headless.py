"""Offscreen rendering (moderngl standalone EGL): snapshots and pixel tests, no display needed.

Never create this context in a process that also opens a glfw window: Mesa refuses to mix an
EGL standalone context with a GLX window context in one process (see docs/viewer.md).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import moderngl
import numpy as np
from PIL import Image

from ..errors import CoachLiveError
from ..model import Feedback
from .camera import OrbitCamera
from .hud import HudInfo
from .owntime import ExpertTime
from .pacing import FramePacer
from .recent import Recent
from .renderer import Renderer
from .scene import ViewState
from .sources import next_feedback


class HeadlessError(CoachLiveError):
    """No offscreen GL context could be created."""


class OffscreenViewer:
    """A renderer bound to an offscreen framebuffer of a fixed size; ``draw`` returns RGB pixels."""

    def __init__(self, size: tuple[int, int] = (1280, 720), samples: int = 0):
        try:
            self.ctx = moderngl.create_context(standalone=True, backend="egl")
        except Exception as exc:  # moderngl raises plain Exceptions for context failures
            raise HeadlessError(f"cannot create an offscreen OpenGL context ({exc}); install Mesa EGL "
                                "(Debian: libegl1 libegl-mesa0 libgl1-mesa-dri)") from None
        self.size = size
        self.samples = samples
        self.fbo = self.ctx.simple_framebuffer(size, samples=samples)
        self.resolve = self.ctx.simple_framebuffer(size) if samples else self.fbo
        self.renderer = Renderer(self.ctx)
        self.state = ViewState.coach()
        self.camera = OrbitCamera()
        self.expert_time = ExpertTime()  # the CLI gives it the expert's motion for own time
        self.recent = Recent()  # the frames drawn before: paths, stillness, the default view

    def _render(self, feedback: Feedback | None, info: HudInfo, source: object = None) -> None:
        """Draw one frame into the offscreen framebuffer (the window's draw, minus the swap)."""
        self.fbo.use()
        scene = self.expert_time.scene(feedback, self.state, info, source, self.recent)
        self.renderer.render(self.size, scene, self.state, self.camera, info)

    def describe(self) -> dict:
        """What the last frame drew (``Renderer.describe``): the ``--scene`` JSON."""
        return self.renderer.describe()

    def draw(self, feedback: Feedback | None, info: HudInfo | None = None, source: object = None) -> np.ndarray:
        """Render one frame and read it back as (H, W, 3) uint8, row 0 at the top; ``source``
        (the feedback's source) tells own time when the repetition started."""
        self._render(feedback, info or HudInfo(), source)
        if self.samples:
            self.ctx.copy_framebuffer(self.resolve, self.fbo)
        raw = self.resolve.read(components=3, alignment=1)
        img = np.frombuffer(raw, dtype=np.uint8).reshape(self.size[1], self.size[0], 3)
        return img[::-1].copy()

    def show(self, source, info: HudInfo, shown: Feedback | None = None) -> Feedback | None:
        """One frame of a live or recorded source, exactly as the window draws it, finished on
        the GPU (``ctx.finish()``: headless, that is when a frame is *shown*; nothing is read
        back).  Returns the Feedback drawn, to pass back as ``shown`` next time."""
        shown = next_feedback(source, info, shown, time.monotonic())
        self._render(shown, info, source)
        self.ctx.finish()
        return shown

    def run(self, source, seconds: float, on_frame: Callable[[int, Feedback | None], None] | None = None) -> int:
        """The window's loop without a window: frames paced by :class:`FramePacer` for
        ``seconds``; ``on_frame(start_ns, feedback)`` after each.  Returns the frame count."""
        pacer, info, shown, frames = FramePacer(source), HudInfo(), None, 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pacer.wait()
            start_ns = time.monotonic_ns()
            shown = self.show(source, info, shown)
            frames += 1
            if on_frame is not None:
                on_frame(start_ns, shown)
        return frames

    def release(self) -> None:
        self.ctx.release()


def writable(path: str | Path, what: str) -> Path:
    """``path`` as a Path once its folder exists (made here) and the file can be written there;
    else a one-line :class:`CoachLiveError` naming ``what`` (checked before rendering, so a bad
    path costs nothing and leaves nothing half written)."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        existed = p.exists()
        with open(p, "ab"):
            pass
        if not existed:
            p.unlink()
    except OSError as exc:
        raise CoachLiveError(f"cannot write {what} {str(p)!r}: {exc.strerror or exc}") from None
    return p


def save_scene(description: dict, path: str | Path) -> Path:
    """Write a frame's description (:meth:`OffscreenViewer.describe`) as JSON, creating the folder."""
    p = writable(path, "the scene")
    try:
        p.write_text(json.dumps(description, indent=1) + "\n")
    except OSError as exc:
        raise CoachLiveError(f"cannot write the scene {str(p)!r}: {exc.strerror or exc}") from None
    return p


def save_png(pixels: np.ndarray, path: str | Path) -> Path:
    """Write (H, W, 3) uint8 pixels as PNG, creating the parent folder."""
    p = writable(path, "the snapshot")
    try:
        Image.fromarray(pixels).save(p, format="PNG")
    except OSError as exc:
        raise CoachLiveError(f"cannot write the snapshot {str(p)!r}: {exc.strerror or exc}") from None
    return p
