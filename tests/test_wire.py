"""The wire codec: every message type round-trips bit for bit; bad input is a DecodeError."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from coach_live import wire
from coach_live.errors import DecodeError
from coach_live.model import JOINTS, Arrow, ArrowSet, Feedback, Frame, RepetitionEvent

RNG = np.random.default_rng(7)


def _frame(joints=JOINTS, estimated=False) -> Frame:
    n = len(joints)
    valid = RNG.random(n) > 0.2
    pos = RNG.normal(size=(n, 3))
    pos[~valid] = np.nan
    return Frame("athlete-2", 123456789, 3.14159, 987654321012, tuple(joints), pos, valid, source="optical",
                 estimated=(RNG.random(n) > 0.5) if estimated else None)


def _feedback(joints=JOINTS) -> Feedback:
    n = len(joints)
    arr = lambda *s: RNG.normal(size=s)  # noqa: E731
    ev = RepetitionEvent("p1", 3, "end", 2.5, 1.25, end_s=2.5, distance=None, score=0.875)
    return Feedback("p1", 42, 40, 0.4, 555, 37, tuple(joints), arr(n, 3), arr(n, 3), arr(n, 3), arr(n, 3),
                    np.abs(arr(n)), arr(n), RNG.integers(-1, 2, n), RNG.random(n) > 0.3, rep_id=3,
                    progress=0.61, score=float("nan"), level="segment", sensitivity=0.03,
                    arrows=[Arrow("r_forearm", arr(3), arr(3), True), Arrow("l_shank", arr(3), arr(3), False)],
                    directive="move your right hand up ✓", events=[ev], cue="1.2 m back to the start")


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return np.asarray(a).tobytes() == np.asarray(b, dtype=np.asarray(a).dtype).tobytes()


@pytest.mark.parametrize("joints", [JOINTS, ("chest", "r_knee", "l_toe"), ("l_toe", "chest"), ()])
@pytest.mark.parametrize("estimated", [False, True])
def test_frame_round_trip(joints, estimated):
    f = _frame(joints, estimated)
    m = wire.decode(wire.encode_frame(f, send_ns=77))
    assert (m.kind, m.topic, m.name, m.seq, m.capture_ns, m.send_ns, m.source) == \
        ("frame", "frame/athlete-2", "athlete-2", f.seq, f.capture_ns, 77, "optical")
    g = m.body
    assert g.joints == f.joints and g.time_s == f.time_s and g.performer_id == f.performer_id
    assert _same(f.positions, g.positions) and np.array_equal(f.valid, g.valid)
    assert (g.estimated is None) == (f.estimated is None)
    if estimated:
        assert np.array_equal(f.estimated, g.estimated)
    assert m.version == (wire.VERSION_MAJOR, wire.VERSION_MINOR)


def test_feedback_round_trip_bit_for_bit():
    fb = _feedback()
    m = wire.decode(wire.encode_feedback(fb))
    g = m.body
    assert m.kind == "feedback" and m.topic == "feedback/p1" and m.seq == 42 and m.capture_ns == 555
    for name in ("learner", "expert", "expert_velocity", "diff", "distance", "tempo"):
        assert _same(getattr(fb, name), getattr(g, name)), name
    assert np.array_equal(fb.timing, g.timing) and np.array_equal(fb.enabled, g.enabled)
    for name in ("frame", "time_s", "expert_frame", "joints", "rep_id", "progress", "level", "sensitivity",
                 "directive", "events", "cue"):
        assert getattr(fb, name) == getattr(g, name), name
    assert np.isnan(g.score)
    assert [a.name for a in g.arrows] == ["r_forearm", "l_shank"] and [a.visible for a in g.arrows] == [True, False]
    assert all(_same(a.origin, b.origin) and _same(a.vector, b.vector) for a, b in zip(fb.arrows, g.arrows))


def test_feedback_arrays_of_any_layout_are_their_values_in_row_order():
    """The encoder's compiled writers read arrays of any strides: a Fortran-ordered learner, a
    strided diff view, an arrow set whose origins are a column slice, and int64 timing give the
    bytes of their C-ordered copies (row by row, docs/protocol.md), not of their memory order."""
    n = len(JOINTS)
    fb = _feedback()
    wide = RNG.normal(size=(n, 6))
    arrows = ArrowSet(["a", "b", "c"], RNG.normal(size=(3, 6))[:, ::2], RNG.normal(size=(3, 3)).T,
                      np.array([True, False, True]))
    odd = Feedback(**{**fb.__dict__, "learner": np.asfortranarray(fb.learner), "diff": wide[:, ::2],
                      "timing": fb.timing.astype(np.int64), "arrows": arrows})
    plain = Feedback(**{**odd.__dict__, "learner": fb.learner.copy(), "diff": np.ascontiguousarray(wide[:, ::2]),
                        "timing": fb.timing.astype(np.int8),
                        "arrows": ArrowSet(["a", "b", "c"], np.ascontiguousarray(arrows.origins),
                                           np.ascontiguousarray(arrows.vectors), arrows.visible)})
    data = wire.encode_feedback(odd, send_ns=1)
    assert data == wire.encode_feedback(plain, send_ns=1)
    assert data.find(np.ascontiguousarray(wide[:, ::2]).tobytes()) > 0
    assert data.find(struct.pack("<B", 1) + b"b" + struct.pack("<6dB", *arrows.origins[1], *arrows.vectors[1], 0)) > 0
    g = wire.decode(data).body
    assert _same(g.learner, fb.learner) and _same(g.diff, wide[:, ::2]) and np.array_equal(g.timing, fb.timing)


def test_event_status_hello_end_round_trip():
    ev = RepetitionEvent("p3", 1, "start", 0.5, 0.5)
    m = wire.decode(wire.encode_event(ev, seq=9))
    assert m.kind == "event" and m.topic == "event/p3" and m.seq == 9 and m.body == ev
    st = {"fps": 239.5, "latency_p99_ms": 0.8, "performers": {"p1": {"lost": 0}}, "n": np.int64(3)}
    m = wire.decode(wire.encode_status("engine", st, seq=4))
    assert m.kind == "status" and m.name == "engine" and m.body == {**st, "n": 3}
    m = wire.decode(wire.encode_hello("p1", JOINTS[:3], rate_hz=240.0, source="inertial"))
    assert m.kind == "hello" and m.body["joints"] == list(JOINTS[:3]) and m.body["units"] == "m"
    assert m.body["rate_hz"] == 240.0 and m.source == "inertial"
    m = wire.decode(wire.encode_end("p1"))
    assert m.kind == "end" and m.topic == "frame/p1" and m.end_of_stream and m.body is None
    assert wire.decode(wire.encode_end("p1", "feedback")).topic == "feedback/p1"


@pytest.mark.parametrize("joints", [JOINTS, ("chest", "r_knee", "l_toe")])
@pytest.mark.parametrize("estimated", [False, True])
def test_a_frame_reads_the_same_in_place_as_through_the_reader(joints, estimated):
    """A stream's first frame goes through the reader (its joint mask is new); the next ones,
    with that mask remembered, are read in place: the same Frame and message to the bit, and a
    damaged one still refused with the reader's words."""
    saved = dict(wire._MASK_JOINTS)
    wire._MASK_JOINTS.clear()
    try:
        data = wire.encode_frame(_frame(joints, estimated), send_ns=77)
        first = wire.decode(data)                      # the reader: the mask is new
        assert list(wire._MASK_JOINTS.values()) == [tuple(joints)]
        again = wire.decode(data)                      # in place
        for m in (first, again):
            assert (m.kind, m.topic, m.seq, m.capture_ns, m.send_ns, m.source, m.flags, m.version, m.size) == \
                   ("frame", "frame/athlete-2", 123456789, 987654321012, 77, "optical", first.flags,
                    (wire.VERSION_MAJOR, wire.VERSION_MINOR), len(data))
        a, b = first.body, again.body
        assert (b.performer_id, b.seq, b.time_s, b.capture_ns, b.joints, b.source) == \
               (a.performer_id, a.seq, a.time_s, a.capture_ns, a.joints, a.source)
        for x, y in ((a.positions, b.positions), (a.valid, b.valid)) + (((a.estimated, b.estimated),) if estimated else ()):
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes() and y.flags.writeable
        assert b.estimated is None if not estimated else b.estimated is not None
        _, off = wire.split(data)
        wrong = bytearray(data)
        struct.pack_into("<H", wrong, off + 10, len(joints) + 1)        # the header's joint count
        with pytest.raises(DecodeError, match=rf"lists {len(joints)} joints but its header says {len(joints) + 1}"):
            wire.decode(bytes(wrong))
        longer = bytearray(wrong + bytes(26 if estimated else 25))     # ... and a payload of that many
        struct.pack_into("<I", longer, off + wire.HEADER_SIZE - 4, len(longer) - off - wire.HEADER_SIZE)
        with pytest.raises(DecodeError, match=rf"lists {len(joints)} joints but its header says {len(joints) + 1}"):
            wire.decode(bytes(longer))
        with pytest.raises(DecodeError, match="payload bytes, header says"):
            wire.decode(data[:-1])                                       # cut short
    finally:
        wire._MASK_JOINTS.clear()
        wire._MASK_JOINTS.update(saved)


def test_topic_ends_with_nul_so_prefixes_do_not_collide():
    data = wire.encode_frame(_frame())
    assert data.startswith(b"frame/athlete-2\x00")
    assert not wire.encode_end("p10").startswith(b"frame/p1\x00")


def test_topics_are_remembered_within_a_bound_and_still_checked():
    """The encoders remember each stream's topic bytes: a bounded cache (a flood of names cannot
    grow it) that never lets a bad name through."""
    saved = dict(wire._TOPICS)
    wire._TOPICS.clear()
    try:
        assert wire.encode_end("q0").startswith(b"frame/q0\x00")
        assert wire._TOPICS == {("frame", "q0"): b"frame/q0\x00"}          # remembered, by family and name
        assert wire.encode_end("q0", "feedback").startswith(b"feedback/q0\x00")
        for i in range(wire._MAX_TOPICS + 100):
            assert wire.encode_end(f"q{i}").startswith(f"frame/q{i}\x00".encode())
        assert len(wire._TOPICS) == wire._MAX_TOPICS                        # full, and no further
        for bad in ("", "a\x00b", "x" * 200):
            with pytest.raises(ValueError, match="bad topic name"):
                wire.encode_end(bad)
    finally:
        wire._TOPICS.clear()
        wire._TOPICS.update(saved)


def test_the_arrows_kernel_refuses_a_layout_beyond_its_template():
    """The compiled writer checks each arrow's place (numba does not check bounds): a layout that
    would write past the template is a ValueError, never a write out of bounds."""
    from coach_live import wire_kernels

    template, starts = wire._arrow_layout(("a", "b"))
    rows, shown = np.zeros((2, 3)), np.ones(2, bool)
    assert len(wire_kernels.arrow_rows(template, starts, rows, rows, shown)) == len(template)
    for bad in (starts + 1, np.array([starts[0], len(template) - 48]), np.array([-1, starts[1]])):
        with pytest.raises(ValueError, match="beyond its template"):
            wire_kernels.arrow_rows(template, bad, rows, rows, shown)
    with pytest.raises(ValueError, match="another count"):
        wire_kernels.arrow_rows(template, starts[:1], rows, rows, shown)


def test_unknown_major_version_is_rejected_clearly():
    data = bytearray(wire.encode_frame(_frame()))
    _, off = wire.split(bytes(data))
    data[off + 4] = wire.VERSION_MAJOR + 1
    with pytest.raises(DecodeError, match=rf"protocol version 2\.{wire.VERSION_MINOR}.*speaks 1\.x"):
        wire.decode(bytes(data))
    data[off + 4] = wire.VERSION_MAJOR
    data[off + 5] = 99  # a newer minor version is still read
    assert wire.decode(bytes(data)).version == (1, 99)


def test_restamp_and_peek():
    f = _frame()
    data = wire.encode_frame(f)
    out = wire.restamp(data, capture_ns=11, send_ns=22)
    m = wire.decode(out)
    assert (m.capture_ns, m.send_ns) == (11, 22) and _same(m.body.positions, f.positions)
    assert wire.peek(out) == ("frame/athlete-2", "frame", f.seq, 0)
    assert wire.timestamps(out) == (11, 22)
    with pytest.raises(DecodeError):
        wire.timestamps(out[:20])


def _corruptions() -> list[bytes]:
    good = wire.encode_frame(_frame())
    _, off = wire.split(good)
    bad_magic = bytearray(good)
    bad_magic[off:off + 4] = b"XXXX"
    bad_type = bytearray(good)
    bad_type[off + 6] = 200
    wrong_count = bytearray(good)
    struct.pack_into("<H", wrong_count, off + 10, 20)
    bad_mask = bytearray(good)
    struct.pack_into("<I", bad_mask, off + wire.HEADER_SIZE, 0xFFFFFFFF)
    on_wrong_topic = b"feedback" + good[5:]
    return [b"", b"frame/p1", b"no-nul-anywhere" * 20, good[:off + 10], good[:-1], good + b"\x00",
            bytes(bad_magic), bytes(bad_type), bytes(wrong_count), bytes(bad_mask), on_wrong_topic,
            wire.encode_status("x", {})[:-1] + b"\xff", b"\xff\xfe\x00" + good[off:]]


@pytest.mark.parametrize("data", _corruptions(), ids=lambda d: f"{len(d)}B")
def test_malformed_input_is_a_decode_error(data):
    with pytest.raises(DecodeError):
        wire.decode(data)


def test_random_garbage_never_raises_anything_but_decode_error():
    """Corrupted feedback is refused with a one-line DecodeError or decodes to a feedback message
    of its topic; every message cut short (every strict prefix of a good one) is refused."""
    good = wire.encode_feedback(_feedback())
    rng = np.random.default_rng(140)          # its own: the outcome does not depend on test order
    decoded = refused = 0
    for k in range(300):
        data = bytearray(good)
        for _ in range(1 + k % 5):
            data[rng.integers(0, len(data))] = rng.integers(0, 256)
        cut = bytes(data[:rng.integers(1, len(data) + 1)])
        for d in (bytes(data), cut):
            try:
                m = wire.decode(d)
            except DecodeError as exc:
                assert str(exc) and "\n" not in str(exc)
                refused += 1
            else:
                assert m.kind in ("feedback", "end") and isinstance(m.body, (Feedback, type(None)))
                decoded += 1
    assert decoded > 0 and refused > 0                   # the corruptions reach both outcomes
    for n in range(len(good)):
        with pytest.raises(DecodeError):
            wire.decode(good[:n])


def test_feedback_arrows_block_has_the_documented_layout_every_time():
    """The arrows block is a template filled per message: check it against the layout in
    docs/protocol.md (u16 count, then u8 name length, name, 6 × f64, u8 visible) for two messages
    with the same arrow names and different values, so no value of one leaks into the other."""
    for _ in range(2):
        fb = _feedback()
        data = wire.encode_feedback(fb)
        ref = struct.pack("<H", len(fb.arrows)) + b"".join(
            struct.pack("<B", len(a.name)) + a.name.encode() + struct.pack("<6dB", *a.origin, *a.vector, a.visible)
            for a in fb.arrows)
        events = struct.pack("<H", 1)
        assert data.find(ref + events) > 0
        assert data.endswith(struct.pack("<H", len(fb.cue.encode())) + fb.cue.encode()
                             + struct.pack("<db", fb.body_tempo, fb.body_timing))
    with pytest.raises(ValueError, match="longer than 255"):
        wire.encode_feedback(Feedback(**{**fb.__dict__, "arrows": [Arrow("x" * 256, np.zeros(3), np.zeros(3), True)]}))
    with pytest.raises(ValueError, match="coordinates"):
        wire.encode_feedback(Feedback(**{**fb.__dict__, "arrows": [Arrow("x", np.zeros(2), np.zeros(3), True)]}))


def test_arrow_names_decode_as_sent_and_a_damaged_arrows_block_says_what_is_wrong():
    """The decoder reads arrow names off the bytes through a cache: names of the same length
    that differ by a letter stay apart, a name that is not UTF-8 or runs past the payload is a
    DecodeError naming that, with the byte counts worked out here from the layout."""
    fb = _feedback()
    for first, second in (("r_forearm", "l_forearm"), ("l_forearm", "r_forearm")):
        arrows = [Arrow(first, np.zeros(3), np.ones(3), True), Arrow(second, np.ones(3), np.zeros(3), False)]
        got = wire.decode(wire.encode_feedback(Feedback(**{**fb.__dict__, "arrows": arrows}))).body.arrows
        assert [a.name for a in got] == [first, second]
        assert [bool(a.visible) for a in got] == [True, False]
        assert _same(got.origins, [[0, 0, 0], [1, 1, 1]]) and _same(got.vectors, [[1, 1, 1], [0, 0, 0]])
    data = wire.encode_feedback(fb)
    topic_end = data.index(b"\0") + 1
    payload = topic_end + wire.HEADER_SIZE
    assert struct.unpack_from("<I", data, payload - 4)[0] == len(data) - payload   # the header's length
    block = struct.pack("<H", 2) + struct.pack("<B", 9) + b"r_forearm"
    at = data.index(block)                                   # the arrows block: count, first name
    bad = bytearray(data)
    bad[at + 3] = 0xFF                                       # the first name's first byte
    with pytest.raises(DecodeError, match="not UTF-8"):
        wire.decode(bytes(bad))
    second = at + 2 + 1 + 9 + 49                             # the second arrow's name length
    assert data[second:second + 8] == bytes([7]) + b"l_shank"
    bad = bytearray(data)
    bad[second] = 250                                        # a name running past the payload
    needs, has = second - payload + 1 + 250, len(data) - payload
    with pytest.raises(DecodeError, match=rf"truncated \(needs {needs} bytes, has {has}\)"):
        wire.decode(bytes(bad))
    short = data[:second + 1 + 7 + 10]                       # cut inside the second arrow's numbers
    with pytest.raises(DecodeError, match=rf"truncated \(needs {second - payload + 8 + 49} bytes"):
        wire.decode(short[:payload - 4] + struct.pack("<I", len(short) - payload) + short[payload:])


def test_an_arrow_set_is_its_arrows_on_the_wire_and_in_comparisons():
    """The engine's ArrowSet (arrays) encodes to the same bytes as the equal list of Arrow objects,
    decodes into an ArrowSet equal to that list, and builds Arrow objects only when one is read."""
    fb = _feedback()
    arrows = fb.arrows
    as_set = ArrowSet([a.name for a in arrows], np.array([a.origin for a in arrows]),
                      np.array([a.vector for a in arrows]), np.array([a.visible for a in arrows]))
    assert as_set._items is None                       # nothing built yet
    set_bytes = wire.encode_feedback(Feedback(**{**fb.__dict__, "arrows": as_set}), send_ns=1)
    assert as_set._items is None                       # the encoder read the arrays
    assert set_bytes == wire.encode_feedback(fb, send_ns=1)
    got = wire.decode(set_bytes).body.arrows
    assert isinstance(got, ArrowSet) and got == arrows and as_set == arrows and len(got) == len(arrows)
    assert [a.name for a in got] == [a.name for a in arrows] and got[1].visible is False
    moved = list(arrows)
    moved[0] = Arrow(arrows[0].name, arrows[0].origin + 1e-9, arrows[0].vector, arrows[0].visible)
    assert got != moved


def _cue_feedback(cue: str) -> Feedback:
    """Two joints (chest, pelvis: mask bits 0 and 10), small exact numbers, one start event, no
    arrows: the shape of a feedback frame between repetitions."""
    pos = lambda base: np.array([[base, 1.0, 0.0], [base, 0.5, 0.0]])  # noqa: E731
    ev = RepetitionEvent("p1", 4, "start", 2.0, 2.0)
    return Feedback("p1", 9, 8, 2.0, 123, 0, ("chest", "pelvis"), pos(0.25), pos(1.5), np.zeros((2, 3)),
                    pos(1.25), np.array([1.25, 1.25]), np.array([1.0, 1.0]), np.array([0, -1]),
                    np.array([True, False]), rep_id=4, progress=0.0, score=0.5, level="limb",
                    sensitivity=0.02, arrows=[], directive="", events=[ev], cue="1.2 m back to the start",
                    body_tempo=0.75, body_timing=-1)


def _hand_written_cue_payload(with_cue: bool, with_body: bool = False) -> bytes:
    """The payload of :func:`_cue_feedback` written from the table in docs/protocol.md, field by
    field, without the codec's structs."""
    le = lambda fmt, *v: struct.pack("<" + fmt, *v)  # noqa: E731
    rows = lambda base: le("6d", base, 1.0, 0.0, base, 0.5, 0.0)  # noqa: E731
    payload = (le("I", 0b100_0000_0001)                                     # joint mask: chest, pelvis
               + le("q", 8) + le("d", 2.0) + le("q", 0) + le("q", 4)        # frame, time_s, expert_frame, rep_id
               + le("d", 0.0) + le("d", 0.5) + le("d", 0.02) + le("B", 2)   # progress, score, sensitivity, limb
               + rows(0.25) + rows(1.5) + le("6d", *[0.0] * 6) + rows(1.25)  # learner, expert, velocity, diff
               + le("2d", 1.25, 1.25) + le("2d", 1.0, 1.0)                  # distance, tempo
               + le("2b", 0, -1) + le("2B", 1, 0)                           # timing, enabled
               + le("H", 0)                                                 # directive: empty
               + le("H", 0)                                                 # no arrows
               + le("H", 1) + le("q", 4) + le("B", 0) + le("dd", 2.0, 2.0)  # one event: rep 4 start at 2.0 s
               + le("B", 0) + le("3d", *[float("nan")] * 3))                # no end_s, distance, score
    if with_cue:
        payload += le("H", 23) + b"1.2 m back to the start"
    if with_body:
        payload += le("d", 0.75) + le("b", -1)                          # body_tempo, body_timing: slow
    return payload


def _hand_written_message(minor: int, payload: bytes) -> bytes:
    header = struct.pack("<4sBBBBHHqqqI", b"CLWM", 1, minor, 2, 0, 0, 2, 9, 123, 77, len(payload))
    return b"feedback/p1\x00" + header + payload


def test_feedback_1_2_layout_is_the_documented_bytes_with_cue_and_body_timing_after_the_events():
    """Version 1.1 appended the cue (u16 length + UTF-8) after the event records, 1.2 the
    whole-body tempo (f64) and timing (i8) after it; the whole message equals the bytes written
    by hand from docs/protocol.md, and decodes back to them."""
    fb = _cue_feedback("1.2 m back to the start")
    expected = _hand_written_message(2, _hand_written_cue_payload(with_cue=True, with_body=True))
    assert wire.VERSION_MINOR == 2
    assert wire.encode_feedback(fb, send_ns=77) == expected
    got = wire.decode(expected)
    assert got.version == (1, 2) and got.body.cue == "1.2 m back to the start" and list(got.body.arrows) == []
    assert got.body.body_tempo == 0.75 and got.body.body_timing == -1
    assert _same(got.body.expert, fb.expert) and got.body.events == fb.events


@pytest.mark.parametrize("variant", [
    {"learner": lambda a: a.astype(np.float32)},              # exact in float32: the same numbers
    {"expert": lambda a: a.astype(">f8")},                     # big-endian input, little-endian wire
    {"diff": np.asfortranarray, "expert_velocity": lambda a: np.zeros((3, 2)).T},
    {"distance": lambda a: a.tolist(), "tempo": lambda a: np.array([[1.0, 9.0], [1.0, 9.0]])[:, 0]},
    {"timing": lambda a: a.astype(np.int64), "enabled": lambda a: a.astype(np.uint8)},
    {"timing": lambda a: a.tolist(), "enabled": lambda a: a.tolist()},
], ids=["float32", "big-endian", "strided", "lists-and-views", "int64-uint8", "python-lists"])
def test_feedback_arrays_in_any_representation_are_the_documented_bytes(variant):
    """The same values as arrays of other dtypes, byte orders, strides, or as lists, encode to
    the bytes written by hand from docs/protocol.md (numpy's casts, as the codec always did)."""
    fb = _cue_feedback("1.2 m back to the start")
    fb = Feedback(**{**fb.__dict__, **{k: f(getattr(fb, k)) for k, f in variant.items()}})
    expected = _hand_written_message(2, _hand_written_cue_payload(with_cue=True, with_body=True))
    assert wire.encode_feedback(fb, send_ns=77) == expected


def test_feedback_flags_are_the_bytes_given_and_an_empty_message_encodes():
    """An enabled flag given as a byte other than 0/1 travels as that byte (u8 on the wire, any
    non-zero is true when decoded), a float as numpy casts it; a feedback without joints or
    arrows is a valid message; a scalar for a one-joint array is that one value."""
    fb = _cue_feedback("1.2 m back to the start")
    payload = _hand_written_cue_payload(with_cue=True, with_body=True)
    at = payload.index(struct.pack("<2b2B", 0, -1, 1, 0)) + 2    # the enabled bytes
    two = Feedback(**{**fb.__dict__, "enabled": np.array([2, 0], np.uint8)})
    assert wire.encode_feedback(two, send_ns=77) == _hand_written_message(2, payload[:at] + b"\x02\x00" + payload[at + 2:])
    assert wire.decode(wire.encode_feedback(two)).body.enabled.tolist() == [True, False]
    half = Feedback(**{**fb.__dict__, "enabled": np.array([1.5, 0.5])})
    assert wire.encode_feedback(half, send_ns=77) == _hand_written_message(2, payload[:at] + b"\x01\x00" + payload[at + 2:])
    empty = _feedback(())
    empty = Feedback(**{**empty.__dict__, "arrows": ArrowSet([], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool))})
    got = wire.decode(wire.encode_feedback(empty)).body
    assert got.joints == () and got.learner.shape == (0, 3) and list(got.arrows) == []
    one = _feedback(("chest",))
    one = Feedback(**{**one.__dict__, "distance": 0.5, "enabled": True, "timing": -1})
    got = wire.decode(wire.encode_feedback(one)).body
    assert got.distance.tolist() == [0.5] and got.enabled.tolist() == [True] and got.timing.tolist() == [-1]


def test_a_1_1_feedback_decodes_with_the_whole_body_summary_ok():
    """A 1.1 payload ends after the cue: it decodes with tempo 1.0 / ok; labelled 1.2 it lacks
    the summary (truncated); an unknown whole-body timing code is refused."""
    m = wire.decode(_hand_written_message(1, _hand_written_cue_payload(with_cue=True)))
    assert m.version == (1, 1) and m.body.cue == "1.2 m back to the start"
    assert m.body.body_tempo == 1.0 and m.body.body_timing == 0
    with pytest.raises(DecodeError, match="truncated"):
        wire.decode(_hand_written_message(2, _hand_written_cue_payload(with_cue=True)))
    bad = _hand_written_cue_payload(with_cue=True, with_body=True)[:-1] + struct.pack("<b", 7)
    with pytest.raises(DecodeError, match="timing code 7"):
        wire.decode(_hand_written_message(2, bad))


def test_a_1_0_feedback_without_a_cue_still_decodes_with_an_empty_cue():
    """A 1.0 sender (an engine not yet upgraded, or an old session file) ends the payload after the
    events; it decodes with ``cue == ""``.  The same bytes labelled 1.1 lack the cue: truncated."""
    old = _hand_written_message(0, _hand_written_cue_payload(with_cue=False))
    m = wire.decode(old)
    assert m.version == (1, 0) and m.body.cue == "" and m.body.rep_id == 4 and m.body.events[0].kind == "start"
    with pytest.raises(DecodeError, match="truncated"):
        wire.decode(_hand_written_message(1, _hand_written_cue_payload(with_cue=False)))
    with pytest.raises(DecodeError, match="trailing"):  # a 1.0 label on a cue-carrying payload
        wire.decode(_hand_written_message(0, _hand_written_cue_payload(with_cue=True)))


def test_decoding_processes_never_import_numba():
    """Drivers, taps and viewer sources import the codec to encode frames and decode anything;
    only a feedback encoder (the engine) needs the compiled writers (``coach_live.wire_kernels``),
    imported on its first use, so the codec makes no other process load numba (the NatNet driver
    loads it for its own joint mapping, ``drivers/natnet/kernels.py``)."""
    import subprocess
    import sys

    feedback = _hand_written_message(2, _hand_written_cue_payload(with_cue=True, with_body=True))
    code = ("import sys; from coach_live import wire; from coach_live.model import Frame; import numpy as np; "
            "f = Frame('p1', 0, 0.0, 0, ('chest',), np.zeros((1, 3)), np.ones(1, bool)); "
            "wire.decode(wire.encode_frame(f)); "
            f"assert wire.decode(bytes.fromhex('{feedback.hex()}')).body.cue == '1.2 m back to the start'; "
            "print(sorted(m for m in sys.modules if m.startswith('numba')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.split() == ["[]"], (out.stdout, out.stderr)
