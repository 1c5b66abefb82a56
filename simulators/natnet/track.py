"""What the NatNet simulator replays: labelled marker trajectories, and joint centres when known.

The data type alone, so that every source of it — marker and joint-centre files
(:mod:`.recording`), raw NatNet captures (:mod:`.capture`) — builds it without importing the
others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Marker-set name used when joint centres are streamed as markers.
JOINT_SET = "coach_live"


@dataclass
class Recording:
    """(T, M, 3) marker positions in metres, Y up, with labels; optional joint centres."""

    set_name: str
    labels: tuple[str, ...]
    times: np.ndarray
    points: np.ndarray
    valid: np.ndarray
    rate_hz: float
    joints: tuple[str, ...] | None = None
    joints_pos: np.ndarray | None = None
    joints_valid: np.ndarray | None = None

    @property
    def loop_period(self) -> float:
        """Time from the first frame of one repetition to the first of the next (s)."""
        n = len(self.times)
        return float(self.times[-1] - self.times[0]) + 1.0 / self.rate_hz if n else 0.0

    @classmethod
    def from_motion(cls, motion) -> "Recording":
        """Joint centres of a :class:`~coach_live.model.Motion` as markers of the ``coach_live`` set."""
        return cls(JOINT_SET, tuple(motion.joints), np.asarray(motion.times, np.float64),
                   motion.positions, motion.valid, float(motion.rate_hz),
                   tuple(motion.joints), motion.positions, motion.valid)
