"""Decoding NatNet packets of bitstreams 2.5 to 4.2; every malformed input → DecodeError.

Every read is bounds-checked against the payload length the header declares; counts are checked
against the bytes left before anything is allocated.  Fixed-size records (rigid bodies, labelled
markers, marker positions) are read with ``numpy.frombuffer`` on packed structured dtypes, so a
frame costs a fixed number of calls whatever its marker count.  Arrays in the result may be
read-only views into the packet.
"""

from __future__ import annotations

import struct

import numpy as np

from coach_live.errors import DecodeError

from .messages import *  # noqa: F403 - the message vocabulary
from .messages import (_D, _F, _F3, _F4, _H, _I, _II, _INFO3, _MARKER_23, _MARKER_26, _Q, _QQ,
                       _RB_LEGACY_HEAD, _SUFFIX3, _SUFFIX41, _TC, _VEC3, _VER, _h)


def _empty(dtype: np.dtype | str, shape: tuple[int, ...]) -> np.ndarray:
    """A read-only empty array (shared by every frame that has nothing in that block)."""
    a = np.zeros(shape, dtype)
    a.flags.writeable = False
    return a


# Blocks a frame usually streams empty (a marker-only stream has no rigid bodies, no unlabelled
# markers) share one read-only empty array each instead of a ``frombuffer`` per frame.
_NO_POINTS = _empty(_VEC3, (0, 3))
_NO_RIGID_BODIES = _empty(RIGID_BODY_DTYPE, (0,))

_DECODE_ERRORS = (struct.error, ValueError, IndexError, UnicodeDecodeError, OverflowError,
                  MemoryError, TypeError)


class _Buf:
    """A bounded cursor over one payload; every read checks the remaining length."""

    __slots__ = ("data", "off", "end")

    def __init__(self, data: bytes, off: int, end: int) -> None:
        self.data, self.off, self.end = data, off, end

    def need(self, n: int) -> int:
        off = self.off
        if n < 0 or off + n > self.end:
            raise DecodeError(f"NatNet packet truncated: need {n} bytes at offset {off - 4}, "
                              f"{self.end - off} left")
        self.off = off + n
        return off

    def unpack(self, st: struct.Struct) -> tuple:
        return st.unpack_from(self.data, self.need(st.size))

    def i32(self) -> int:
        return _I.unpack_from(self.data, self.need(4))[0]

    def count(self, record_size: int, what: str, skip: int = 0) -> int:
        """A block's record count, checked against the bytes left, then ``skip`` bytes (the
        4.1+ size field of a frame's blocks): one call per block of a frame."""
        n = _I.unpack_from(self.data, self.need(4))[0]
        left = self.end - self.off
        if n < 0 or n * record_size > left:
            raise DecodeError(f"NatNet {what} count {n} does not fit the {left} bytes left in the packet")
        if skip:
            self.need(skip)
        return n

    def points(self, n: int) -> np.ndarray:
        """``n`` packed float32 xyz triples, after a :meth:`count` of 12-byte records bounded them."""
        if not n:
            return _NO_POINTS
        off = self.off
        self.off = off + 12 * n
        return np.frombuffer(self.data, dtype=_VEC3, count=3 * n, offset=off).reshape(n, 3)

    def array(self, dtype: np.dtype, n: int) -> np.ndarray:
        off = self.need(dtype.itemsize * n)
        return np.frombuffer(self.data, dtype=dtype, count=n, offset=off)

    def cstr(self, limit: int | None = None) -> str:
        stop = self.end if limit is None else min(self.end, self.off + limit)
        i = self.data.find(b"\0", self.off, stop)
        if i < 0:
            if limit is not None and stop - self.off == limit:
                i = stop            # a full fixed-size field without NUL
            else:
                raise DecodeError(f"NatNet string at offset {self.off - 4} has no terminating NUL")
        s = self.data[self.off:i].decode("utf-8", errors="replace")
        self.off = i + 1 if limit is None else self.off + limit
        if self.off > self.end:
            raise DecodeError("NatNet fixed-size string runs past the packet end")
        return s


def _decode_rigid_bodies(b: _Buf, n: int, version: Version
                         ) -> tuple[np.ndarray, list[RigidBodyMarkers] | None]:
    if version >= (3, 0):
        return (b.array(RIGID_BODY_DTYPE, n) if n else _NO_RIGID_BODIES), None
    out = np.zeros(n, RIGID_BODY_DTYPE)
    markers: list[RigidBodyMarkers] = []
    for k in range(n):
        head = b.array(_RB_LEGACY_HEAD, 1)[0]
        out["id"][k], out["pos"][k], out["rot"][k] = head["id"], head["pos"], head["rot"]
        nm = b.count(12, "rigid-body marker")
        pos = b.points(nm)
        ids = sizes = None
        if version >= (2, 0):
            ids = b.array(np.dtype("<i4"), nm)
            sizes = b.array(np.dtype("<f4"), nm)
            out["error"][k] = _F.unpack_from(b.data, b.need(4))[0]
        if version >= (2, 6):
            out["params"][k] = _h.unpack_from(b.data, b.need(2))[0]
        markers.append(RigidBodyMarkers(pos, ids, sizes))
    return out, markers


def _decode_labeled(b: _Buf, n: int, version: Version) -> np.ndarray:
    if version >= (3, 0):
        return b.array(MARKER_DTYPE, n)
    src = b.array(_MARKER_26 if version >= (2, 6) else _MARKER_23, n)
    out = np.zeros(n, MARKER_DTYPE)
    for name in src.dtype.names:
        out[name] = src[name]
    return out


def _decode_analog(b: _Buf, what: str, skip: int) -> list[AnalogData]:
    """Force plates or devices: decoded in full so that the frame can be re-encoded."""
    f4 = np.dtype("<f4")
    out = []
    for _ in range(b.count(8, what, skip)):
        ident = b.i32()
        nch = b.count(4, f"{what} channel")
        out.append(AnalogData(ident, [b.array(f4, b.count(4, f"{what} sample")) for _ in range(nch)]))
    return out


def decode_frame(b: _Buf, version: Version) -> FrameOfData:
    """FRAMEOFDATA payload (cursor after the 4-byte header).

    This runs for every frame received, right after the datagram wakes the driver, so it keeps
    its calls few: each block's count is read, checked and its size field skipped in one call;
    fixed-size records are one ``frombuffer`` (the count check has already bounded them); from
    bitstream 3.0 the fixed suffix is one ``unpack``; the frame is built once at the end, so
    none of its default (empty) arrays is made only to be replaced.
    """
    skip = 4 if version >= (4, 1) else 0
    kw: dict = {"frame_number": b.i32()}
    marker_sets = []
    for _ in range(b.count(5, "marker set", skip)):
        name = b.cstr()
        marker_sets.append((name, b.points(b.count(12, "marker-set marker"))))
    kw["marker_sets"] = marker_sets
    kw["unlabeled"] = b.points(b.count(12, "unlabeled marker", skip))
    kw["rigid_bodies"], kw["rigid_body_markers"] = _decode_rigid_bodies(
        b, b.count(32, "rigid body", skip), version)
    skeletons = []
    if version >= (2, 1):
        for _ in range(b.count(8, "skeleton", skip)):
            sid = b.i32()
            rbs, rbm = _decode_rigid_bodies(b, b.count(32, "skeleton rigid body"), version)
            skeletons.append(SkeletonData(sid, rbs, rbm))
    kw["skeletons"] = skeletons
    assets = []
    if version >= (4, 1):
        for _ in range(b.count(12, "asset", skip)):
            aid = b.i32()
            rbs = b.array(RIGID_BODY_DTYPE, b.count(RIGID_BODY_DTYPE.itemsize, "asset rigid body"))
            markers = b.array(MARKER_DTYPE, b.count(MARKER_DTYPE.itemsize, "asset marker"))
            assets.append(AssetData(aid, rbs, markers))
    kw["assets"] = assets
    if version >= (2, 3):
        kw["labeled"] = _decode_labeled(b, b.count(20, "labeled marker", skip), version)
    kw["force_plates"] = _decode_analog(b, "force plate", skip) if version >= (2, 9) else []
    kw["devices"] = _decode_analog(b, "device", skip) if version >= (2, 11) else []
    if version >= (4, 1):
        (kw["timecode"], kw["timecode_sub"], kw["timestamp"], kw["stamp_camera_mid_exposure"],
         kw["stamp_data_received"], kw["stamp_transmit"], kw["precision_secs"], kw["precision_frac"],
         kw["params"]) = b.unpack(_SUFFIX41)
    elif version >= (3, 0):
        (kw["timecode"], kw["timecode_sub"], kw["timestamp"], kw["stamp_camera_mid_exposure"],
         kw["stamp_data_received"], kw["stamp_transmit"], kw["params"]) = b.unpack(_SUFFIX3)
    else:
        kw["latency"] = _F.unpack_from(b.data, b.need(4))[0]
        kw["timecode"], kw["timecode_sub"] = b.unpack(_TC)
        if version >= (2, 7):
            kw["timestamp"] = _D.unpack_from(b.data, b.need(8))[0]
        elif version >= (2, 6):
            kw["timestamp"] = _F.unpack_from(b.data, b.need(4))[0]
        if version >= (2, 6):
            kw["params"] = _h.unpack_from(b.data, b.need(2))[0]
    left = b.end - b.off
    if left >= 4:
        b.need(4)                        # end-of-data tag
        left -= 4
    kw["trailing"] = left
    return FrameOfData(**kw)


def _decode_versions(b: _Buf) -> tuple[tuple[int, int, int, int], tuple[int, int, int, int]]:
    return b.unpack(_VER), b.unpack(_VER)


def decode_serverinfo(b: _Buf) -> ServerInfo:
    name = b.cstr(256)
    app, nn = _decode_versions(b)
    info = ServerInfo(app_name=name, app_version=app, natnet_version=nn)
    if b.end - b.off >= _INFO3.size:
        clock, port, mc, g0, g1, g2, g3 = b.unpack(_INFO3)
        info.clock_hz, info.data_port, info.multicast = clock, port, bool(mc)
        info.multicast_group = f"{g0}.{g1}.{g2}.{g3}"
    return info


def decode_sender(b: _Buf) -> Sender:
    raw = b.data[b.off:b.end]
    s = Sender(raw=raw)
    if not raw:
        return s
    s.name = b.cstr(min(256, b.end - b.off))
    if b.end - b.off >= 8:
        s.app_version, s.natnet_version = _decode_versions(b)
    return s


def _decode_rb_description(b: _Buf, version: Version) -> RigidBodyDescription:
    name = b.cstr() if version >= (2, 0) else ""
    rid, parent = b.unpack(_II)
    d = RigidBodyDescription(name=name, id=rid, parent_id=parent, offset=b.unpack(_F3))
    if version >= (4, 2):
        d.orientation = b.unpack(_F4)
    if version >= (3, 0):
        nm = b.count(16, "rigid-body description marker")
        d.marker_offsets = b.array(_VEC3, 3 * nm).reshape(nm, 3)
        d.marker_labels = b.array(np.dtype("<i4"), nm)
        if version >= (4, 0):
            d.marker_names = [b.cstr() for _ in range(nm)]
    return d


def _decode_description(b: _Buf, kind: int, version: Version) -> Description:
    if kind == 0:
        name = b.cstr()
        n = b.count(1, "marker-set description marker")
        return MarkerSetDescription(name, [b.cstr() for _ in range(n)])
    if kind == 1:
        return _decode_rb_description(b, version)
    if kind == 2:
        name = b.cstr()
        sid = b.i32()
        n = b.count(21, "skeleton description rigid body")
        return SkeletonDescription(name, sid, [_decode_rb_description(b, version) for _ in range(n)])
    if kind == 3:
        pid = b.i32()
        serial = b.cstr()
        width, length = b.unpack(struct.Struct("<ff"))
        origin = b.unpack(_F3)
        cal = b.array(np.dtype("<f4"), 144)
        corners = b.array(np.dtype("<f4"), 12)
        ptype, ctype = b.unpack(_II)
        n = b.count(1, "force-plate channel")
        return ForcePlateDescription(pid, serial, width, length, origin, cal, corners, ptype, ctype,
                                     [b.cstr() for _ in range(n)])
    if kind == 4:
        did = b.i32()
        name, serial = b.cstr(), b.cstr()
        dtype_, ctype = b.unpack(_II)
        n = b.count(1, "device channel")
        return DeviceDescription(did, name, serial, dtype_, ctype, [b.cstr() for _ in range(n)])
    if kind == 5:
        name = b.cstr()
        return CameraDescription(name, b.unpack(_F3), b.unpack(_F4))
    if kind == 6:
        name = b.cstr()
        atype, aid = b.unpack(_II)
        n = b.count(21, "asset rigid body")
        rbs = [_decode_rb_description(b, version) for _ in range(n)]
        n = b.count(23, "asset marker")
        mks = []
        for _ in range(n):
            mname = b.cstr()
            mid = b.i32()
            pos = b.unpack(_F3)
            size = _F.unpack_from(b.data, b.need(4))[0]
            mks.append(AssetMarkerDescription(mname, mid, pos, size, _h.unpack_from(b.data, b.need(2))[0]))
        return AssetDescription(name, atype, aid, rbs, mks)
    raise DecodeError(f"NatNet MODELDEF has unknown dataset type {kind}; the server may speak a newer "
                      "NatNet: ask for a supported bitstream with --bitstream")


def decode_modeldef(b: _Buf, version: Version) -> ModelDef:
    n = b.count(4, "model description")
    out = ModelDef()
    for _ in range(n):
        kind = b.i32()
        if version >= (4, 1):
            size = b.i32()
            start = b.off
            if size < 0 or start + size > b.end:
                raise DecodeError(f"NatNet MODELDEF dataset size {size} runs past the packet end")
            out.descriptions.append(_decode_description(b, kind, version))
            b.off = start + size         # trust the declared size (skips fields we do not know)
        else:
            out.descriptions.append(_decode_description(b, kind, version))
    return out


def header(data: bytes) -> tuple[int, int]:
    """``(message id, payload end)`` of a packet, checking the declared length fits."""
    if len(data) < 4:
        raise DecodeError(f"NatNet packet of {len(data)} bytes is shorter than its 4-byte header")
    msg_id, n = _H.unpack_from(data, 0)
    if 4 + n > len(data):
        raise DecodeError(f"NatNet packet declares {n} payload bytes but carries {len(data) - 4}")
    return msg_id, 4 + n


def decode(data: bytes, version: Version = (3, 0)) -> Message:
    """Decode one packet; raise :class:`DecodeError` for anything malformed.

    ``version`` selects the FRAMEOFDATA/MODELDEF layout (the server's bitstream).  Bytes past the
    declared payload length are ignored (natnetsdk appends one to its KEEPALIVE).
    """
    try:
        data = bytes(data)
        msg_id, end = header(data)
        b = _Buf(data, 4, end)
        if msg_id == FRAMEOFDATA:
            body: object = decode_frame(b, version)
        elif msg_id == MODELDEF:
            body = decode_modeldef(b, version)
        elif msg_id == SERVERINFO:
            body = decode_serverinfo(b)
        elif msg_id in (CONNECT, DISCOVERY):
            body = decode_sender(b)
        elif msg_id in (REQUEST, MESSAGESTRING):
            body = b.cstr() if end > 4 else ""
        elif msg_id == RESPONSE:
            body = b.i32() if end - 4 == 4 else (b.cstr() if end > 4 else "")
        elif msg_id == ECHOREQUEST:
            body = b.unpack(_Q)[0]
        elif msg_id == ECHORESPONSE:
            body = EchoResponse(*b.unpack(_QQ))
        elif msg_id in (REQUEST_MODELDEF, REQUEST_FRAMEOFDATA, KEEPALIVE, DISCONNECT,
                        DISCONNECTBYTIMEOUT, UNRECOGNIZED_REQUEST):
            body = None
        else:
            raise DecodeError(f"unknown NatNet message id {msg_id}; is the sender a NatNet server (Motive)?")
        return Message(msg_id, body)
    except DecodeError:
        raise
    except _DECODE_ERRORS as exc:
        raise DecodeError(f"malformed NatNet packet: {exc}") from None


def parse_version(text: str) -> Version:
    """``"4.1"`` → ``(4, 1)``; raise :class:`DecodeError` for what this codec cannot speak."""
    try:
        parts = [int(p) for p in text.strip().split(".")]
        v = (parts[0], parts[1] if len(parts) > 1 else 0)
    except (ValueError, IndexError):
        raise DecodeError(f"bad NatNet version {text!r}; write it as MAJOR.MINOR, e.g. 3.1") from None
    if v not in SUPPORTED_VERSIONS:
        raise DecodeError(f"NatNet bitstream {text} is not supported; use one of "
                          + ", ".join(f"{a}.{b}" for a, b in SUPPORTED_VERSIONS))
    return v
