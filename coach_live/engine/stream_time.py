"""When a learner's sample times cannot continue the stream they follow.

A device clock that restarts (a looping simulator, a rebooted device) sends times that go back;
a glitch or a pause in a file can jump forward by minutes.  The resampler would drop every frame
of the first until the old time was passed, and for the second emit one output per expert period
across the gap (a burst of thousands).  :class:`StreamTime` watches one stream's times and says
when a frame must start a new segment instead: the caller then finishes its comparator and starts
a fresh one with that frame, so nothing is made up for the gap.  The live engine
(``runtime.engine_proc``) and the offline comparison (``engine.offline``) both use it, with the
same defaults.
"""

from __future__ import annotations

import math

#: Verdicts of :meth:`StreamTime.observe` that start a new stream segment.
CLOCK_RESET = "clock_resets"
TIME_JUMP = "time_jumps"

#: How far a time may fall behind the newest before it is a clock reset, not jitter (s).
CLOCK_BACK_TOLERANCE_S = 0.1
#: The longest forward step in time that a stream segment bridges (s).
MAX_TIME_GAP_S = 2.0


class StreamTime:
    """The newest sample time of one stream segment, and the verdict on each next one."""

    def __init__(self, clock_back_tolerance_s: float = CLOCK_BACK_TOLERANCE_S,
                 max_time_gap_s: float = MAX_TIME_GAP_S) -> None:
        self.clock_back_tolerance_s = clock_back_tolerance_s
        self.max_time_gap_s = max_time_gap_s
        self.newest: float | None = None

    def observe(self, time_s: float) -> str | None:
        """Note a frame's ``time_s``; :data:`CLOCK_RESET` or :data:`TIME_JUMP` when it starts a
        new segment (it is then the new segment's first time), else None.  A non-finite time
        passes unnoted (the comparator counts that frame as bad)."""
        if not math.isfinite(time_s):
            return None
        newest, self.newest = self.newest, time_s
        if newest is None:
            return None
        if time_s < newest - self.clock_back_tolerance_s:
            return CLOCK_RESET
        if time_s > newest + self.max_time_gap_s:
            return TIME_JUMP
        self.newest = max(newest, time_s)
        return None

    def reset(self) -> None:
        """Forget the segment (the stream ended)."""
        self.newest = None
