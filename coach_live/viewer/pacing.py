"""When the viewer starts its next frame: as soon as there is something new to show.

A fixed clock (or render-sleep-render) makes a feedback message that lands just after a frame
started wait for that frame, then for the next one: up to two frames of added latency.  The
pacer instead blocks on the live source's sockets (a ZeroMQ poll) until a message is readable,
so the frame that shows it starts the moment it arrives, or the moment the frame in progress
ends.  Without news it still draws every ``idle_s`` (the HUD clock and the *waiting for data*
banner), a playing recording every ``1 / play_fps``, and at once after an input event.
"""

from __future__ import annotations

import time
from typing import Callable


class FramePacer:
    """Blocks in :meth:`wait` until the next frame is due.

    ``source`` is a :class:`~coach_live.viewer.sources.LiveSource` (it has ``wait(timeout_s)``)
    or a :class:`~coach_live.viewer.sources.Timeline` (it has ``paused``).  ``pump``, if given,
    processes window input and returns True when it changed something; it is called at least
    every ``slice_s`` while waiting, so input stays responsive while the socket is quiet.
    """

    def __init__(self, source, *, idle_s: float = 0.25, play_fps: float = 60.0, slice_s: float = 0.005):
        self.source = source
        self.idle_s = idle_s
        self.play_s = 1.0 / play_fps
        self.slice_s = slice_s
        self._last = float("-inf")

    def _interval(self) -> float:
        timeline = getattr(self.source, "timeline", None)
        if timeline is not None and not timeline.paused:
            return self.play_s
        return self.idle_s

    def wait(self, pump: Callable[[], bool] | None = None) -> str:
        """Return when the next frame should start, saying why: 'data', 'input' or 'clock'."""
        deadline = self._last + self._interval()
        wait_data = getattr(self.source, "wait", None)
        why = "clock"
        while True:
            if pump is not None and pump():
                why = "input"
                break
            left = deadline - time.monotonic()
            if left <= 0:
                break
            step = min(left, self.slice_s) if pump is not None else left
            if wait_data is not None:
                if wait_data(step):
                    why = "data"
                    break
            else:
                time.sleep(step)
        self._last = time.monotonic()
        return why
