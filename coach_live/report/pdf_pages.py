"""The report as a PDF, with matplotlib's ``PdfPages`` (no browser): the same content as the HTML
page — the session header, each performer's repetition table, then one page per repetition with
its numbers and largest differences as text and the HTML page's two pictures (key frame; error
and timing strip), placed as images rather than drawn again (drawing costs most of the time).

Text from the session is drawn with ``parse_math=False``, so a ``$`` in a name stays a ``$``.
"""

from __future__ import annotations

import io
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure
from PIL import Image

from ..engine.directive import pretty_name
from .build import PerformerReport, Report
from .html_page import session_rows
from .measures import RepMeasures, number_text, rep_label, score_text

PAGE_IN = (11.69, 8.27)     # A4 landscape
#: Longest line of text on a page (characters; longer ones wrap).
LINE_CHARS = 150
#: Repetitions per page of a performer's table.
TABLE_ROWS = 30


def _lines(fig: Figure, lines: list[str], top: float = 0.94, step: float = 0.032, size: float = 10.0) -> float:
    """Write ``lines`` down the page from ``top`` (figure fraction); returns where they end."""
    y = top
    for line in lines:
        for part in textwrap.wrap(line, LINE_CHARS) or [""]:
            fig.text(0.04, y, part, fontsize=size, va="top", parse_math=False)
            y -= step
    return y


def _table(ax, header: list[str], rows: list[list[str]]) -> None:
    ax.axis("off")
    if not rows:
        return
    table = ax.table(cellText=rows, colLabels=header, loc="upper left", cellLoc="left")
    table.auto_set_font_size(False)
    table.set_fontsize(8)
    for cell in table.get_celld().values():
        cell.get_text().set_parse_math(False)


def _session_page(report: Report) -> Figure:
    fig = Figure(figsize=PAGE_IN)
    lines = [f"coach_live report: {report.session.path.name}", ""]
    lines += [f"{label}: {text}" for _, label, text in session_rows(report)]
    lines += [""] + [f"note: {n}" for n in report.notes]
    _lines(fig, lines)
    return fig


def _performer_pages(pr: PerformerReport) -> list[Figure]:
    """The performer's facts and repetition table, :data:`TABLE_ROWS` repetitions a page."""
    p = pr.data
    rows = [[str(m.segment)] * pr.segmented + [str(m.rep_id), score_text(m.score), number_text(m.learner_s, ".2f", " s"), number_text(m.expert_s, ".2f", " s"),
             number_text(m.tempo_ratio, ".2f"), number_text(m.worst_time_s, ".2f", " s"), number_text(m.worst_rms_m * 100, ".1f", " cm")]
            for m in pr.reps]
    pages = []
    for first in range(0, max(len(rows), 1), TABLE_ROWS):
        fig = Figure(figsize=PAGE_IN)
        end = _lines(fig, [f"Performer {p.pid}", f"expert: {', '.join(p.experts) or 'not named in the session'}; "
                           f"{len(pr.reps)} repetitions"] + [f"note: {n}" for n in pr.notes])
        ax = fig.add_axes((0.04, 0.04, 0.92, max(end - 0.06, 0.1)))
        _table(ax, ["segment"] * pr.segmented + ["rep", "score", "learner", "expert", "learner / expert", "worst at", "worst RMS"],
               rows[first:first + TABLE_ROWS])
        pages.append(fig)
    return pages


def rep_page(pr: PerformerReport, k: int, m: RepMeasures) -> Figure:
    """The page of repetition ``m`` (``pr.reps[k]``): its numbers, differences and pictures."""
    fig = Figure(figsize=PAGE_IN)
    lines = [f"{pr.data.pid} {rep_label(m, pr.segmented)}: score {score_text(m.score)}",
             f"learner {number_text(m.learner_s, '.2f', ' s')}, expert {number_text(m.expert_s, '.2f', ' s')} "
             f"(learner / expert {number_text(m.tempo_ratio, '.2f')}); worst moment {number_text(m.worst_time_s, '.2f', ' s')}"]
    lines += [f"{pretty_name(d.part)}: arrow {d.length_m * 100:.1f} cm at {d.time_s:.2f} s; "
              + (f"engine: {d.directive}" if d.directive else f"not named (at its peak: {d.said_at_peak or 'nothing'})")
              for d in m.differences]
    top = _lines(fig, lines, size=9) - 0.01
    for png, left, width in ((pr.key_frames.get(k), 0.02, 0.46), (pr.plots.get(k), 0.50, 0.49)):
        if png is not None:                       # the HTML page's pictures, placed on the page
            ax = fig.add_axes((left, 0.04, width, top - 0.04))
            ax.set_anchor("N")
            ax.imshow(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")), interpolation="none")
            ax.axis("off")
    return fig


def write_pdf(report: Report, path: Path) -> Path:
    """Write the report's pages to ``path``."""
    with PdfPages(path) as pdf:
        pdf.savefig(_session_page(report))
        for pr in report.performers:
            for page in _performer_pages(pr):
                pdf.savefig(page)
            for k, m in enumerate(pr.reps):
                pdf.savefig(rep_page(pr, k, m))
    return path
