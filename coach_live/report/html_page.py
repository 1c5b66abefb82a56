"""The report as one self-contained HTML page: CSS inline, pictures as base64 PNG ``data:`` URLs,
no script and no external reference, so it reads the same when mailed.  Every string taken from
the session (performer ids, expert names, directives, notes) is escaped.

Machine-readable too: each number sits in its own cell with a class (``score``, ``learner-s``,
``expert-s``, ...) and its exact value in ``data-value`` (the score's in ``data-score``), each
repetition's row and section its ``data-rep`` and stream ``data-segment``, so a test or a script
can read the report without guessing where a number is.
"""

from __future__ import annotations

import base64
import math
import struct
from html import escape

from ..engine.directive import pretty_name
from .build import PerformerReport, Report
from .measures import Difference, RepMeasures, number_text, rep_label, score_text

CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 1.5em auto;
       max-width: 1000px; color: #1d1f24; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: .2em; } h2 { border-bottom: 2px solid #ccd; margin-top: 2em; }
h3 { margin-bottom: .3em; }
table { border-collapse: collapse; margin: .6em 0; font-size: .92em; }
th, td { border: 1px solid #d6d8de; padding: .25em .6em; text-align: left; vertical-align: top; }
th { background: #f1f2f5; font-weight: 600; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
td.score { font-weight: 700; }
.note { background: #fff6d8; border-left: 4px solid #e0b000; padding: .4em .8em; }
img { max-width: 100%; height: auto; display: block; margin: .4em 0; }
figure { margin: .6em 0; } figcaption { font-size: .85em; color: #555; }
.muted { color: #777; }
"""


def _value(x: float) -> str:
    return repr(float(x)) if isinstance(x, (int, float)) and math.isfinite(x) else ""


def _cell(cls: str, text: str, value: float | None = None, num: bool = True) -> str:
    data = f' data-value="{_value(value)}"' if value is not None else ""
    kind = f"{cls} num" if num else cls
    return f'<td class="{kind}"{data}>{escape(text)}</td>'


def _img(cls: str, png: bytes, alt: str) -> str:
    width, height = struct.unpack(">II", png[16:24])        # the PNG's IHDR
    src = base64.b64encode(png).decode("ascii")
    return (f'<img class="{cls}" width="{width}" height="{height}" alt="{escape(alt)}" '
            f'src="data:image/png;base64,{src}">')


def _facts(rows: list[tuple[str, str, str]], cls: str) -> str:
    """A two-column table of (id, label, text) rows."""
    body = "".join(f'<tr><th>{escape(label)}</th><td id="{escape(key)}">{escape(text)}</td></tr>'
                   for key, label, text in rows)
    return f'<table class="{cls}">{body}</table>'


def session_rows(report: Report) -> list[tuple[str, str, str]]:
    """The session header: (id, label, text)."""
    s = report.session
    st = s.engine_status
    dropped = (f"dropped {st.get('dropped', 0)}, lost {st.get('lost', 0)}, late {st.get('late', 0)}, "
               f"stale {st.get('stale', 0)} (the engine's last status)") if st else "no engine status recorded"
    experts = sorted({e for p in report.performers for e in p.data.experts})
    rates = [f"{p.data.pid}: learner {number_text(p.learner_rate_hz, '.1f', ' Hz')}, "
             f"expert {number_text(p.expert_rate_hz, '.1f', ' Hz')}" for p in report.performers]
    frames = [f"{p.data.pid}: {p.data.frames} learner, {len(p.data.rows)} feedback" for p in report.performers]
    return [
        ("session-file", "session", s.path.name),
        ("session-recorded", "recorded (last file last written)", report.recorded),
        ("session-duration", "recorded for", f"{s.duration_s:.1f} s of receive time ({s.records} messages)"),
        ("session-performers", "performers", ", ".join(p.data.pid for p in report.performers) or "none"),
        ("session-experts", "experts", ", ".join(experts) or "not named in the session"),
        ("session-rates", "rates", "; ".join(rates) or "-"),
        ("session-frames", "frames", "; ".join(frames) or "-"),
        ("session-dropped", "dropped", dropped),
        ("session-decode-errors", "decode errors", str(s.decode_errors)),
        ("session-truncated", "truncated", f"yes, {s.ignored_bytes} bytes unread" if s.truncated else "no"),
    ]


def _rep_row(m: RepMeasures, segmented: bool) -> str:
    segment = f'<td class="segment num">{m.segment}</td>' if segmented else ""
    return (f'<tr class="rep" data-rep="{m.rep_id}" data-segment="{m.segment}">{segment}'
            f'<td class="rep-id num">{m.rep_id}</td>'
            f'<td class="score num" data-score="{_value(m.score)}">{escape(score_text(m.score))}</td>'
            + _cell("learner-s", number_text(m.learner_s, ".2f", " s"), m.learner_s)
            + _cell("expert-s", number_text(m.expert_s, ".2f", " s"), m.expert_s)
            + _cell("tempo-ratio", number_text(m.tempo_ratio, ".2f", "×"), m.tempo_ratio)
            + _cell("worst-s", number_text(m.worst_time_s, ".2f", " s"), m.worst_time_s)
            + _cell("worst-rms", number_text(m.worst_rms_m * 100, ".1f", " cm"), m.worst_rms_m) + "</tr>")


def _difference_row(d: Difference) -> str:
    said = (escape(d.directive) + f' <span class="muted">({d.directive_s:.2f} s)</span>' if d.directive
            else '<span class="muted">not named in this repetition; at its peak the engine said: '
                 + escape(d.said_at_peak or "nothing") + "</span>")
    return (f'<tr class="difference" data-part="{escape(d.part)}">'
            f'<td class="part">{escape(pretty_name(d.part))}</td>'
            + _cell("size", number_text(d.length_m * 100, ".1f", " cm"), d.length_m)
            + _cell("at", number_text(d.time_s, ".2f", " s"), d.time_s)
            + f'<td class="directive">{said}</td></tr>')


def _durations(m: RepMeasures) -> str:
    if not math.isfinite(m.tempo_ratio):
        return f"Learner {m.learner_s:.2f} s; the expert's time is unknown (no compared frame)."
    word = "slower than" if m.tempo_ratio > 1 else "faster than" if m.tempo_ratio < 1 else "as long as"
    return (f"Learner {m.learner_s:.2f} s ({m.start_s:.2f}–{m.end_s:.2f} s), expert {m.expert_s:.2f} s "
            f"(the expert frames this repetition was aligned to, at {m.expert_rate_hz:.1f} Hz): "
            f"{m.tempo_ratio:.2f}× the expert's time, {word} the expert.")


def _repetition(pr: PerformerReport, k: int, m: RepMeasures) -> str:
    label = rep_label(m, pr.segmented)
    parts = [f'<section class="repetition" data-rep="{m.rep_id}" data-segment="{m.segment}">',
             f"<h3>{escape(label[0].upper() + label[1:])} · score {escape(score_text(m.score))}</h3>",
             f'<p class="durations">{escape(_durations(m))}</p>']
    if m.differences:
        parts.append('<table class="differences"><tr><th>largest differences</th><th class="num">arrow</th>'
                     '<th class="num">at</th><th>what the engine said about it</th></tr>'
                     + "".join(_difference_row(d) for d in m.differences) + "</table>")
    else:
        parts.append('<p class="muted">no arrows in this repetition\'s compared frames</p>')
    if k in pr.plots:
        parts.append("<figure>" + _img("plots", pr.plots[k], f"{label}: error and timing")
                     + "<figcaption>per-joint distance to the expert (top) and per-joint timing as the viewer "
                       "colours it (bottom); dashed: the worst moment</figcaption></figure>")
    if k in pr.key_frames:
        parts.append("<figure>" + _img("key-frame", pr.key_frames[k], f"{label}: worst moment")
                     + f"<figcaption>worst moment, {m.worst_time_s:.2f} s (largest RMS joint distance, "
                       f"{m.worst_rms_m * 100:.1f} cm) as the viewer draws it: the expert, the learner with the "
                       "expert's ghost and green arrows toward it; its HUD shows the running score of that "
                       "moment</figcaption></figure>")
    parts.append("</section>")
    return "".join(parts)


def _performer(pr: PerformerReport) -> str:
    p = pr.data
    head = [f'<section class="performer" data-performer="{escape(p.pid)}">',
            f"<h2>Performer {escape(p.pid)}</h2>"]
    head += [f'<p class="note">{escape(n)}</p>' for n in pr.notes]
    head.append(f'<p>Expert: {escape(", ".join(p.experts) or "not named in the session")}; '
                f'<span class="rep-count" data-value="{len(pr.reps)}">{len(pr.reps)}</span> repetitions.</p>')
    if pr.reps:
        segment = '<th class="num">segment</th>' if pr.segmented else ""
        head.append(f'<table class="reps"><tr>{segment}<th class="num">rep</th><th class="num">score</th>'
                    '<th class="num">learner</th><th class="num">expert</th><th class="num">learner / expert</th>'
                    '<th class="num">worst at</th><th class="num">worst RMS</th></tr>'
                    + "".join(_rep_row(m, pr.segmented) for m in pr.reps) + "</table>")
    head += [_repetition(pr, k, m) for k, m in enumerate(pr.reps)]
    head.append("</section>")
    return "".join(head)


def html_document(report: Report) -> str:
    """The whole page."""
    title = f"coach_live report: {report.session.path.name}"
    notes = "".join(f'<p class="note">{escape(n)}</p>' for n in report.notes)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{escape(title)}</title><style>{CSS}</style></head><body>"
            f"<h1>{escape(title)}</h1>{notes}{_facts(session_rows(report), 'session')}"
            + "".join(_performer(pr) for pr in report.performers)
            + '<p class="muted">How each number is computed: docs/report.md in coach_live.</p></body></html>\n')
