"""What the engine process accepts from its peers: how many performers, and how time may move.

The engine serves whatever publishes on its frame socket, so a bad or buggy peer must cost it a
counted drop, not memory or silence.  :class:`EngineLimits` holds the bounds (session config
``[engine.limits]``, defaults below); :class:`StreamTime` watches one performer's sample times
and says when a frame cannot continue the stream it follows: a device clock that restarted (a
looping simulator, a rebooted device) or a jump forward longer than the engine should bridge.
Either way the engine ends that performer's stream segment as at an end-of-stream message and
starts a new one with the frame, so feedback resumes at once and nothing is made up for the gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from ..config import check_keys
from ..errors import ConfigError

#: Verdicts of :meth:`StreamTime.observe` that start a new stream segment.
CLOCK_RESET = "clock_resets"
TIME_JUMP = "time_jumps"


@dataclass(frozen=True)
class EngineLimits:
    """Bounds on what peers may make the engine hold or do.

    ``max_performers``: distinct performer ids served at once; frames and hellos for more are
    refused and counted (``refused`` in status), so a flood of ids cannot grow the engine or its
    status.  ``clock_back_tolerance_s``: how far a frame's ``time_s`` may fall behind the newest
    before it counts as a device clock reset (less is jitter: the comparator drops the frame).
    ``max_time_gap_s``: the longest forward step in ``time_s`` the comparator bridges; a longer
    one ends the segment (the resampler would otherwise emit one output per expert period across
    the gap, a burst of thousands of messages).
    """

    max_performers: int = 64
    clock_back_tolerance_s: float = 0.1
    max_time_gap_s: float = 2.0

    def __post_init__(self) -> None:
        if not (isinstance(self.max_performers, int) and not isinstance(self.max_performers, bool)
                and self.max_performers >= 1):
            raise ConfigError(f"max_performers must be a whole number of at least 1, not {self.max_performers!r}")
        for name in ("clock_back_tolerance_s", "max_time_gap_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < math.inf):
                raise ConfigError(f"{name} must be a positive number of seconds, not {value!r}")

    @classmethod
    def from_table(cls, table: dict[str, Any], where: str) -> "EngineLimits":
        """Limits from a config table (``[engine.limits]``); unknown keys are an error naming the valid ones."""
        check_keys(table, {f.name for f in fields(cls)}, where)
        try:
            return cls(**table)
        except ConfigError as exc:
            raise ConfigError(f"{exc} (in {where})") from None


class StreamTime:
    """The newest sample time of one performer's stream segment, and the verdict on each next one."""

    def __init__(self, limits: EngineLimits) -> None:
        self.limits = limits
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
        if time_s < newest - self.limits.clock_back_tolerance_s:
            return CLOCK_RESET
        if time_s > newest + self.limits.max_time_gap_s:
            return TIME_JUMP
        self.newest = max(newest, time_s)
        return None

    def reset(self) -> None:
        """Forget the segment (the stream ended)."""
        self.newest = None
