"""``coach-live report``: the HTML/PDF report of a recorded session, checked against the session.

Real data: the demo's set-up, recorded through the real live chain.  The bundled CMU 02_05 trial
(1854 frames at 120 Hz, nine right-hand strikes at three heights) is the learner; its first
strike (0.742-2.208 s, as the demo's ``first_strike`` finds it) is the expert.  The engine
counts the three strikes at the expert's height as repetitions; the first of them is the
expert's own take, so it scores near 100.  The session is made once per module by an engine
and a recorder on real ipc sockets (each in a thread of this process) and a driver socket
sending the trial's frames.

Expected values are computed here from the session's own messages (decoded with the wire codec),
independently of the report's code: the events' scores, the arrows' lengths, the distances.
"""

from __future__ import annotations

import base64
import datetime
import os
import io
import re
import threading
import time
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from coach_live import wire
from coach_live.engine.directive import pretty_name
from coach_live.engine.expert import Expert
from coach_live.errors import CoachLiveError
from coach_live.io.session import SessionReader, SessionWriter, write_motion_session
from coach_live.report import write_report
from coach_live.runtime.bus import Publisher
from coach_live.runtime.engine_proc import EngineProcess
from coach_live.runtime.recorder import Recorder
from coach_live.viewer.scene import SLOW_RGB
from _bundled import cmu_02_05

#: The demo's expert: the trial's first strike (seconds), as ``coach_live.cli.demo.first_strike`` finds it.
STRIKE_S = (0.7416666666666667, 2.2083333333333335)
#: Each repetition's aligned expert frames, first and last, read off the session by hand (the
#: expert has 177 frames at 120 Hz).  Repetition 1's first feedback frame, at its start_s, is still
#: aligned by repetition 0 (expert frame 175, near the expert's end); its own alignment starts
#: at expert frame 3 and ends at 168: (168 - 3) / 120 = 1.375 s.
EXPERT_FRAMES = ((7, 169), (3, 168), (11, 174))
KEY_FRAME = (800, 450)     # the report's key frame size (pixels)
PLOT = (800, 416)          # its plots: 10 x 5.2 inches at 80 dpi


def _kinds(path: Path) -> list[tuple[str, str]]:
    try:
        return [wire.peek(d)[:2] for _, d in SessionReader.open(path).records()]
    except (FileNotFoundError, CoachLiveError):
        return []


def _wait(pred, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """The demo's trial against its first strike, recorded from a live engine's output."""
    tmp = tmp_path_factory.mktemp("report")
    motion = cmu_02_05()
    expert = Expert.build(motion, "cmu_02_05_first_strike", start=STRIKE_S[0], stop=STRIKE_S[1]).save(tmp / "x.npz")
    eps = {k: f"ipc://{tmp}/{k}" for k in ("frames", "feedback", "control")}
    out = tmp / "demo.session"
    engine = EngineProcess(str(expert), frames=eps["frames"], feedback=eps["feedback"], control=eps["control"],
                           stale_after_s=None, status_period_s=0.2)
    recorder = Recorder(out, eps["feedback"])
    halts = [threading.Event(), threading.Event()]
    threads = [threading.Thread(target=engine.run, args=(halts[0],)),
               threading.Thread(target=recorder.run, args=(halts[1],))]
    for t in threads:
        t.start()
    driver = Publisher(eps["frames"], hwm=100_000)
    try:
        assert driver.wait_subscribed("frame/", 30)
        _wait(lambda: ("status/engine", "status") in _kinds(out))   # the recorder hears the engine
        driver.send_hello("p1", motion.joints, rate_hz=motion.rate_hz)
        for frame in motion.frames("p1"):
            frame.capture_ns = time.monotonic_ns()
            driver.send_frame(frame)
        driver.send_end("p1")
        _wait(lambda: ("feedback/p1", "end") in _kinds(out))        # the engine flushed the stream
    finally:
        for halt, t in zip(halts, threads):
            halt.set()
            t.join(20)
        driver.close()
    assert not any(t.is_alive() for t in threads)
    return out


def _messages(path: Path) -> list[wire.Message]:
    return [wire.decode(d) for _, d in SessionReader.open(path).records()]


@pytest.fixture(scope="module")
def messages(session) -> list[wire.Message]:
    """The recorded session, decoded."""
    return _messages(session)


@pytest.fixture(scope="module")
def report(session, tmp_path_factory) -> tuple[Path, Path]:
    """The session's report, HTML and PDF (made once: key frames and plots take a few seconds)."""
    out = tmp_path_factory.mktemp("out")
    return write_report(session, out / "report.html", pdf=out / "report.pdf"), out / "report.pdf"


def _end_events(path_or_messages) -> list:
    msgs = _messages(path_or_messages) if isinstance(path_or_messages, Path) else path_or_messages
    return [m.body for m in msgs if m.kind == "event" and m.body.kind == "end"]


class _Page(HTMLParser):
    """Elements with their attributes and text, flat (enough for tables with classes)."""

    def __init__(self) -> None:
        super().__init__()
        self.elements: list[dict] = []
        self._open: list[dict] = []

    def handle_starttag(self, tag, attrs):
        el = {"tag": tag, **{k: v or "" for k, v in attrs}, "text": "", "parents": [e for e in self._open]}
        self.elements.append(el)
        if tag not in ("img", "meta", "br"):
            self._open.append(el)

    def handle_endtag(self, tag):
        while self._open:
            if self._open.pop()["tag"] == tag:
                break

    def handle_data(self, data):
        for el in self._open:
            el["text"] += data

    def find(self, cls: str, within: dict | None = None) -> list[dict]:
        return [e for e in self.elements if cls in e.get("class", "").split()
                and (within is None or any(p is within for p in e["parents"]))]

    def by_id(self, key: str) -> dict:
        (el,) = [e for e in self.elements if e.get("id") == key]
        return el


def _page(html_path: Path) -> _Page:
    page = _Page()
    page.feed(html_path.read_text(encoding="utf-8"))
    return page


def _png(el: dict) -> np.ndarray:
    src = el["src"]
    assert src.startswith("data:image/png;base64,")
    img = Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1])))
    assert img.format == "PNG" and (img.width, img.height) == (int(el["width"]), int(el["height"]))
    return np.asarray(img.convert("RGB"))


def _rep_feedback(msgs: list[wire.Message], ev, own: bool = True) -> list:
    """The compared feedback of one repetition: time within its boundaries, no cue (one stream
    segment); ``own``: without its first frame where that is still the previous alignment's
    (:data:`EXPERT_FRAMES`: repetition 1's)."""
    rows = [m.body for m in msgs if m.kind == "feedback" and ev.start_s - 1e-6 <= m.body.time_s <= ev.end_s + 1e-6
            and not m.body.cue]
    return rows[1:] if own and ev.rep_id == 1 else rows


def test_report_of_a_recorded_real_session(report, messages):
    html, pdf = report
    page = _page(html)
    msgs = messages
    events = _end_events(msgs)
    assert [ev.rep_id for ev in events] == [0, 1, 2]       # three strikes at the expert's height
    assert events[0].score > 95                              # the first is the expert's own take
    (perf,) = page.find("performer")
    assert perf["data-performer"] == "p1" and page.find("rep-count")[0]["data-value"] == "3"
    rows = page.find("rep", perf)
    assert [int(r["data-rep"]) for r in rows] == [0, 1, 2]
    for row, ev in zip(rows, events):
        (score,) = page.find("score", row)
        assert float(score["data-score"]) == ev.score                         # exactly the engine's
        assert score["text"] == str(int(np.floor(ev.score + 0.5)))            # shown whole
        (learner,) = page.find("learner-s", row)
        assert float(learner["data-value"]) == pytest.approx(ev.end_s - ev.start_s, abs=1e-12)
        compared = _rep_feedback(msgs, ev)
        (expert_s,) = page.find("expert-s", row)
        first, last = EXPERT_FRAMES[ev.rep_id]
        assert (compared[0].expert_frame, compared[-1].expert_frame) == (first, last)
        assert float(expert_s["data-value"]) == pytest.approx((last - first) / 120.0, abs=1e-9)
        if ev.rep_id == 1:      # the frame at start_s, still the previous alignment, is not this one's
            old = _rep_feedback(msgs, ev, own=False)[0]
            assert old.expert_frame == 175 and old.time_s == pytest.approx(ev.start_s)
        rms = [np.sqrt(np.mean(fb.distance[np.isfinite(fb.distance)] ** 2)) for fb in compared]
        (worst,) = page.find("worst-s", row)
        assert float(worst["data-value"]) == compared[int(np.argmax(rms))].time_s
    header = {k: page.by_id(f"session-{k}")["text"] for k in ("frames", "rates", "decode-errors", "truncated")}
    assert header["frames"] == "p1: 1854 learner, 1854 feedback"
    assert "learner 120.0 Hz, expert 120.0 Hz" in header["rates"]
    assert header["decode-errors"] == "0" and header["truncated"] == "no"
    assert pdf.read_bytes().startswith(b"%PDF")
    # one page for the session, one for the performer's table, one per repetition
    assert len(re.findall(rb"/Type /Page\b", pdf.read_bytes())) == 5


def test_the_three_largest_differences_are_the_longest_arrows_with_the_engines_words(report, messages):
    page = _page(report[0])
    msgs = messages
    for section, ev in zip(page.find("repetition"), _end_events(msgs)):
        peak: dict[str, tuple[float, float]] = {}
        compared = _rep_feedback(msgs, ev)
        for fb in compared:
            for a in fb.arrows:
                n = float(np.linalg.norm(a.vector))
                if n > peak.get(a.name, (-1.0, 0.0))[0]:
                    peak[a.name] = (n, fb.time_s)
        top = sorted(peak.items(), key=lambda kv: -kv[1][0])[:3]
        rows = page.find("difference", section)
        assert [r["data-part"] for r in rows] == [name for name, _ in top]
        for row, (name, (length, at)) in zip(rows, top):
            assert float(page.find("size", row)[0]["data-value"]) == pytest.approx(length, rel=1e-12)
            assert float(page.find("at", row)[0]["data-value"]) == at
            said = [fb for fb in compared if fb.directive.startswith(pretty_name(name) + ":")]
            text = page.find("directive", row)[0]["text"]
            if said:
                nearest = min(said, key=lambda fb: abs(fb.time_s - at))
                assert text.startswith(nearest.directive)
            else:
                assert text.startswith("not named in this repetition")
    # the later strikes depart from the expert's: the engine names parts of the right arm
    assert any(page.find("directive", r)[0]["text"].startswith("right ") for r in page.find("difference"))


def test_pictures_are_inline_pngs_with_content_and_nothing_is_fetched(report):
    html = report[0]
    text = html.read_text(encoding="utf-8")
    page = _page(html)
    keys, plots = page.find("key-frame"), page.find("plots")
    assert len(keys) == len(plots) == 3
    green = []
    for el in keys:
        px = _png(el)
        assert px.shape == (KEY_FRAME[1], KEY_FRAME[0], 3)
        packed = (px[..., 0].astype(np.int64) << 16) | (px[..., 1].astype(np.int64) << 8) | px[..., 2]
        assert len(np.unique(packed)) > 200                               # a rendered scene, not a fill
        green.append(int(((px[..., 1] > 180) & (px[..., 0] < 120) & (px[..., 2] < 140)).sum()))
    # the learner's green arrows: none at the expert's own take (every difference under the 3 cm
    # sensitivity; what green there is belongs to the HUD), large where the later strikes are
    # worst (6 and 15 cm RMS)
    print("green pixels", green)
    assert green[1] > 2 * green[0] and green[2] > 2 * green[0]
    slow = np.round(SLOW_RGB * 255).astype(int)                           # the viewer's own blue
    found_slow = False
    for el in plots:
        px = _png(el).astype(int)
        assert px.shape == (PLOT[1], PLOT[0], 3) and px.std() > 20
        found_slow |= bool((np.abs(px - slow).sum(axis=2) <= 12).sum() > 100)
    assert found_slow                           # full-strength "too slow" in a timing strip
    assert not re.search(r"""(?:src|href)\s*=\s*["'](?!data:)""", text)
    assert not re.search(r"https?://|url\(|@import|<script|<link", text, re.I)


def _copy(session: Path, out: Path, keep=lambda msg: True, edit=lambda data, msg: data) -> Path:
    """A session holding the records of ``session`` that ``keep`` accepts, each maybe edited."""
    with SessionWriter(out, SessionReader.open(session).meta) as w:
        for t, data in SessionReader.open(session).records():
            msg = wire.decode(data)
            if keep(msg):
                w.write(t, edit(data, msg))
    return out


def test_strings_from_the_session_are_escaped(session, tmp_path):
    hostile = '<img src="http://x/y.png">&"'

    def rename(data, msg):
        if msg.kind == "status" and msg.name == "engine":
            body = dict(msg.body, performers={"p1": {"expert": hostile}})
            return wire.encode_status("engine", body)
        return data

    copy = _copy(session, tmp_path / "h.session", edit=rename)
    text = write_report(copy, tmp_path / "h.html", key_frames=False).read_text(encoding="utf-8")
    assert hostile not in text and "&lt;img src=&quot;http://x/y.png&quot;&gt;&amp;&quot;" in text


def test_a_truncated_or_corrupt_session_reports_what_was_readable(session, tmp_path):
    data = session.read_bytes()
    cut = tmp_path / "cut.session"
    cut.write_bytes(data[: len(data) // 3])
    readable = _end_events(cut)                        # the reader stops at the broken chunk
    assert 0 < len(readable) < 3
    page = _page(write_report(cut, tmp_path / "cut.html", key_frames=False))
    assert page.by_id("session-truncated")["text"].startswith("yes")
    assert any("truncated" in n["text"] for n in page.find("note"))
    assert [float(s["data-score"]) for s in page.find("score")] == [ev.score for ev in readable]
    flipped = bytearray(data)
    flipped[len(data) // 4] ^= 0xFF                    # a bit flip: that chunk's CRC fails
    bad = tmp_path / "flip.session"
    bad.write_bytes(bytes(flipped))
    page = _page(write_report(bad, tmp_path / "flip.html", key_frames=False))
    assert page.by_id("session-truncated")["text"].startswith("yes")
    assert [float(s["data-score"]) for s in page.find("score")] == [ev.score for ev in _end_events(bad)]


def test_sessions_without_feedback_or_repetitions_say_so(session, tmp_path):
    frames_only = tmp_path / "frames.session"
    write_motion_session(cmu_02_05(), frames_only)
    page = _page(write_report(frames_only, tmp_path / "f.html"))
    assert any("no engine feedback" in n["text"] for n in page.find("note"))
    assert page.find("rep-count")[0]["data-value"] == "0" and not page.find("key-frame")
    assert page.by_id("session-frames")["text"] == "p1: 1854 learner, 0 feedback"
    first_end = _end_events(session)[0]
    before = _copy(session, tmp_path / "early.session",
                   keep=lambda m: m.kind not in ("event", "feedback") or m.body.time_s < first_end.time_s - 0.1)
    page = _page(write_report(before, tmp_path / "e.html", key_frames=False))
    assert page.find("rep-count")[0]["data-value"] == "0"
    assert any("no repetition ended" in n["text"] for n in page.find("note"))


def test_bad_input_is_one_line_errors(session, tmp_path, capsys):
    from coach_live.cli import main

    with pytest.raises(CoachLiveError, match="does not exist"):
        write_report(tmp_path / "nope.session", tmp_path / "x.html")
    junk = tmp_path / "junk.session"
    junk.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(CoachLiveError, match="not a coach_live session"):
        write_report(junk, tmp_path / "x.html")
    with pytest.raises(CoachLiveError, match="is a folder; give a file name"):
        write_report(session, tmp_path)
    with pytest.raises(CoachLiveError, match="performer 'p9' is not in session .*; it has p1"):
        write_report(session, tmp_path / "x.html", performers=["p9"])
    assert main(["report", str(session), "-o", str(tmp_path / "x.html"), "--performer", "p9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("coach-live report: error: performer 'p9'")
    assert not (tmp_path / "x.html").exists()
    assert main(["report", str(session), "-o", str(tmp_path / "cli.html"), "--no-key-frames"]) == 0
    assert "repetitions: 3" in capsys.readouterr().out and (tmp_path / "cli.html").stat().st_size > 10_000


def test_a_joint_the_coach_switched_off_is_not_a_largest_difference():
    """The engine's comparator over the demo's trial with r_hand switched off (set_joint): its
    arrow, hidden though long (the longest of the last strike: 40 cm), is not listed; the three
    listed are the longest arrows the coach could see, computed here from the raw feedback."""
    from coach_live.engine.comparator import Comparator
    from coach_live.report.measures import measure_all
    from coach_live.report.session_data import PerformerData

    motion = cmu_02_05()
    comp = Comparator(Expert.build(motion, "strike", start=STRIKE_S[0], stop=STRIKE_S[1]))
    comp.set_joint_enabled("r_hand", False)
    out = [fb for f in motion.frames("p1") for fb in comp.update(f)] + comp.finish()
    p = PerformerData("p1")
    for i, fb in enumerate(out):
        p.feedback(i, fb)
        for ev in fb.events:
            p.event(i, ev)
    last = measure_all(p)[-1]
    rows = [out[i] for i in last.compared]
    hand = max(float(np.linalg.norm(fb.arrows.vectors[list(fb.arrows.names).index("r_hand")])) for fb in rows)
    assert hand > 0.35                                  # it would top the list, were it counted
    assert not any(fb.arrows.visible[list(fb.arrows.names).index("r_hand")] for fb in out)
    peak: dict[str, float] = {}
    for fb in rows:
        for name, vec, shown in zip(fb.arrows.names, fb.arrows.vectors, fb.arrows.visible):
            n = float(np.linalg.norm(vec))
            if shown or n < fb.sensitivity:             # shown, or hidden only by the sensitivity
                peak[name] = max(peak.get(name, -1.0), n)
    top = sorted(peak, key=lambda k: -peak[k])[:3]
    assert "r_hand" not in top and [d.part for d in last.differences] == top
    assert [d.length_m for d in last.differences] == pytest.approx([peak[k] for k in top], rel=1e-12)


def test_the_timing_strip_leaves_a_learner_waiting_after_the_expert_uncoloured(messages):
    """The viewer's rule, per row: once the expert has finished (progress >= 0.98) a joint that
    stands still (under 0.15 m/s, from the previous feedback of the segment) is not "too slow";
    a moving one is, and so is a still one while the expert still moves."""
    from coach_live.model import TIMING_SLOW
    from coach_live.report.figures import rep_series
    from coach_live.report.session_data import PerformerData
    from coach_live.viewer.scene import BODY_RGB

    base = next(m.body for m in messages if m.kind == "feedback")
    j = len(base.joints)
    slow, tempo = np.full(j, TIMING_SLOW, dtype=np.int8), np.full(j, 0.5)   # half speed: full blue
    pose = np.asarray(base.learner, dtype=np.float64)
    rows = [(0, 1.0, 0.5, pose),                         # the expert still moves
            (12, 1.1, 0.99, pose),                       # expert done, learner still (0 m/s)
            (24, 1.2, 0.99, pose + [0.1, 0.0, 0.0])]     # expert done, learner moving (1 m/s)
    p = PerformerData("p1")
    for k, (frame, t, progress, learner) in enumerate(rows):
        p.feedback(k, replace(base, frame=frame, time_s=t, progress=progress, learner=learner, timing=slow,
                              tempo=tempo, events=[]))
    _, _, _, strip = rep_series(p.rows, np.arange(3))
    assert np.allclose(strip[:, 0], SLOW_RGB) and np.allclose(strip[:, 2], SLOW_RGB)
    assert np.allclose(strip[:, 1], BODY_RGB)


def test_stream_segments_are_named_and_the_date_is_the_last_files(session, report, tmp_path):
    """The session recorded twice over, in two files (a restarted recorder's NAME.2.session):
    two stream segments, each numbering its repetitions from 0, named in the table and headings
    and numbered as ``expert add --from-session --segment`` numbers them; the date is the second
    file's."""
    from coach_live.engine.capture import session_takes
    from coach_live.io.session import segment_path

    two = tmp_path / "two.session"
    _copy(session, two)
    _copy(session, segment_path(two, 2))
    stamp = datetime.datetime(2026, 3, 4, 5, 6, 7).timestamp()
    os.utime(segment_path(two, 2), (stamp, stamp))
    page = _page(write_report(two, tmp_path / "two.html", key_frames=False))
    rows = page.find("rep")
    assert [(int(r["data-segment"]), int(r["data-rep"])) for r in rows] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert [page.find("segment", r)[0]["text"] for r in rows] == ["0", "0", "0", "1", "1", "1"]
    heads = [e["text"] for e in page.elements if e["tag"] == "h3"]
    assert [h.split(" · ")[0] for h in heads] == [f"Segment {s}, repetition {r}" for s in (0, 1) for r in (0, 1, 2)]
    takes = session_takes(two, "p1").takes
    assert [t.completed() for t in takes] == [[0, 1, 2], [0, 1, 2]]
    assert page.by_id("session-recorded")["text"] == datetime.datetime.fromtimestamp(stamp).astimezone().isoformat(
        sep=" ", timespec="seconds")
    one = _page(report[0])                                                         # one segment: not named
    assert not one.find("segment") and all(e["text"].startswith("Repetition") for e in one.elements if e["tag"] == "h3")
