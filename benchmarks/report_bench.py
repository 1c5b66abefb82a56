"""How long ``coach-live report`` takes, on the demo's data; and the README's picture of a report.

The session is the demo's set-up made offline: the bundled CMU 02_05 trial (1854 frames, 120 Hz,
15.45 s) compared with its first strike (the demo's expert, 0.742-2.208 s as
``coach_live.cli.demo.first_strike`` finds it) by the engine's offline path (the same
Comparator as the live engine), written as a session the way the recorder stores a live one:
the learner's frames, each feedback frame, the repetition events after the feedback that
carries them, an engine status.  ``--minutes M`` loops the trial (as the demo's simulator
does) to make a session of M minutes (10: about 39 loops, 72,000 frames).

Reported: seconds to write the HTML report (key frames included) and the HTML + PDF, the
repetitions and the HTML's size.  ``--png PATH`` also saves the PDF's page of the
lowest-scoring repetition as a PNG (numbers, largest differences, key frame, error and timing
plots): ``docs/report.png``.

Usage: ``python benchmarks/report_bench.py [--minutes M] [--json PATH] [--png PATH] [--quick]``
(``--quick``: the trial once, HTML only).  Numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import io
import json
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from coach_live import wire  # noqa: E402
from coach_live.engine.expert import Expert  # noqa: E402
from coach_live.engine.offline import run_compare  # noqa: E402
from coach_live.io import load_motion  # noqa: E402
from coach_live.io.session import SessionWriter  # noqa: E402
from coach_live.model import Motion  # noqa: E402
from coach_live.paths import bundled_data_dir  # noqa: E402

EXPERT = "cmu_02_05_first_strike"
STRIKE_S = (0.7416666666666667, 2.2083333333333335)


def looped(motion: Motion, minutes: float) -> Motion:
    """``motion`` repeated back to back (times going on) for at least ``minutes``; once for 0."""
    step = 1.0 / motion.rate_hz
    span = motion.times[-1] - motion.times[0] + step
    loops = max(1, int(np.ceil(minutes * 60.0 / span)))
    times = np.concatenate([motion.times - motion.times[0] + k * span for k in range(loops)])
    return replace(motion, times=times, positions=np.tile(motion.positions, (loops, 1, 1)),
                   valid=np.tile(motion.valid, (loops, 1)), meta=dict(motion.meta))


def write_session(path: Path, minutes: float) -> dict:
    """The demo's comparison as a session file at ``path``; returns its facts."""
    trial = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
    expert = Expert.build(trial, EXPERT, start=STRIKE_S[0], stop=STRIKE_S[1])
    learner = looped(trial, minutes)
    feedback, _ = run_compare(expert, learner)
    frames = list(learner.frames("p1"))
    ns = lambda t: round(t * 1e9)  # noqa: E731  (receive time = learner time)
    with SessionWriter(path, {"origin": "report_bench"}) as w:
        w.write(0, wire.encode_hello("p1", learner.joints, rate_hz=learner.rate_hz, source="file"))
        w.write(0, wire.encode_status("engine", {"dropped": 0, "lost": 0, "late": 0, "stale": 0,
                                                 "performers": {"p1": {"expert": EXPERT}}}))
        fb_at = 0
        for k, frame in enumerate(frames):
            w.write(ns(frame.time_s), wire.encode_frame(frame))
            while fb_at < len(feedback) and feedback[fb_at].seq <= k:
                fb = feedback[fb_at]
                w.write(ns(frame.time_s), wire.encode_feedback(fb))
                for ev in fb.events:
                    w.write(ns(frame.time_s), wire.encode_event(ev))
                fb_at += 1
            if k % 12 == 11:
                w.flush()                              # a chunk per 100 ms, as the recorder does
        for fb in feedback[fb_at:]:
            w.write(ns(frames[-1].time_s), wire.encode_feedback(fb))
        w.write(ns(frames[-1].time_s), wire.encode_end("p1", "feedback"))
    return {"frames": len(frames), "seconds": float(learner.duration), "feedback": len(feedback),
            "repetitions": sum(ev.kind == "end" for fb in feedback for ev in fb.events)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=0.0, help="session length (default: the trial once)")
    ap.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    ap.add_argument("--png", metavar="PATH", help="save the lowest-scoring repetition's page as PNG")
    ap.add_argument("--quick", action="store_true", help="the trial once, HTML only")
    args = ap.parse_args()
    from coach_live.report import build_report
    from coach_live.report.build import write_pages
    from coach_live.report.pdf_pages import rep_page

    minutes = 0.0 if args.quick else args.minutes
    with tempfile.TemporaryDirectory() as tmp:
        session = Path(tmp) / "demo.session"
        t0 = time.perf_counter()
        facts = write_session(session, minutes)
        made = time.perf_counter() - t0
        t0 = time.perf_counter()
        report = build_report(session)
        html = write_pages(report, Path(tmp) / "report.html")
        html_s = time.perf_counter() - t0
        result = {"machine": platform.platform(), "session": facts, "session_write_s": round(made, 2),
                  "html_s": round(html_s, 2), "html_bytes": html.stat().st_size}
        if not args.quick:
            t0 = time.perf_counter()
            write_pages(build_report(session), Path(tmp) / "report2.html", pdf=Path(tmp) / "report.pdf")
            result["html_and_pdf_s"] = round(time.perf_counter() - t0, 2)
            result["pdf_bytes"] = (Path(tmp) / "report.pdf").stat().st_size
        if args.png:
            pr = report.performers[0]
            k = min(range(len(pr.reps)), key=lambda i: pr.reps[i].score)
            Path(args.png).parent.mkdir(parents=True, exist_ok=True)
            # the page places its pictures pixel for pixel (right for the PDF, blocky on a raster):
            # drawn at twice the size and halved with a Lanczos filter, it reads as on screen
            buf = io.BytesIO()
            rep_page(pr, k, pr.reps[k]).savefig(buf, format="png", dpi=220, bbox_inches="tight")
            big = Image.open(buf).convert("RGB")
            big.resize((big.width // 2, big.height // 2), Image.Resampling.LANCZOS).save(args.png, optimize=True)
            result["png"] = {"path": args.png, "rep_id": pr.reps[k].rep_id}
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
