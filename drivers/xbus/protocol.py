"""Xsens Xbus framing and MTData2 payloads (decode for the driver, encode for the simulator).

A message is ``FA | BID | MID | LEN [| LEN16] | DATA | CS`` where the checksum makes the byte sum
from BID to CS zero modulo 256 (protocols.md §4).  :class:`XbusParser` takes bytes as they arrive
on a serial port, finds messages, and counts what it had to skip (garbage, bad checksums), so a
driver can resynchronise after line noise without losing more than the damaged message.

MTData2 is a list of ``u16 XDI, u8 size, data`` items.  Float items come in four precisions
(float32, FP12.20, FP16.32, float64) and orientation-like items in three world frames (ENU, NED,
NWU); :func:`decode_mtdata2` keeps both tags on every item and :func:`to_enu` converts vectors
and quaternions to ENU, the frame coach_live's inertial fusion works in.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from coach_live.errors import DecodeError
from coach_live.inertial.rotations import matrix_to_quat, quat_mul

PREAMBLE = 0xFA
BID_MASTER = 0xFF
MAX_DATA = 2048

# Message ids (ack = request + 1).
MID_REQ_DID = 0x00
MID_DEVICE_ID = 0x01
MID_REQ_CONFIGURATION = 0x0C
MID_CONFIGURATION = 0x0D
MID_GOTO_MEASUREMENT = 0x10
MID_REQ_FW_REV = 0x12
MID_REQ_BAUDRATE = 0x18
MID_REQ_PRODUCT_CODE = 0x1C
MID_GOTO_CONFIG = 0x30
MID_MTDATA2 = 0x36
MID_WAKEUP = 0x3E
MID_WAKEUP_ACK = 0x3F
MID_RESET = 0x40
MID_ERROR = 0x42
MID_RESET_ORIENTATION = 0xA4
MID_SET_OUTPUT_CONFIGURATION = 0xC0

# XDI masks.
XDI_FIELD_MASK = 0xF8F0
XDI_COORD_MASK = 0x000C
XDI_PREC_MASK = 0x0003

PREC_FLOAT32, PREC_FP1220, PREC_FP1632, PREC_FLOAT64 = 0, 1, 2, 3
PRECISION_NAMES = {PREC_FLOAT32: "Float32", PREC_FP1220: "FP1220", PREC_FP1632: "FP1632",
                   PREC_FLOAT64: "Float64"}
PRECISION_SIZES = {PREC_FLOAT32: 4, PREC_FP1220: 4, PREC_FP1632: 6, PREC_FLOAT64: 8}
COORD_ENU, COORD_NED, COORD_NWU = 0x0, 0x4, 0x8
COORD_NAMES = {COORD_ENU: "EastNorthUp", COORD_NED: "NorthEastDown", COORD_NWU: "NorthWestUp"}


@dataclass(frozen=True)
class FieldSpec:
    """What an MTData2 field identity (``XDI & 0xF8F0``) holds.

    ``kind`` is ``"float"`` (``labels`` name the components), ``"uint"`` (big-endian unsigned of
    ``size`` bytes), ``"bits"`` (a status bit field of ``size`` bytes) or a struct name.
    ``world`` marks quantities expressed in the world frame, to which the coordinate bits apply.
    """

    name: str
    kind: str
    labels: tuple[str, ...] = ()
    size: int = 0
    world: bool = False


_XYZ = ("X", "Y", "Z")
_Q = ("Q0", "Q1", "Q2", "Q3")
FIELDS: dict[int, FieldSpec] = {
    0x0810: FieldSpec("Temperature", "float", ("",)),
    0x1010: FieldSpec("UTCTime", "utc", size=12),
    0x1020: FieldSpec("PacketCounter", "uint", size=2),
    0x1060: FieldSpec("SampleTimeFine", "uint", size=4),
    0x1070: FieldSpec("SampleTimeCoarse", "uint", size=4),
    0x2010: FieldSpec("Quaternion", "float", _Q, world=True),
    0x2020: FieldSpec("RotationMatrix", "float", tuple("ABCDEFGHI"), world=True),
    0x2030: FieldSpec("EulerAngles", "float", _XYZ, world=True),
    0x3010: FieldSpec("BaroPressure", "uint", size=4),
    0x4010: FieldSpec("DeltaV", "float", _XYZ),
    0x4020: FieldSpec("Acceleration", "float", _XYZ),
    0x4030: FieldSpec("FreeAcceleration", "float", _XYZ, world=True),
    0x5020: FieldSpec("AltitudeEllipsoid", "float", ("",)),
    0x5030: FieldSpec("PositionECEF", "float", _XYZ),
    0x5040: FieldSpec("LatLon", "float", ("Lat", "Lon")),
    0x7010: FieldSpec("GNSSPVTData", "gnss_pvt", size=94),
    0x7020: FieldSpec("GNSSSatInfo", "gnss_sat"),
    0x8020: FieldSpec("RateOfTurn", "float", _XYZ),
    0x8030: FieldSpec("DeltaQ", "float", _Q),
    0xC020: FieldSpec("MagneticField", "float", _XYZ),
    0xD010: FieldSpec("VelocityXYZ", "float", _XYZ, world=True),
    0xE010: FieldSpec("StatusByte", "bits", size=1),
    0xE020: FieldSpec("StatusWord", "bits", size=4),
}
FIELD_IDS: dict[str, int] = {spec.name: xdi for xdi, spec in FIELDS.items()}

#: u-blox NAV-PVT layout as the MTi forwards it (94 bytes).
GNSS_PVT_FIELDS: tuple[tuple[str, str], ...] = (
    ("ITOW", "I"), ("Year", "H"), ("Month", "B"), ("Day", "B"), ("Hour", "B"), ("Min", "B"),
    ("Sec", "B"), ("Valid", "B"), ("TAcc", "I"), ("Nano", "i"), ("FixType", "B"), ("Flags", "B"),
    ("NumSV", "B"), ("Reserved1", "B"), ("Lon", "i"), ("Lat", "i"), ("Height", "i"), ("HMSL", "i"),
    ("HAcc", "I"), ("VAcc", "I"), ("VelN", "i"), ("VelE", "i"), ("VelD", "i"), ("GSpeed", "i"),
    ("HeadMot", "i"), ("SAcc", "I"), ("HeadAcc", "I"), ("HeadVeh", "i"), ("GDOP", "H"),
    ("PDOP", "H"), ("TDOP", "H"), ("VDOP", "H"), ("HDOP", "H"), ("NDOP", "H"), ("EDOP", "H"),
)
_GNSS_PVT = struct.Struct(">" + "".join(f for _, f in GNSS_PVT_FIELDS))
_UTC = struct.Struct(">IHBBBBBB")


@dataclass(frozen=True)
class Message:
    """One framed Xbus message."""

    bid: int
    mid: int
    data: bytes


@dataclass(frozen=True)
class DataItem:
    """One decoded MTData2 item: ``value`` is a tuple of floats, an int, or a dict for structs."""

    xdi: int
    spec: FieldSpec
    value: Any

    @property
    def field(self) -> int:
        return self.xdi & XDI_FIELD_MASK

    @property
    def precision(self) -> int:
        return self.xdi & XDI_PREC_MASK

    @property
    def coords(self) -> int:
        return self.xdi & XDI_COORD_MASK


# --------------------------------------------------------------------------- framing

def checksum(body: bytes) -> int:
    """The byte that makes ``sum(body) + cs`` zero modulo 256 (``body`` = BID..DATA)."""
    return (-sum(body)) & 0xFF


def encode_message(mid: int, data: bytes = b"", bid: int = BID_MASTER) -> bytes:
    """Frame ``data`` as an Xbus message (extended length above 254 bytes)."""
    if len(data) > MAX_DATA:
        raise DecodeError(f"Xbus payload of {len(data)} bytes exceeds {MAX_DATA}; send less per message")
    head = bytes([bid, mid, len(data)]) if len(data) < 0xFF else \
        bytes([bid, mid, 0xFF]) + struct.pack(">H", len(data))
    body = head + bytes(data)
    return bytes([PREAMBLE]) + body + bytes([checksum(body)])


class XbusParser:
    """Incremental deframer: :meth:`feed` bytes, get complete messages; counts what it skipped.

    ``garbage_bytes`` counts bytes skipped; ``checksum_errors`` counts damaged messages.  When a
    message fails its checksum but the next message starts right behind it, only that message is
    dropped; otherwise the parser hunts byte by byte from one past its preamble (so a false
    preamble inside garbage cannot swallow the next good message).  While hunting, a failing
    candidate counts only if a preamble follows it (a damaged message, not a stray 0xFA).

    Hunting is linear in the bytes received: every candidate's checksum is the difference of two
    running byte sums (``_sums[k]`` is the sum modulo 256 of every byte before ``k``), so a
    candidate costs the same whatever length its header claims.  Summing each candidate's bytes
    instead made a stream of false preambles with long lengths cost up to 2 KB of work per byte
    (1 MB took seconds).  ``work`` counts what the parser did: bytes added to the running sum
    plus header bytes read per candidate (at most 6; an incomplete candidate is read again at the
    next :meth:`feed`), so it stays below 7 per byte received plus 6 per call.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._sums = bytearray(1)  # running byte sums (mod 256) at each buffer position, one longer
        self.garbage_bytes = 0
        self.checksum_errors = 0
        self.length_errors = 0
        self.work = 0
        self._resync = False

    def _append(self, data: bytes) -> None:
        """Add ``data`` to the buffer and extend the running sums (uint8 arithmetic wraps mod 256)."""
        if not data:
            return
        self._buf += data
        sums = np.cumsum(np.frombuffer(data, dtype=np.uint8), dtype=np.uint8)
        sums += np.uint8(self._sums[-1])
        self._sums += sums.tobytes()
        self.work += len(data)

    def feed(self, data: bytes) -> list[Message]:
        self._append(data)
        out: list[Message] = []
        buf, sums = self._buf, self._sums
        i = 0
        n = len(buf)
        while True:
            j = buf.find(PREAMBLE, i)
            if j < 0:
                self.garbage_bytes += n - i
                i = n
                break
            self.garbage_bytes += j - i
            i = j
            if n - i < 5:
                break
            self.work += 4
            bid, mid, ln = buf[i + 1], buf[i + 2], buf[i + 3]
            hdr = 4
            if ln == 0xFF:
                if n - i < 6:
                    break
                self.work += 2
                ln = (buf[i + 4] << 8) | buf[i + 5]
                hdr = 6
                if ln > MAX_DATA:
                    self.length_errors += 1
                    self.garbage_bytes += 1
                    i += 1
                    continue
            end = i + hdr + ln + 1
            if end > n:
                break
            if (sums[end] - sums[i + 1]) & 0xFF:  # the bytes BID..CS do not sum to 0 mod 256
                if end == n:  # is the length trustworthy? the next byte will tell
                    break
                framed = buf[end] == PREAMBLE  # another message starts right behind: a real one
                if framed or not self._resync:
                    self.checksum_errors += 1
                if framed and not self._resync:  # only this message was damaged: drop it whole
                    self.garbage_bytes += end - i
                    i = end
                else:  # lost: hunt for the next message byte by byte
                    self._resync = True
                    self.garbage_bytes += 1
                    i += 1
                continue
            self._resync = False
            out.append(Message(bid, mid, bytes(buf[i + hdr:end - 1])))
            i = end
        del buf[:i]
        del sums[:i]
        return out


def parse_stream(data: bytes) -> list[Message]:
    """All complete messages in a byte string (e.g. a capture file)."""
    return XbusParser().feed(data)


# --------------------------------------------------------------------------- numbers

def _decode_real(raw: bytes, prec: int) -> float:
    if prec == PREC_FLOAT32:
        return float(struct.unpack(">f", raw)[0])
    if prec == PREC_FP1220:
        return struct.unpack(">i", raw)[0] / 1048576.0
    if prec == PREC_FP1632:
        frac, whole = struct.unpack(">Ih", raw)
        return whole + frac / 4294967296.0
    return float(struct.unpack(">d", raw)[0])


def _encode_real(x: float, prec: int) -> bytes:
    if prec == PREC_FLOAT32:
        return struct.pack(">f", x)
    if prec == PREC_FP1220:
        return struct.pack(">i", int(round(x * 1048576.0)))
    if prec == PREC_FP1632:
        v = int(round(x * 4294967296.0))
        return struct.pack(">Ih", v & 0xFFFFFFFF, v >> 32)
    return struct.pack(">d", x)


# --------------------------------------------------------------------------- MTData2

def _decode_item(xdi: int, raw: bytes) -> DataItem:
    fid = xdi & XDI_FIELD_MASK
    spec = FIELDS.get(fid)
    if spec is None:  # unknown items are kept raw so a decoder never drops a whole packet for them
        return DataItem(xdi, FieldSpec(f"0x{fid:04X}", "raw", size=len(raw)), bytes(raw))
    if spec.kind == "float":
        prec = xdi & XDI_PREC_MASK
        w = PRECISION_SIZES[prec]
        if len(raw) != w * len(spec.labels):
            raise DecodeError(f"MTData2 item {spec.name} has {len(raw)} bytes, expected "
                              f"{w * len(spec.labels)}; the stream is corrupt")
        return DataItem(xdi, spec, tuple(_decode_real(raw[k:k + w], prec) for k in range(0, len(raw), w)))
    if spec.kind in ("uint", "bits"):
        if len(raw) != spec.size:
            raise DecodeError(f"MTData2 item {spec.name} has {len(raw)} bytes, expected {spec.size}")
        return DataItem(xdi, spec, int.from_bytes(raw, "big"))
    if spec.kind == "utc":
        if len(raw) != _UTC.size:
            raise DecodeError(f"MTData2 UTCTime has {len(raw)} bytes, expected {_UTC.size}")
        ns, year, month, day, hour, minute, sec, flags = _UTC.unpack(raw)
        return DataItem(xdi, spec, {"ns": ns, "year": year, "month": month, "day": day, "hour": hour,
                                    "minute": minute, "second": sec, "flags": flags})
    if spec.kind == "gnss_pvt":
        if len(raw) != _GNSS_PVT.size:
            raise DecodeError(f"MTData2 GNSSPVTData has {len(raw)} bytes, expected {_GNSS_PVT.size}")
        return DataItem(xdi, spec, dict(zip((n for n, _ in GNSS_PVT_FIELDS), _GNSS_PVT.unpack(raw))))
    if spec.kind == "gnss_sat":
        if len(raw) < 8 or (len(raw) - 8) % 4:
            raise DecodeError(f"MTData2 GNSSSatInfo has {len(raw)} bytes; expected 8 + 4 per satellite")
        itow, nsv, r1, r2, r3 = struct.unpack(">IBBBB", raw[:8])
        sats = [tuple(raw[k:k + 4]) for k in range(8, len(raw), 4)]
        return DataItem(xdi, spec, {"ITOW": itow, "NumSVS": nsv, "Res1": r1, "Res2": r2, "Res3": r3,
                                    "sats": sats})
    raise AssertionError(spec.kind)


def decode_mtdata2(payload: bytes) -> list[DataItem]:
    """Decode an MTData2 payload into its items, in order.  Raises DecodeError when truncated."""
    items: list[DataItem] = []
    i, n = 0, len(payload)
    while i < n:
        if n - i < 3:
            raise DecodeError(f"MTData2 payload ends inside an item header at byte {i}")
        xdi = (payload[i] << 8) | payload[i + 1]
        size = payload[i + 2]
        if i + 3 + size > n:
            raise DecodeError(f"MTData2 item 0x{xdi:04X} claims {size} bytes but only {n - i - 3} remain")
        items.append(_decode_item(xdi, payload[i + 3:i + 3 + size]))
        i += 3 + size
    return items


def encode_item(xdi: int, value: Any) -> bytes:
    """Encode one MTData2 item (float fields at the precision in ``xdi``; uint/bits fields)."""
    spec = FIELDS[xdi & XDI_FIELD_MASK]
    if spec.kind == "float":
        vals = [float(v) for v in np.ravel(value)]
        if len(vals) != len(spec.labels):
            raise ValueError(f"{spec.name} takes {len(spec.labels)} values, got {len(vals)}")
        raw = b"".join(_encode_real(v, xdi & XDI_PREC_MASK) for v in vals)
    elif spec.kind in ("uint", "bits"):
        raw = int(value).to_bytes(spec.size, "big")
    elif spec.kind == "utc":
        raw = _UTC.pack(value["ns"], value["year"], value["month"], value["day"], value["hour"],
                        value["minute"], value["second"], value["flags"])
    else:
        raise ValueError(f"encoding {spec.name} is not supported")
    return struct.pack(">HB", xdi, len(raw)) + raw


def encode_mtdata2(items: Iterable[tuple[int, Any]]) -> bytes:
    """Encode ``(xdi, value)`` pairs into an MTData2 payload."""
    return b"".join(encode_item(xdi, v) for xdi, v in items)


def decode_output_configuration(payload: bytes) -> list[tuple[int, int]]:
    """``(xdi, rate_hz)`` pairs of a Set/ReqOutputConfiguration payload (0xFFFF = maximum rate)."""
    if len(payload) % 4:
        raise DecodeError(f"output configuration of {len(payload)} bytes is not a multiple of 4")
    return [struct.unpack(">HH", payload[k:k + 4]) for k in range(0, len(payload), 4)]


def encode_output_configuration(pairs: Sequence[tuple[int, int]]) -> bytes:
    return b"".join(struct.pack(">HH", x, r) for x, r in pairs)


# --------------------------------------------------------------------------- frames

#: Rotation taking vectors in each coordinate system to ENU (NED: 180° about the north-east
#: diagonal; NWU: 90° about up).
COORD_TO_ENU: dict[int, np.ndarray] = {
    COORD_ENU: np.eye(3),
    COORD_NED: np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    COORD_NWU: np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}


def to_enu(item: DataItem) -> np.ndarray:
    """The item's values with world-frame quantities (``spec.world``) converted to ENU.

    Quaternions (w, x, y, z, sensor to world) are pre-multiplied by the frame rotation; NED is a
    rotation of ENU by 180° about the north-east diagonal, NWU one of 90° about up.
    """
    v = np.asarray(item.value, dtype=np.float64)
    if not item.spec.world or item.coords == COORD_ENU:
        return v
    if item.coords not in COORD_TO_ENU:
        raise DecodeError(f"MTData2 item {item.spec.name} has reserved coordinate bits 0x{item.coords:X}")
    m = COORD_TO_ENU[item.coords]
    name = item.spec.name
    if name == "Quaternion":
        return quat_mul(matrix_to_quat(m), v)
    if name == "RotationMatrix":
        return (m @ v.reshape(3, 3, order="F")).ravel(order="F")
    if name == "EulerAngles":
        raise DecodeError("Euler angles in NED/NWU are not converted; configure quaternion output")
    return m @ v


class BatchDecoder:
    """Decode the MTData2 payloads of many sensors sharing one output configuration in one go.

    A suit's sensors are configured alike, so their payloads have one layout; the layout is learnt
    from the first payload and then all payloads are read as one numpy structured array (after
    checking every item header).  Payloads of another layout fall back to :func:`decode_mtdata2`.
    :meth:`decode` returns field name → (N, components) float64 (NaN where a sensor lacks it).
    """

    def __init__(self) -> None:
        self._key: bytes | None = None
        self._dtype: np.dtype | None = None
        self._hdr_pos: np.ndarray | None = None
        self._hdr_val: np.ndarray | None = None
        self._fields: list[tuple[str, str, int, int]] = []  # (name, column, precision, components)

    def _learn(self, payload: bytes) -> None:
        cols, hdr_pos, fields = [], [], []
        off = 0
        for k, item in enumerate(decode_mtdata2(payload)):
            size = payload[off + 2]
            hdr_pos += [off, off + 1, off + 2]
            cols.append((f"h{k}", "V3"))
            spec, prec = item.spec, item.precision
            name = f"f{k}"
            if spec.kind == "float":
                n = len(spec.labels)
                if prec == PREC_FP1632:
                    cols.append((name, np.dtype([("frac", ">u4"), ("int", ">i2")]), (n,)))
                else:
                    cols.append((name, {PREC_FLOAT32: ">f4", PREC_FP1220: ">i4", PREC_FLOAT64: ">f8"}[prec], (n,)))
                fields.append((spec.name, name, prec, n))
            elif spec.kind == "uint" and size in (1, 2, 4):
                cols.append((name, {1: "u1", 2: ">u2", 4: ">u4"}[size]))
                fields.append((spec.name, name, -1, 1))
            else:
                cols.append((name, f"V{size}"))
            off += 3 + size
        self._dtype = np.dtype(cols)
        self._hdr_pos = np.array(hdr_pos, dtype=np.int64)
        self._hdr_val = np.frombuffer(payload, np.uint8)[self._hdr_pos]
        self._fields = fields
        self._key = payload[:3]

    def decode(self, payloads: Sequence[bytes]) -> dict[str, np.ndarray]:
        if not payloads:
            return {}
        if self._dtype is None or len(payloads[0]) != self._dtype.itemsize:
            self._learn(payloads[0])
        size = self._dtype.itemsize
        if all(len(p) == size for p in payloads):
            raw = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), size)
            if np.array_equal(raw[:, self._hdr_pos], np.broadcast_to(self._hdr_val, (len(payloads), len(self._hdr_pos)))):
                rec = raw.view(self._dtype).reshape(len(payloads))
                out = {}
                for name, col, prec, n in self._fields:
                    v = rec[col]
                    if prec == PREC_FP1632:
                        out[name] = v["int"] + v["frac"] / 4294967296.0
                    elif prec == PREC_FP1220:
                        out[name] = v / 1048576.0
                    else:
                        out[name] = v.astype(np.float64).reshape(len(payloads), n)
                return out
        return self._slow(payloads)

    @staticmethod
    def _slow(payloads: Sequence[bytes]) -> dict[str, np.ndarray]:
        items = [decode_mtdata2(p) for p in payloads]
        out: dict[str, np.ndarray] = {}
        for i, its in enumerate(items):
            for it in its:
                if it.spec.kind in ("float", "uint"):
                    v = np.atleast_1d(np.asarray(it.value, dtype=np.float64))
                    arr = out.setdefault(it.spec.name, np.full((len(payloads), len(v)), np.nan))
                    arr[i] = v
        return out
