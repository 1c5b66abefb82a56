"""Xbus resynchronisation is linear: false preambles cost the parser a bounded amount of work.

A preamble (0xFA) followed by a header claiming a long payload used to make the parser sum that
whole payload for every candidate while it hunted byte by byte, so 1 MB of such bytes took
seconds.  The parser counts its work (``XbusParser.work``: bytes summed plus header bytes read),
and these tests bound it per byte received, on the worst patterns, fed at once and in serial-port
sized pieces; the messages after the garbage must still come out.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.xbus import protocol as xp

DATA = Path(__file__).parent / "data"
MB = 1 << 20
#: Headers of false messages: a bare preamble run, a master BID, a short and the longest legal
#: extended length (2047 bytes, each candidate would be summed in full), and an over-long one.
PATTERNS = [b"\xfa", b"\xfa\xff", b"\xfa\xff\x36\xfa", b"\xfa\xff\x36\xff\x07\xff", b"\xfa\xff\x36\xff\xff\xff"]


def _good() -> list[bytes]:
    msgs = xp.parse_stream((DATA / "xbus-mtig710" / "1" / "output.bin").read_bytes())[:3]
    return [xp.encode_message(m.mid, m.data) for m in msgs]


@pytest.mark.parametrize("pattern", PATTERNS, ids=lambda p: p.hex())
def test_a_megabyte_of_false_preambles_costs_linear_work(pattern):
    garbage = (pattern * (MB // len(pattern) + 1))[:MB]
    good = _good()
    parser = xp.XbusParser()
    tail = b"".join(good) * 12  # > 2 KB: a false header near the end may claim that much
    out = parser.feed(garbage + tail)
    assert parser.work <= 7 * (MB + len(tail)) + 6
    assert len(out) >= 3 * 12 - 2 * 3 and out[-1].data == xp.parse_stream(good[-1])[0].data
    assert parser.garbage_bytes >= MB - 2 * 2054  # what a false header near the end swallowed


@pytest.mark.parametrize("piece", [1, 61])
def test_work_stays_linear_when_bytes_arrive_in_pieces(piece):
    """Serial reads of one byte or a few dozen: the running sums carry across calls, so the
    messages and counters are those of one whole feed, and the work stays linear."""
    good = _good()
    damaged = bytearray(good[1])
    damaged[7] ^= 0x5A
    stream = (good[0] + b"\xfa\xfa\x00\x13junk" + bytes(damaged)
              + b"\xfa\xff\x36\xff\x07\xff" * (64 * 1024 // 6) + b"".join(good) * 12)
    whole = xp.XbusParser()
    expected = whole.feed(stream)
    parser, out, calls = xp.XbusParser(), [], 0
    for k in range(0, len(stream), piece):
        out += parser.feed(stream[k:k + piece])
        calls += 1
    assert parser.work <= 7 * len(stream) + 6 * calls
    assert out == expected and len(out) >= 20
    assert (parser.garbage_bytes, parser.checksum_errors) == (whole.garbage_bytes, whole.checksum_errors)
