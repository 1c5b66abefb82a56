"""``coach-live report SESSION -o report.html``: a recorded session as one HTML file for the coach.

Per performer and repetition: score, duration against the expert's, the largest differences with
the engine's directive, timing strip, per-joint error and the worst moment as the viewer draws
it (``docs/report.md``); ``--pdf`` writes the same pages as a PDF.
"""

from __future__ import annotations

import argparse
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", metavar="SESSION", help="a session file, as 'coach-live record' writes it")
    parser.add_argument("-o", "--output", required=True, metavar="HTML", help="the report to write (.html)")
    parser.add_argument("--pdf", metavar="PDF", help="also write the report as a PDF")
    parser.add_argument("--performer", action="append", metavar="ID",
                        help="only this performer (repeat for several; default: everyone in the session)")
    parser.add_argument("--no-key-frames", action="store_true",
                        help="leave out the viewer's pictures of the worst moments (no OpenGL needed)")


def run(args: argparse.Namespace) -> int:
    from ..report import build_report
    from ..report.build import check_outputs, write_pages

    check_outputs(args.output, args.pdf)
    t0 = time.monotonic()
    report = build_report(args.session, args.performer, key_frames=not args.no_key_frames)
    html = write_pages(report, args.output, pdf=args.pdf)
    reps = sum(len(p.reps) for p in report.performers)
    also = f" and {args.pdf}" if args.pdf else ""
    print(f"coach-live report: wrote {html}{also} (performers: {len(report.performers)}, repetitions: {reps}; "
          f"{time.monotonic() - t0:.1f} s)")
    for note in report.notes:
        print(f"coach-live report: note: {note}")
    return 0
