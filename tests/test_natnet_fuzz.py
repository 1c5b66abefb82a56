"""Fuzz: mutated and random packets never raise anything but DecodeError (a deterministic subset;
``benchmarks/natnet_fuzz.py`` runs 100,000)."""

from __future__ import annotations

from _natnet_util import fuzz_packets
from coach_live.errors import DecodeError
from drivers.natnet import protocol as P


def test_fuzz_5000_packets_only_decode_errors():
    decoded = errors = 0
    for pkt, version in fuzz_packets(5000, seed=2024):
        try:
            P.decode(pkt, version)
            decoded += 1
        except DecodeError:
            errors += 1
    assert decoded + errors == 5000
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
