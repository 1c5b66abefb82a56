"""Fuzz: mutated and random packets never raise anything but DecodeError (a deterministic subset;
``benchmarks/natnet_fuzz.py`` runs 100,000)."""

from __future__ import annotations

import struct

from _natnet_util import fuzz_packets
from coach_live.errors import DecodeError
from drivers.natnet import protocol as P


#: The body type each message id decodes to (None: an empty body).
BODY_TYPES = {P.FRAMEOFDATA: P.FrameOfData, P.MODELDEF: P.ModelDef, P.SERVERINFO: P.ServerInfo,
              P.CONNECT: P.Sender, P.DISCOVERY: P.Sender, P.ECHOREQUEST: int, P.ECHORESPONSE: P.EchoResponse,
              P.REQUEST: str, P.MESSAGESTRING: str, P.RESPONSE: (int, str)}


def test_fuzz_5000_packets_only_decode_errors():
    """Each packet is refused with a one-line DecodeError or decodes to the message its header
    names, with that message's body type; a header that promises more bytes than the packet
    carries, or an id NatNet does not have, is always refused."""
    decoded = errors = 0
    for pkt, version in fuzz_packets(5000, seed=2024):
        msg_id, length = struct.unpack_from("<HH", pkt) if len(pkt) >= 4 else (None, None)
        must_refuse = msg_id is None or 4 + length > len(pkt) or msg_id not in P.KNOWN_IDS
        try:
            m = P.decode(pkt, version)
        except DecodeError as exc:
            assert str(exc) and "\n" not in str(exc)
            errors += 1
            continue
        assert not must_refuse, f"accepted a packet whose header is impossible: {pkt[:4].hex()}"
        assert m.msg_id == msg_id
        want = BODY_TYPES.get(msg_id, type(None))
        assert isinstance(m.body, want), (msg_id, type(m.body))
        decoded += 1
    assert errors > 2500 and decoded > 100      # the mutations reach both outcomes


def test_decoded_fuzz_frames_reencode():
    """Whatever decodes is a consistent frame: it encodes again without error."""
    n = 0
    for pkt, version in fuzz_packets(1500, seed=7):
        try:
            m = P.decode(pkt, version)
        except DecodeError:
            continue
        if m.msg_id == P.FRAMEOFDATA:
            P.decode(P.encode_frame(m.body, version), version)
            n += 1
    assert n > 10
