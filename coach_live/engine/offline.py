"""Offline compare: a whole recording streamed through the same Comparator as a live run.

``compare_motion`` feeds ``motion.frames()`` to a :class:`Comparator` as fast as it can, then
``finish()``; ``write_diff`` writes the difference dataset (CSV long format with exactly the
columns ``frame,time,expert_frame,joint,dx,dy,dz,distance,tempo,timing``, or npz, or json).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import CoachLiveError
from ..model import TIMING_NAMES, Feedback, Motion
from .comparator import Comparator
from .config import EngineConfig
from .expert import Expert
from .stream_time import StreamTime

CSV_COLUMNS = ("frame", "time", "expert_frame", "joint", "dx", "dy", "dz", "distance", "tempo", "timing")
FORMATS = ("csv", "npz", "json")


def run_compare(expert: Expert, motion: Motion, config: EngineConfig | None = None,
                progress: Callable[[int, int], None] | None = None,
                segments: list[tuple[int, float]] | None = None) -> tuple[list[Feedback], Comparator]:
    """Stream ``motion`` through a new Comparator; returns the feedback and the comparator (for stats).

    A forward jump in the recording's time longer than :data:`~.stream_time.MAX_TIME_GAP_S` ends
    the stream segment there, as in the live engine: the comparator is finished and a fresh one
    takes the frames after the gap, so nothing is made up for it (frame numbers start again at
    0).  The comparator returned is the last segment's; for each segment, the index of its first
    output in the returned list and the learner time of its first frame are appended to
    ``segments`` when given (a summary of the last segment is ``summary(out[i:], comp)``).
    """
    comp = Comparator(expert, config)
    clock = StreamTime()
    out: list[Feedback] = []
    n = motion.n_frames
    step = max(1, n // 100)
    for i, frame in enumerate(motion.frames()):
        if clock.observe(frame.time_s) is not None or i == 0:
            if i:
                out.extend(comp.finish())
                comp = Comparator(expert, config)
            if segments is not None:
                segments.append((len(out), frame.time_s))
        out.extend(comp.update(frame))
        if progress is not None and (i % step == 0 or i == n - 1):
            progress(i + 1, n)
    out.extend(comp.finish())
    return out, comp


def compare_motion(expert: Expert, motion: Motion, config: EngineConfig | None = None) -> list[Feedback]:
    """Every output frame's :class:`Feedback` for ``motion`` against ``expert``."""
    return run_compare(expert, motion, config)[0]


def diff_arrays(feedbacks: list[Feedback]) -> dict[str, np.ndarray]:
    """The difference dataset as arrays: per output frame, and per frame × joint."""
    if not feedbacks:
        raise CoachLiveError("the comparison produced no output frames; the learner recording is too "
                             "short (it must be longer than the calibration window)")
    return {
        "frame": np.array([f.frame for f in feedbacks], dtype=np.int64),
        "time": np.array([f.time_s for f in feedbacks]),
        "expert_frame": np.array([f.expert_frame for f in feedbacks], dtype=np.int64),
        "joints": np.array(feedbacks[0].joints),
        "diff": np.array([f.diff for f in feedbacks]),
        "distance": np.array([f.distance for f in feedbacks]),
        "tempo": np.array([f.tempo for f in feedbacks]),
        "timing": np.array([f.timing for f in feedbacks], dtype=np.int8),
        "learner": np.array([f.learner for f in feedbacks]),
        "expert": np.array([f.expert for f in feedbacks]),
        "rep_id": np.array([f.rep_id for f in feedbacks], dtype=np.int64),
    }


def _num(x: float) -> str:
    return "nan" if not np.isfinite(x) else repr(float(x))


def _json_list(x: np.ndarray) -> list:
    """Nested lists with None where ``x`` is not finite (JSON has no NaN)."""
    return np.where(np.isfinite(x), x, None).tolist()


def write_diff(feedbacks: list[Feedback], path: str | Path, format: str = "csv") -> Path:
    """Write the difference dataset; ``format`` is csv, npz or json."""
    if format not in FORMATS:
        raise CoachLiveError(f"unknown output format '{format}'; use one of {', '.join(FORMATS)}")
    a = diff_arrays(feedbacks)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    joints = [str(j) for j in a["joints"]]
    if format == "npz":
        np.savez(p, **a)
        return p if p.suffix == ".npz" else p.with_name(p.name + ".npz")
    if format == "json":
        doc = {"columns": list(CSV_COLUMNS), "joints": joints, "frames": [
            {"frame": int(a["frame"][k]), "time": float(a["time"][k]), "expert_frame": int(a["expert_frame"][k]),
             "diff": _json_list(a["diff"][k]), "distance": _json_list(a["distance"][k]),
             "tempo": _json_list(a["tempo"][k]),
             "timing": [TIMING_NAMES[int(c)] for c in a["timing"][k]]} for k in range(len(a["frame"]))]}
        p.write_text(json.dumps(doc))
        return p
    lines = [",".join(CSV_COLUMNS)]
    for k in range(len(a["frame"])):
        head = f"{a['frame'][k]},{_num(a['time'][k])},{a['expert_frame'][k]}"
        d, dist, tempo, timing = a["diff"][k], a["distance"][k], a["tempo"][k], a["timing"][k]
        for j, name in enumerate(joints):
            lines.append(f"{head},{name},{_num(d[j, 0])},{_num(d[j, 1])},{_num(d[j, 2])},{_num(dist[j])},"
                         f"{_num(tempo[j])},{TIMING_NAMES[int(timing[j])]}")
    p.write_text("\n".join(lines) + "\n")
    return p
