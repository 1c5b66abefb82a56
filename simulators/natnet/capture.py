"""Raw NatNet captures (pcapng, e.g. Wireshark on Motive's ports) as a replayable recording.

The capture's FRAMEOFDATA packets (UDP port 1511, or any port carrying message id 7) are decoded
with the bitstream its SERVERINFO announced, labelled through its MODELDEF, and kept as labelled
marker trajectories: times from the frame timestamps, markers invalid where a frame lacks them
or flags them occluded.  pcapng is a simple block format (section header, interface
description, enhanced packet blocks); only little-endian Ethernet/IPv4/UDP captures are read.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coach_live.errors import DecodeError, FormatError
from coach_live.io.rate import rate_from_times
from drivers.natnet import protocol as P
from drivers.natnet.labels import marker_table

from .track import Recording

_SHB, _IDB, _EPB = 0x0A0D0D0A, 1, 6


@dataclass
class Datagram:
    src: str
    dst: str
    sport: int
    dport: int
    payload: bytes
    ts: float


def read_pcapng(path: str | Path) -> list[Datagram]:
    """UDP datagrams of a little-endian pcapng capture of Ethernet/IPv4 traffic."""
    buf = Path(path).read_bytes()
    off, out, tsresol = 0, [], 6
    try:
        while off + 12 <= len(buf):
            btype, blen = struct.unpack_from("<II", buf, off)
            if blen < 12 or off + blen > len(buf):
                raise FormatError(f"'{path}': pcapng block at byte {off} runs past the end; the capture is cut")
            body = buf[off + 8: off + blen - 4]
            if btype == _SHB and struct.unpack_from("<I", body, 0)[0] != 0x1A2B3C4D:
                raise FormatError(f"'{path}' is a big-endian pcapng; re-save it little-endian")
            if btype == _IDB:
                if struct.unpack_from("<H", body, 0)[0] != 1:
                    raise FormatError(f"'{path}' is not an Ethernet capture; capture on the network interface")
                tsresol = _tsresol(body, tsresol)
            elif btype == _EPB:
                d = _udp(body, tsresol)
                if d is not None:
                    out.append(d)
            off += blen
    except struct.error:
        raise FormatError(f"'{path}' is not a readable pcapng capture") from None
    if off == 0:
        raise FormatError(f"'{path}' is not a pcapng capture (no blocks)")
    return out


def _tsresol(body: bytes, default: int) -> int:
    o = 8
    while o + 4 <= len(body):
        code, ln = struct.unpack_from("<HH", body, o)
        if code == 0:
            break
        if code == 9:
            return body[o + 4]
        o += 4 + ((ln + 3) & ~3)
    return default


def _udp(body: bytes, tsresol: int) -> Datagram | None:
    _iface, hi, lo, caplen, _orig = struct.unpack_from("<IIIII", body, 0)
    frame = body[20:20 + caplen]
    if len(frame) < 34 or struct.unpack_from("!H", frame, 12)[0] != 0x0800 or frame[23] != 17:
        return None
    ihl = (frame[14] & 0x0F) * 4
    sport, dport, ulen = struct.unpack_from("!HHH", frame, 14 + ihl)
    u = 14 + ihl
    return Datagram(socket.inet_ntoa(frame[26:30]), socket.inet_ntoa(frame[30:34]), sport, dport,
                    bytes(frame[u + 8:u + ulen]), ((hi << 32) | lo) / 10 ** tsresol)


def load_capture(path: str | Path) -> Recording:
    """The labelled markers of a NatNet capture as a :class:`Recording`."""
    version: P.Version = (3, 0)
    model: P.ModelDef | None = None
    frames: list[P.FrameOfData] = []
    for d in read_pcapng(path):
        try:
            msg_id, _ = P.header(d.payload)
            if msg_id == P.SERVERINFO:
                version = P.decode(d.payload).body.version
            elif msg_id == P.MODELDEF:
                model = P.decode(d.payload, version).body
            elif msg_id == P.FRAMEOFDATA:
                frames.append(P.decode(d.payload, version).body)
        except DecodeError:
            continue
    if not frames:
        raise FormatError(f"'{path}' holds no NatNet frames; capture UDP port 1511 while Motive streams")
    if model is None:
        raise FormatError(f"'{path}' holds no MODELDEF, so its markers have no names; start the capture "
                          "before the client connects")
    table = marker_table(model)
    if not len(table):
        raise FormatError(f"'{path}': the MODELDEF names no markers")
    pts = np.full((len(frames), len(table), 3), np.nan)
    valid = np.zeros((len(frames), len(table)), bool)
    for k, f in enumerate(frames):
        pts[k], valid[k] = table.points(f.labeled)
    times = np.array([f.timestamp for f in frames])
    rate = rate_from_times(times, default=120.0)
    name = next((s.name for s in model.of(P.MarkerSetDescription) if s.name.lower() != "all"), "capture")
    return Recording(name, table.labels, times, pts, valid, rate)
