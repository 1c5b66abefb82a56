"""One fuzz input made of several records (datagrams, HID reports, wire messages): ``u32 length,
bytes`` each, so an input is plain bytes and a batch can be regenerated from its seed."""

from __future__ import annotations

import struct

_U32 = struct.Struct("<I")


def pack(records: list[bytes]) -> bytes:
    """Records as one input: ``u32 length, bytes`` each."""
    return b"".join(_U32.pack(len(r)) + r for r in records)


def unpack(data: bytes) -> list[bytes]:
    """The records of :func:`pack`; a record cut short is taken as it is."""
    out, off = [], 0
    while off + 4 <= len(data):
        n = _U32.unpack_from(data, off)[0]
        out.append(data[off + 4:off + 4 + n])
        off += 4 + n
    return out
