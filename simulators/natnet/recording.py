"""What the NatNet simulator replays: labelled marker trajectories (and joint centres when known).

A marker file (C3D, TRC: anything ``coach_live.io.load_markers`` reads) is streamed with its real
labels; a joint-centre file (anything ``load_motion`` reads, a recorded session included once the
runtime registers its reader) is streamed as labelled markers of a ``coach_live`` marker set
named after the joints, which the driver maps straight back; a raw NatNet capture (``.pcapng``)
is streamed with the labels of its MODELDEF (:mod:`.capture`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coach_live.errors import CoachLiveError, FormatError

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


def load_recording(path: str | Path, *, markerset: str | None = None, joints: bool = False) -> Recording:
    """Read ``path`` for replay: as markers when it is a marker file (unless ``joints``), else as
    joint centres.  Joint centres are also computed for marker files when a marker set matches,
    so that ``--skeleton`` works for both."""
    from coach_live import io

    p = Path(path)
    if not p.exists():
        raise FormatError(f"cannot replay '{p}': no such file; give a C3D, TRC, pcapng or joint-centre recording")
    if p.suffix.lower() == ".pcapng":
        from .capture import load_capture

        return load_capture(p)
    md = None
    if not joints and hasattr(io, "load_markers"):
        try:
            md = io.load_markers(p)
        except FormatError:
            md = None
    motion = None
    try:
        motion = io.load_motion(p, markerset=markerset)
    except CoachLiveError:
        if md is None:
            raise
    if md is None:
        return Recording.from_motion(motion)
    rec = Recording(p.stem or "markers", md.labels, md.times, md.points, md.valid, float(md.rate_hz))
    if motion is not None and len(motion.times) == len(md.times):
        rec.joints, rec.joints_pos, rec.joints_valid = tuple(motion.joints), motion.positions, motion.valid
    return rec
