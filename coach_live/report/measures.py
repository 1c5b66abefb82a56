"""The numbers of one repetition, all taken from what the engine said in the session.

- **Score**: the engine's repetition ``end`` event's score, unchanged (shown as a whole number).
- **Learner duration**: the event's ``end_s − start_s`` (the engine's repetition boundaries).
- **Expert duration**: the span of expert frames the repetition's feedback was aligned to,
  ``(last − first expert_frame) / expert rate`` over its compared frames; the expert rate is the
  rate of the feedback's output frames (``frame`` counts output frames at the expert's rate,
  ``time_s`` their times), so no stored expert is needed and the numbers are the session's own.
- **Frames of a repetition**: the feedback of the event's stream segment whose time lies in
  ``[start_s, end_s]``, from the first frame of the repetition's own alignment on; the
  *compared* frames are those without a between-repetitions ``cue`` (with a cue every arrow is
  hidden and the expert is a start or end pose).  The repetition's own alignment: the
  comparator starts each repetition's alignment again near the expert's beginning, so where
  ``expert_frame`` steps back by more than half the expert (the largest ``expert_frame`` of the
  segment) a new alignment begins; the frame at ``start_s`` (and a cue or two after it) can
  still be the previous repetition's, aligned near the expert's end.  The compared frames
  split at such steps, and the longest stretch is the repetition's.
- **Worst moment**: the compared frame whose root-mean-square per-joint distance
  (``Feedback.distance``, the quantity the repetition score is made of) is largest.
- **Largest differences**: per engine arrow (its group at the level in force), the largest
  arrow length over the compared frames where the coach could see the arrow (shown, or hidden
  only for being under the sensitivity: a joint switched off does not count); the three longest, each with what the engine said about
  that part: the ``directive`` naming it nearest in time to its peak.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..engine.directive import pretty_name
from .session_data import FeedbackRows, PerformerData

#: How many differences each repetition lists.
TOP_DIFFERENCES = 3


@dataclass
class Difference:
    """One of a repetition's largest differences."""

    part: str            # the engine's arrow name (e.g. ``r_hand``, ``r_forearm``)
    length_m: float      # its largest arrow length in the repetition
    time_s: float        # when it was largest
    directive: str       # the engine's directive naming this part nearest that time ('' if never)
    directive_s: float   # when that directive was said (NaN if never)
    said_at_peak: str    # the directive in force at the peak (whatever part it names)


@dataclass
class RepMeasures:
    """Everything the report shows of one repetition."""

    pid: str
    rep_id: int
    segment: int               # its stream segment (StreamSegments)
    score: float
    start_s: float
    end_s: float
    expert_s: float            # NaN when no compared frame
    expert_rate_hz: float      # NaN when it cannot be read off the feedback
    rows: np.ndarray           # indices into the performer's rows: the repetition's frames
    compared: np.ndarray       # the subset of ``rows`` without a cue
    worst_row: int             # row index of the worst moment (-1 if none)
    worst_time_s: float        # its learner time (NaN if none)
    worst_rms_m: float
    differences: list[Difference]

    @property
    def learner_s(self) -> float:
        return self.end_s - self.start_s

    @property
    def tempo_ratio(self) -> float:
        """Learner duration over the expert's (> 1: slower than the expert)."""
        return self.learner_s / self.expert_s if self.expert_s > 0 else float("nan")


def rep_label(m: RepMeasures, segmented: bool) -> str:
    """"repetition N", with "segment K, " before it when the performer's session has several
    stream segments (their repetition ids each start from 0)."""
    return f"segment {m.segment}, repetition {m.rep_id}" if segmented else f"repetition {m.rep_id}"


def score_text(score: float | None) -> str:
    """A repetition score as the report shows it: a whole number ('-' when there is none)."""
    return format(score, ".0f") if score is not None and np.isfinite(score) else "-"


def number_text(x: float | None, spec: str, unit: str = "") -> str:
    """``x`` formatted with ``spec`` and ``unit`` ('-' when it is missing or not finite)."""
    return f"{format(x, spec)}{unit}" if isinstance(x, (int, float)) and np.isfinite(x) else "-"


def output_rate(frames: np.ndarray, times: np.ndarray) -> float:
    """The rate (Hz) of one run's output frames: frames counted over the time elapsed."""
    if len(frames) < 2 or not times[-1] > times[0]:
        return float("nan")
    return float((frames[-1] - frames[0]) / (times[-1] - times[0]))


def rms_distance(distance: np.ndarray) -> float:
    """Root-mean-square of the finite per-joint distances of one frame (NaN if none is)."""
    d = distance[np.isfinite(distance)]
    return float(np.sqrt(np.mean(d * d))) if d.size else float("nan")


def own_alignment(idx: np.ndarray, cue: np.ndarray, expert_frames: np.ndarray, extent: int) -> np.ndarray:
    """The rows of ``idx`` (a repetition's, in time order) from the first compared row of its own
    alignment on (and up to the last, when a later alignment follows): the compared rows split
    where ``expert_frames`` steps back by more than ``extent / 2``, the longest stretch kept."""
    compared = idx[~cue[idx]]
    if len(compared) < 2:
        return idx
    ef = expert_frames[compared]
    cuts = np.flatnonzero(np.diff(ef) < -extent / 2) + 1
    if not len(cuts):
        return idx
    pieces = np.split(np.arange(len(compared)), cuts)
    k = max(range(len(pieces)), key=lambda n: len(pieces[n]))
    first, last = compared[pieces[k][0]], compared[pieces[k][-1]]
    return idx[(idx >= first) & ((idx <= last) | (k == len(pieces) - 1))]


def measure_all(p: PerformerData) -> list[RepMeasures]:
    """The :class:`RepMeasures` of each of ``p``'s repetitions, in the order they ended."""
    rows = p.rows
    seg, times = np.asarray(rows.segment, dtype=np.int64), np.asarray(rows.time_s)
    frames, cue = np.asarray(rows.frame, dtype=np.int64), np.asarray(rows.cue, dtype=bool)
    expert_frames = np.asarray(rows.expert_frame, dtype=np.int64)
    rates: dict[int, float] = {}
    out = []
    for rep in p.reps:
        ev = rep.event
        start, end = float(ev.start_s), float(ev.end_s if ev.end_s is not None else ev.time_s)
        in_seg = np.flatnonzero(seg == rep.segment)
        if rep.segment not in rates:
            rates[rep.segment] = output_rate(frames[in_seg], times[in_seg])
        rate = rates[rep.segment]
        half = 0.5 / rate if rate > 0 else 1e-9          # NaN > 0 is False
        idx = in_seg[(times[in_seg] >= start - half) & (times[in_seg] <= end + half)]
        if len(in_seg):
            idx = own_alignment(idx, cue, expert_frames, int(expert_frames[in_seg].max()))
        compared = idx[~cue[idx]]
        expert_s = float("nan")
        if len(compared) and rate > 0:
            expert_s = float(expert_frames[compared[-1]] - expert_frames[compared[0]]) / rate
        worst, worst_t, worst_rms = -1, float("nan"), float("nan")
        rms = np.array([rms_distance(rows.distance[i]) for i in compared])
        if np.isfinite(rms).any():
            k = int(np.nanargmax(rms))
            worst, worst_t, worst_rms = int(compared[k]), float(times[compared[k]]), float(rms[k])
        score = float(ev.score) if ev.score is not None else float("nan")
        out.append(RepMeasures(p.pid, ev.rep_id, rep.segment, score, start, end, expert_s, rate, idx, compared,
                               worst, worst_t, worst_rms, largest_differences(rows, compared)))
    return out


def largest_differences(rows: FeedbackRows, compared: np.ndarray, n: int = TOP_DIFFERENCES) -> list[Difference]:
    """The ``n`` engine arrows with the largest peak length over the rows ``compared``."""
    peak: dict[str, tuple[float, int]] = {}
    for i in compared:
        for name, length in zip(rows.arrow_names[i], rows.arrow_lengths[i]):
            if np.isfinite(length) and length > peak.get(name, (-1.0, -1))[0]:
                peak[name] = (float(length), int(i))
    ranked = sorted(peak.items(), key=lambda kv: -kv[1][0])[:n]
    out = []
    for name, (length, i) in ranked:
        text, at = _said_about(rows, compared, name, rows.time_s[i])
        out.append(Difference(name, length, rows.time_s[i], text, at, rows.directive[i]))
    return out


def _said_about(rows: FeedbackRows, compared: np.ndarray, part: str, t: float) -> tuple[str, float]:
    """The directive naming ``part`` nearest in time to ``t`` among ``compared`` rows."""
    prefix = pretty_name(part) + ":"
    best, best_dt = ("", float("nan")), np.inf
    for i in compared:
        if rows.directive[i].startswith(prefix) and abs(rows.time_s[i] - t) < best_dt:
            best, best_dt = (rows.directive[i], rows.time_s[i]), abs(rows.time_s[i] - t)
    return best
