"""What the engine process accepts from its peers: how many performers, and how time may move.

The engine serves whatever publishes on its frame socket, so a bad or buggy peer must cost it a
counted drop, not memory or silence.  :class:`EngineLimits` holds the bounds (session config
``[engine.limits]``, defaults below); :class:`~coach_live.engine.stream_time.StreamTime` (shared
with the offline comparison) watches one performer's sample times and says when a frame cannot
continue the stream it follows: a device clock that restarted (a looping simulator, a rebooted
device) or a jump forward longer than the engine should bridge.
Either way the engine ends that performer's stream segment as at an end-of-stream message and
starts a new one with the frame, so feedback resumes at once and nothing is made up for the gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from ..config import check_keys
from ..engine.stream_time import CLOCK_BACK_TOLERANCE_S, CLOCK_RESET, MAX_TIME_GAP_S, TIME_JUMP, StreamTime
from ..errors import ConfigError

__all__ = ["CLOCK_RESET", "TIME_JUMP", "EngineLimits", "StreamTime"]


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
    clock_back_tolerance_s: float = CLOCK_BACK_TOLERANCE_S
    max_time_gap_s: float = MAX_TIME_GAP_S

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
