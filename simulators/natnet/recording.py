"""What the NatNet simulator replays: labelled marker trajectories (and joint centres when known).

A marker file (C3D, TRC: anything ``coach_live.io.load_markers`` reads) is streamed with its real
labels; a joint-centre file (anything ``load_motion`` reads, a recorded session included once the
runtime registers its reader) is streamed as labelled markers of a ``coach_live`` marker set
named after the joints, which the driver maps straight back; a raw NatNet capture (``.pcapng``)
is streamed with the labels of its MODELDEF (:mod:`.capture`).
"""

from __future__ import annotations

from pathlib import Path

from coach_live.errors import CoachLiveError, FormatError

from .capture import load_capture
from .track import Recording

__all__ = ["Recording", "load_recording"]


def load_recording(path: str | Path, *, markerset: str | None = None, joints: bool = False) -> Recording:
    """Read ``path`` for replay: as markers when it is a marker file (unless ``joints``), else as
    joint centres.  Joint centres are also computed for marker files when a marker set matches,
    so that ``--skeleton`` works for both."""
    from coach_live import io

    p = Path(path)
    if not p.exists():
        raise FormatError(f"cannot replay '{p}': no such file; give a C3D, TRC, pcapng or joint-centre recording")
    if p.suffix.lower() == ".pcapng":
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
