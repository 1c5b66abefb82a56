"""A real suit recording as joint centres: the file readers of :mod:`coach_live.io.imu_files`,
then the calibration stage every live inertial driver runs (:func:`~coach_live.inertial.calibration.
solve_recording`: still pose found in the data, heading from knee bends, hindsight).

This is what ``load_motion`` gives for a folder of MT Manager exports or Xsens DOT CSVs, or an
OpenSim orientation ``.sto``, so ``inspect``, ``convert``, ``compare`` and ``expert add`` take
suit recordings like any other.  Which sensor sits on which segment comes from the recording
(an OpenSense mapping XML beside it, or the DOT files' names) or from ``mapping``; segment
lengths, height, calibration pose and heading rule come from a suit config (``suit``) or the
template defaults (a 1.75 m adult, N-pose held 2 s, heading from movement).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from coach_live.errors import FormatError
from coach_live.model import Motion

from .suit import SensorSpec, Suit, load_suit

#: Lost packets bridged by slerp up to this long (seconds); longer gaps leave the joints the
#: sensor moves invalid, as a marker gap does.
MAX_GAP_S = 0.1


def load_imu_motion(path: str | Path, *, suit: str | Path | Suit | None = None,
                    mapping: str | Path | None = None, max_gap_s: float = MAX_GAP_S) -> Motion:
    """Joint centres (metres, Y up) of a suit recording; ``meta`` holds ``format``, ``source``,
    ``sensors`` (segment → sensor id), ``gaps`` (per sensor: missing packets, gaps, samples
    bridged, samples left) and ``calibration`` (still window, heading source and angle, knee
    evidence).  FormatError for a file problem; NoStillPeriodError (one line, what to do) when
    the performer never stood still long enough."""
    from coach_live.io.imu_files import align_tracks, read_imu_recording

    from .calibration import solve_recording

    rec = read_imu_recording(path, mapping)
    aligned = align_tracks(rec, max_gap_s)
    if len(aligned.times) < 2:
        raise FormatError(f"cannot read '{path}': its sensors record together for {len(aligned.times)} "
                          "sample(s); use the files of one trial")
    body_suit = _suit_for(sorted(aligned.quats), suit)
    motion, report = solve_recording(aligned.times, aligned.quats, body_suit)
    motion.meta.update(format=rec.format, source=str(path), sensors=dict(aligned.sensors),
                       gaps={sid: dict(g) for sid, g in aligned.gaps.items()}, performer_id=body_suit.performer,
                       calibration=report)
    motion.rate_hz = float(aligned.rate_hz)
    return motion


def _suit_for(segments: list[str], suit: str | Path | Suit | None) -> Suit:
    """The suit the recording is solved with: ``suit``'s settings and lengths (a path is read),
    with one sensor per segment the recording carries (ids = segment names, as the aligned
    orientations are keyed)."""
    base = load_suit(suit) if isinstance(suit, (str, Path)) else (suit or Suit(name="recording"))
    return replace(base, given_lengths=dict(base.given_lengths),
                   sensors={seg: SensorSpec(seg, seg) for seg in segments})
