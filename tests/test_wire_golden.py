"""Golden bytes: every message type against byte strings written by hand from docs/protocol.md.

Round trips cannot catch two fields swapped in both the encoder and the decoder; these can.  The
hex below was written from the protocol tables (header ``<4sBBBBHHqqqI``, joint block, payload
tables), not produced by the codec.  Values are chosen so every float has a short, well-known bit
pattern (IEEE-754 little-endian: 1.0 = ``000000000000f03f``, 0.5 = ``...e03f``, 0.25 =
``...d03f``, 2.0 = ``...0040``, -1.0 = ``...f0bf``, NaN = ``...f87f``), and so the integers differ
from each other (a swap changes the bytes).  The feedback layout is pinned the same way in
``tests/test_wire.py::test_feedback_1_2_layout_is_the_documented_bytes_with_cue_and_body_timing_after_the_events``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coach_live import wire
from coach_live.errors import DecodeError
from coach_live.model import Frame, RepetitionEvent

F1, F05, F025, F2, FM1, F0, NAN = ("000000000000f03f", "000000000000e03f", "000000000000d03f",
                                   "0000000000000040", "000000000000f0bf", "0000000000000000",
                                   "000000000000f87f")


def h(*parts: str) -> bytes:
    """Hex pieces (spaces allowed) joined into bytes."""
    return bytes.fromhex("".join(parts).replace(" ", ""))


def header(kind: int, source: int, flags: int, joints: int, seq: int, capture: int, send: int,
           payload_len: int) -> str:
    """The 40-byte header in hex, from the table: magic, major 1, minor 2, type, source kind,
    u16 flags, u16 joint count, i64 seq, i64 capture ns, i64 send ns, u32 payload length."""
    le = lambda v, n: v.to_bytes(n, "little", signed=True).hex()  # noqa: E731
    return ("434c574d" "01" "02" + le(kind, 1) + le(source, 1) + le(flags, 2) + le(joints, 2)
            + le(seq, 8) + le(capture, 8) + le(send, 8) + le(payload_len, 4))


def test_header_helper_is_the_documented_layout():
    """The helper itself, against a header spelled out in full (frame, optical, J=2, seq 7,
    capture 5, send 9, 62-byte payload)."""
    assert header(1, 2, 0, 2, 7, 5, 9, 62) == (
        "434c574d" "01" "02" "01" "02" "0000" "0200"
        "0700000000000000" "0500000000000000" "0900000000000000" "3e000000")


FRAME_MASK = h("6672616d652f703100",                      # "frame/p1" NUL
               header(1, 2, 0, 2, 7, 5, 9, 62),           # frame, optical, 2 joints
               "01040000",                                # mask: bit 0 chest, bit 10 pelvis
               F2,                                        # time_s 2.0
               F1, F05, F0, F025, F1, FM1,                # positions (chest, pelvis)
               "0100")                                    # valid: chest yes, pelvis no


def _frame_mask() -> Frame:
    return Frame("p1", 7, 2.0, 5, ("chest", "pelvis"), np.array([[1.0, 0.5, 0.0], [0.25, 1.0, -1.0]]),
                 np.array([True, False]), source="optical")


def test_frame_with_a_joint_mask_is_the_golden_bytes():
    assert wire.encode_frame(_frame_mask(), send_ns=9) == FRAME_MASK
    m = wire.decode(FRAME_MASK)
    assert (m.kind, m.topic, m.seq, m.capture_ns, m.send_ns, m.source) == ("frame", "frame/p1", 7, 5, 9, "optical")
    f = m.body
    assert f.joints == ("chest", "pelvis") and f.time_s == 2.0
    assert f.positions.tolist() == [[1.0, 0.5, 0.0], [0.25, 1.0, -1.0]]
    assert f.valid.tolist() == [True, False] and f.estimated is None


FRAME_NAMES = h("6672616d652f703100",
                header(1, 3, 0x6, 2, 8, 0, 9, 2 + 12 + 8 + 48 + 2 + 2),  # inertial; names + estimated
                "0c00", b"pelvis,chest".hex(),                # u16 length + names (not canonical order)
                F05,                                          # time_s 0.5
                F0, F1, F0, F0, F2, F0,                       # positions (pelvis, chest)
                "0101",                                       # valid
                "0001")                                       # estimated: chest only


def test_frame_with_spelled_out_names_and_estimated_is_the_golden_bytes():
    fr = Frame("p1", 8, 0.5, 0, ("pelvis", "chest"), np.array([[0.0, 1.0, 0.0], [0.0, 2.0, 0.0]]),
               np.array([True, True]), source="inertial", estimated=np.array([False, True]))
    assert wire.encode_frame(fr, send_ns=9) == FRAME_NAMES
    m = wire.decode(FRAME_NAMES)
    assert m.flags == wire.FLAG_JOINT_NAMES | wire.FLAG_ESTIMATED and m.source == "inertial"
    assert m.body.joints == ("pelvis", "chest") and m.body.time_s == 0.5
    assert m.body.positions.tolist() == [[0.0, 1.0, 0.0], [0.0, 2.0, 0.0]]
    assert m.body.estimated.tolist() == [False, True]


EVENT = h("6576656e742f703100",                         # "event/p1" NUL
          header(4, 0, 0, 0, 11, 0, 9, 50),             # event: 50-byte record, no joints
          "0300000000000000",                           # rep_id 3
          "01",                                         # kind: end
          F2, F1,                                       # time_s 2.0, start_s 1.0
          "05",                                         # present: end_s (1) and score (4)
          F2, NAN, F05)                                 # end_s 2.0, distance absent, score 0.5


def test_event_is_the_golden_bytes_and_absent_fields_are_none():
    ev = RepetitionEvent("p1", 3, "end", 2.0, 1.0, end_s=2.0, distance=None, score=0.5)
    assert wire.encode_event(ev, seq=11, send_ns=9) == EVENT
    got = wire.decode(EVENT).body
    assert (got.rep_id, got.kind, got.time_s, got.start_s) == (3, "end", 2.0, 1.0)
    assert got.end_s == 2.0 and got.distance is None and got.score == 0.5


STATUS_JSON = b'{"fps":100,"lost":2}'
STATUS = h("7374617475732f656e67696e6500",              # "status/engine" NUL
           header(3, 0, 0, 0, 4, 0, 9, len(STATUS_JSON)), STATUS_JSON.hex())


def test_status_is_the_golden_bytes():
    assert wire.encode_status("engine", {"fps": 100, "lost": 2}, seq=4, send_ns=9) == STATUS
    m = wire.decode(STATUS)
    assert m.kind == "status" and m.name == "engine" and m.body == {"fps": 100, "lost": 2}


HELLO_JSON = (b'{"performer_id":"p1","joints":["chest","pelvis"],"units":"m","rate_hz":100.0,'
              b'"source":"optical","session":"00112233aabbccdd"}')
HELLO = h("68656c6c6f2f703100",                         # "hello/p1" NUL
          header(5, 2, 0, 2, 0, 0, 9, len(HELLO_JSON)), HELLO_JSON.hex())


def test_hello_is_the_golden_bytes():
    got = wire.encode_hello("p1", ("chest", "pelvis"), rate_hz=100.0, source="optical",
                            extra={"session": "00112233aabbccdd"}, send_ns=9)
    assert got == HELLO
    body = wire.decode(HELLO).body
    assert body["joints"] == ["chest", "pelvis"] and body["rate_hz"] == 100.0
    assert body["session"] == "00112233aabbccdd" and body["units"] == "m"


COMMAND_JSON = b'{"op":"reset_heading","segments":["r_thigh"]}'
COMMAND = h("636f6d6d616e642f703100",                   # "command/p1" NUL
            header(7, 0, 0, 0, 3, 0, 9, 45),            # command: no joints, capture 0, 45 JSON bytes
            COMMAND_JSON.hex())


def test_command_is_the_golden_bytes():
    """``command/p1`` (type 7) from the protocol's *command payload* table: a JSON object with
    ``op`` and, for a heading reset, ``segments``."""
    assert len(COMMAND_JSON) == 45
    got = wire.encode_command("p1", {"op": "reset_heading", "segments": ["r_thigh"]}, seq=3, send_ns=9)
    assert got == COMMAND
    m = wire.decode(COMMAND)
    assert (m.kind, m.topic, m.name, m.seq) == ("command", "command/p1", "p1", 3)
    assert m.body == {"op": "reset_heading", "segments": ["r_thigh"]}
    assert wire.command_topic("p1") == bytes.fromhex("636f6d6d616e642f703100")


def test_a_command_on_another_family_or_an_unknown_op_is_refused():
    """A type-7 message must travel on ``command/<id>``; the encoder checks the command itself."""
    wrong = h("7374617475732f703100", header(7, 0, 0, 0, 3, 0, 9, 45), COMMAND_JSON.hex())  # "status/p1"
    with pytest.raises(DecodeError, match="command message on topic 'status/p1'"):
        wire.decode(wrong)
    with pytest.raises(ValueError, match="unknown driver command op 'fly'"):
        wire.encode_command("p1", {"op": "fly"})


@pytest.mark.parametrize("stream, topic", [("frame", "6672616d652f703100"), ("feedback", "666565646261636b2f703100")])
def test_end_is_the_golden_bytes(stream, topic):
    golden = h(topic, header(6, 0, 0x1, 0, 12, 0, 9, 0))  # end: flag 0x1, empty payload
    assert wire.encode_end("p1", stream, seq=12, send_ns=9) == golden
    m = wire.decode(golden)
    assert m.kind == "end" and m.end_of_stream and m.body is None and m.topic == f"{stream}/p1"


def test_one_changed_byte_of_a_golden_frame_changes_the_decoded_field_it_names():
    """The offsets of the table are the decoder's: the byte at header offset 12 (sequence number,
    after the 9-byte topic) and the first position byte are read where the table says."""
    at_seq = 9 + 12
    patched = bytearray(FRAME_MASK)
    patched[at_seq] = 0x2A
    assert wire.decode(bytes(patched)).seq == 42
    at_x = 9 + 40 + 4 + 8 + 7  # high byte of chest x (1.0 → 0x3f: make it 0xbf, i.e. -1.0)
    patched = bytearray(FRAME_MASK)
    patched[at_x] = 0xBF
    assert wire.decode(bytes(patched)).body.positions[0, 0] == -1.0
    assert not math.isnan(wire.decode(FRAME_MASK).body.positions[1, 2])
