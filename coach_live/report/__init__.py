"""The session report: a recorded session in, one self-contained HTML file (and a PDF) out.

Per performer and repetition: the engine's score, the learner's duration against the expert's,
the three largest differences with what the engine said about them, a per-joint timing strip
coloured as the viewer colours the body, per-joint error over time, and the worst moment drawn
by the headless viewer.  How each number is computed: ``docs/report.md``.

It sits at the viewer's layer (it draws with :mod:`coach_live.viewer.headless`) and reads
sessions through :mod:`coach_live.io.session`; only the CLI (``coach-live report``, the demo)
imports it.  Modules: ``session_data`` (one pass over the file), ``measures`` (a repetition's
numbers), ``figures`` (plots, key frames), ``html_page``, ``pdf_pages``, ``build`` (composes them).
"""

from .build import build_report, write_report

__all__ = ["build_report", "write_report"]
