"""``write_report``: a recorded session in, one self-contained HTML file (and optionally a PDF) out.

Composes the steps: read the session once (:mod:`.session_data`), measure each repetition
(:mod:`.measures`), draw its plots and its key frame (:mod:`.figures`; the key frames are the
only feedback decoded twice), then write the pages (:mod:`.html_page`, :mod:`.pdf_pages`).
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from ..errors import CoachLiveError
from ..io.rate import rate_from_times
from .figures import KeyFrames, figure_png, pixels_png, rep_figure
from .measures import RepMeasures, measure_all
from .session_data import PerformerData, SessionData, feedback_at, read_session

NO_FEEDBACK = ("this session holds no engine feedback: record with the engine running and the recorder "
               "connected to the engine's output (coach-live record connects there by default)")


@dataclass
class PerformerReport:
    """One performer's part of the report: facts, repetitions and their pictures (PNG bytes)."""

    data: PerformerData
    reps: list[RepMeasures]
    plots: dict[int, bytes] = field(default_factory=dict)        # by position in ``reps``
    key_frames: dict[int, bytes] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def segmented(self) -> bool:
        """Whether the performer's session has more than one stream segment (the report then
        names each repetition's, as ``expert add --from-session --segment`` takes it)."""
        return self.data.segments.count > 1

    @property
    def learner_rate_hz(self) -> float:
        """The learner frames' rate: read off their times, else the driver's hello."""
        rate = rate_from_times(self.data.frame_times)
        return rate if rate > 0 else (self.data.hello_rate_hz or float("nan"))

    @property
    def expert_rate_hz(self) -> float:
        rates = [m.expert_rate_hz for m in self.reps if m.expert_rate_hz > 0]
        return rates[0] if rates else float("nan")


@dataclass
class Report:
    """The whole report: the session's facts and each performer's part."""

    session: SessionData
    performers: list[PerformerReport]
    recorded: str          # when the session's last file was last written (local time)
    notes: list[str] = field(default_factory=list)


def write_report(session_path: str | Path, out_html: str | Path, *, pdf: str | Path | None = None,
                 performers: Sequence[str] | None = None, key_frames: bool = True) -> Path:
    """Write the report of ``session_path`` to ``out_html`` (and to ``pdf`` when given); returns
    the HTML path.  ``performers`` limits it to those ids (an unknown one is an error naming the
    session's); ``key_frames=False`` leaves out the viewer's pictures.  A missing or unreadable
    session raises :class:`~coach_live.errors.CoachLiveError`; a truncated one is reported as
    far as it could be read, and says so."""
    check_outputs(out_html, pdf)                  # before the work, not after it
    return write_pages(build_report(session_path, performers, key_frames=key_frames), out_html, pdf=pdf)


def write_pages(report: Report, out_html: str | Path, *, pdf: str | Path | None = None) -> Path:
    """Write ``report`` as HTML (and PDF); returns the HTML path."""
    from .html_page import html_document

    out = check_output(out_html)
    try:
        out.write_text(html_document(report), encoding="utf-8")
        if pdf is not None:
            from .pdf_pages import write_pdf

            write_pdf(report, check_output(pdf))
    except OSError as exc:
        raise CoachLiveError(f"cannot write the report: {exc.strerror} ({exc.filename})") from None
    return out


def build_report(session_path: str | Path, performers: Sequence[str] | None = None, *,
                 key_frames: bool = True) -> Report:
    """Everything the pages show, with the pictures drawn."""
    session = read_session(session_path)
    chosen = _choose(session, performers)
    last_file = session.files[-1] if session.files else Path(session_path)
    stamp = datetime.datetime.fromtimestamp(last_file.stat().st_mtime).astimezone()
    report = Report(session, [PerformerReport(p, measure_all(p)) for p in chosen],
                    stamp.isoformat(sep=" ", timespec="seconds"))
    if session.truncated:
        report.notes.append(f"the session file is truncated or damaged: {session.ignored_bytes} bytes could not be "
                            "read" + (f" ({session.corrupt})" if session.corrupt else "") + "; this report shows "
                            "every record before the damage")
    if not any(len(p.data.rows) for p in report.performers):
        report.notes.append(NO_FEEDBACK)
    for pr in report.performers:
        if len(pr.data.rows) and not pr.reps:
            pr.notes.append("no repetition ended in this session: the engine reports a repetition when the "
                            "learner's movement matched the whole expert template")
        for k, m in enumerate(pr.reps):
            fig = rep_figure(pr.data.rows, m, pr.segmented)
            if fig is not None:
                pr.plots[k] = figure_png(fig)
    if key_frames:
        _draw_key_frames(report)
    return report


def _choose(session: SessionData, wanted: Sequence[str] | None) -> list[PerformerData]:
    known = session.performers
    if not wanted:
        return list(known.values())
    unknown = [w for w in wanted if w not in known]
    if unknown:
        have = ", ".join(known) or "no performers at all"
        raise CoachLiveError(f"performer {', '.join(repr(u) for u in unknown)} is not in session "
                             f"'{session.path}'; it has {have}")
    return [known[w] for w in dict.fromkeys(wanted)]


def _draw_key_frames(report: Report) -> None:
    """The worst moment of every repetition, drawn by the headless viewer (only those records are
    decoded again); a machine without an offscreen GL context gets the report without them."""
    wanted = {pr.data.rows.record[m.worst_row] for pr in report.performers for m in pr.reps if m.worst_row >= 0}
    feedback = feedback_at(report.session.path, wanted)
    drawer = KeyFrames()
    try:
        for pr in report.performers:
            duration = max(pr.data.rows.time_s, default=0.0)
            for k, m in enumerate(pr.reps):
                fb = feedback.get(pr.data.rows.record[m.worst_row]) if m.worst_row >= 0 else None
                if fb is not None:
                    pr.key_frames[k] = pixels_png(drawer.draw(fb, duration))
    except CoachLiveError as exc:
        report.notes.append(f"key frames not drawn: {exc}")
    finally:
        drawer.close()


def check_outputs(*paths: str | Path | None) -> None:
    """:func:`check_output` each path given (None: that output is not wanted)."""
    for path in paths:
        if path is not None:
            check_output(path)


def check_output(path: str | Path) -> Path:
    """``path`` as a file the report can be written to (its folder made); CoachLiveError if not."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CoachLiveError(f"cannot create the folder for '{p}': {exc.strerror}") from None
    if p.is_dir():
        raise CoachLiveError(f"'{p}' is a folder; give a file name, e.g. {p / 'report.html'}")
    return p
