"""Encoding NatNet packets of bitstreams 2.5 to 4.2 (the simulator's side of the codec).

Writes the same packed arrays the decoder reads back with ``tobytes``; a decoded Motive packet
re-encodes byte for byte.
"""

from __future__ import annotations

import struct

import numpy as np

from coach_live.errors import DecodeError

from .messages import *  # noqa: F403 - the message vocabulary
from .messages import (_DESC_TYPES, _D, _F, _F3, _F4, _H, _I, _II, _INFO3, _MARKER_23,
                       _MARKER_26, _Q, _QQ, _RB_LEGACY_HEAD, _SUFFIX3, _SUFFIX41, _TC, _VER, _h)


def packet(msg_id: int, payload: bytes = b"") -> bytes:
    """Header + payload."""
    if len(payload) > 0xFFFF:
        raise DecodeError(f"NatNet payload of {len(payload)} bytes exceeds the 65535-byte limit")
    return _H.pack(msg_id, len(payload)) + payload


def _cstr(s: str) -> bytes:
    return s.encode("utf-8") + b"\0"


def _sized(version: Version, count: int, body: bytes) -> bytes:
    if version >= (4, 1):
        return _II.pack(count, len(body)) + body
    return _I.pack(count) + body


def _as(arr: np.ndarray, dtype: np.dtype) -> np.ndarray:
    if arr.dtype == dtype:
        return arr
    out = np.zeros(len(arr), dtype)
    for name in dtype.names:
        out[name] = arr[name]
    return out


def _encode_rigid_bodies(rbs: np.ndarray, markers: list[RigidBodyMarkers] | None,
                         version: Version) -> bytes:
    rbs = np.asarray(rbs)
    if version >= (3, 0):
        return _as(rbs, RIGID_BODY_DTYPE).tobytes()
    parts = []
    for k in range(len(rbs)):
        parts.append(_as(rbs[k:k + 1], _RB_LEGACY_HEAD).tobytes())
        m = markers[k] if markers is not None and k < len(markers) else RigidBodyMarkers(
            np.zeros((0, 3), np.float32))
        nm = len(m.pos)
        parts.append(_I.pack(nm) + np.asarray(m.pos, "<f4").tobytes())
        if version >= (2, 0):
            ids = m.ids if m.ids is not None else np.zeros(nm, np.int32)
            sizes = m.sizes if m.sizes is not None else np.zeros(nm, np.float32)
            parts.append(np.asarray(ids, "<i4").tobytes() + np.asarray(sizes, "<f4").tobytes())
            parts.append(_F.pack(float(rbs["error"][k])))
        if version >= (2, 6):
            parts.append(_h.pack(int(rbs["params"][k])))
    return b"".join(parts)


def _encode_analog(items: list[AnalogData], version: Version) -> bytes:
    body = b"".join(_II.pack(a.id, len(a.channels))
                    + b"".join(_I.pack(len(c)) + np.asarray(c, "<f4").tobytes() for c in a.channels)
                    for a in items)
    return _sized(version, len(items), body)


def encode_frame(f: FrameOfData, version: Version = (3, 0)) -> bytes:
    """FRAMEOFDATA packet for ``version``."""
    v = version
    parts = [_I.pack(f.frame_number)]
    parts.append(_sized(v, len(f.marker_sets), b"".join(
        _cstr(name) + _I.pack(len(pos)) + np.asarray(pos, "<f4").tobytes() for name, pos in f.marker_sets)))
    parts.append(_sized(v, len(f.unlabeled), np.asarray(f.unlabeled, "<f4").tobytes()))
    parts.append(_sized(v, len(f.rigid_bodies), _encode_rigid_bodies(f.rigid_bodies, f.rigid_body_markers, v)))
    if v >= (2, 1):
        parts.append(_sized(v, len(f.skeletons), b"".join(
            _II.pack(s.id, len(s.rigid_bodies)) + _encode_rigid_bodies(s.rigid_bodies, s.rigid_body_markers, v)
            for s in f.skeletons)))
    if v >= (4, 1):
        parts.append(_sized(v, len(f.assets), b"".join(
            _II.pack(a.id, len(a.rigid_bodies)) + _as(np.asarray(a.rigid_bodies), RIGID_BODY_DTYPE).tobytes()
            + _I.pack(len(a.markers)) + _as(np.asarray(a.markers), MARKER_DTYPE).tobytes()
            for a in f.assets)))
    if v >= (2, 3):
        lab = np.asarray(f.labeled)
        dt = MARKER_DTYPE if v >= (3, 0) else (_MARKER_26 if v >= (2, 6) else _MARKER_23)
        parts.append(_sized(v, len(lab), _as(lab, dt).tobytes()))
    if v >= (2, 9):
        parts.append(_encode_analog(f.force_plates, v))
    if v >= (2, 11):
        parts.append(_encode_analog(f.devices, v))
    if v < (3, 0):
        parts.append(_F.pack(f.latency))
    if v >= (4, 1):
        parts.append(_SUFFIX41.pack(f.timecode, f.timecode_sub, f.timestamp, f.stamp_camera_mid_exposure,
                                    f.stamp_data_received, f.stamp_transmit, f.precision_secs,
                                    f.precision_frac, f.params))
    elif v >= (3, 0):
        parts.append(_SUFFIX3.pack(f.timecode, f.timecode_sub, f.timestamp, f.stamp_camera_mid_exposure,
                                   f.stamp_data_received, f.stamp_transmit, f.params))
    else:
        parts.append(_TC.pack(f.timecode, f.timecode_sub))
        if v >= (2, 7):
            parts.append(_D.pack(f.timestamp))
        elif v >= (2, 6):
            parts.append(_F.pack(f.timestamp))
        if v >= (2, 6):
            parts.append(_h.pack(f.params))
    parts.append(_I.pack(0))             # end-of-data tag
    return packet(FRAMEOFDATA, b"".join(parts))


def _ver4(v: tuple[int, ...]) -> bytes:
    return _VER.pack(*(tuple(v) + (0, 0, 0, 0))[:4])


def encode_serverinfo(info: ServerInfo) -> bytes:
    """SERVERINFO: 264 bytes before 3.0, 279 from 3.0 (clock, data port, multicast group)."""
    name = info.app_name.encode("utf-8")[:255].ljust(256, b"\0")
    payload = name + _ver4(info.app_version) + _ver4(info.natnet_version)
    if info.natnet_version[0] >= 3:
        group = [int(x) for x in info.multicast_group.split(".")]
        payload += _INFO3.pack(int(info.clock_hz or 0), info.data_port, int(info.multicast), *group)
    return packet(SERVERINFO, payload)


def encode_sender(msg_id: int, sender: Sender) -> bytes:
    """CONNECT / DISCOVERY in NatNetLib's own 264-byte form."""
    name = sender.name.encode("utf-8")[:255].ljust(256, b"\0")
    return packet(msg_id, name + _ver4(sender.app_version or (0, 0, 0, 0))
                  + _ver4(sender.natnet_version or (0, 0, 0, 0)))


def _encode_rb_description(d: RigidBodyDescription, v: Version) -> bytes:
    out = (_cstr(d.name) if v >= (2, 0) else b"") + _II.pack(d.id, d.parent_id) + _F3.pack(*d.offset)
    if v >= (4, 2):
        out += _F4.pack(*(d.orientation or (0.0, 0.0, 0.0, 1.0)))
    if v >= (3, 0):
        n = len(d.marker_offsets)
        labels = d.marker_labels if len(d.marker_labels) == n else np.zeros(n, np.int32)
        out += _I.pack(n) + np.asarray(d.marker_offsets, "<f4").tobytes() + np.asarray(labels, "<i4").tobytes()
        if v >= (4, 0):
            names = d.marker_names if d.marker_names and len(d.marker_names) == n else [""] * n
            out += b"".join(_cstr(s) for s in names)
    return out


def _encode_description(d: Description, v: Version) -> bytes:
    if isinstance(d, MarkerSetDescription):
        return _cstr(d.name) + _I.pack(len(d.markers)) + b"".join(_cstr(m) for m in d.markers)
    if isinstance(d, RigidBodyDescription):
        return _encode_rb_description(d, v)
    if isinstance(d, SkeletonDescription):
        return (_cstr(d.name) + _II.pack(d.id, len(d.rigid_bodies))
                + b"".join(_encode_rb_description(r, v) for r in d.rigid_bodies))
    if isinstance(d, ForcePlateDescription):
        return (_I.pack(d.id) + _cstr(d.serial) + struct.pack("<ff", d.width, d.length) + _F3.pack(*d.origin)
                + np.asarray(d.calibration, "<f4").reshape(144).tobytes()
                + np.asarray(d.corners, "<f4").reshape(12).tobytes()
                + _II.pack(d.plate_type, d.channel_data_type) + _I.pack(len(d.channels))
                + b"".join(_cstr(c) for c in d.channels))
    if isinstance(d, DeviceDescription):
        return (_I.pack(d.id) + _cstr(d.name) + _cstr(d.serial) + _II.pack(d.device_type, d.channel_data_type)
                + _I.pack(len(d.channels)) + b"".join(_cstr(c) for c in d.channels))
    if isinstance(d, CameraDescription):
        return _cstr(d.name) + _F3.pack(*d.position) + _F4.pack(*d.orientation)
    if isinstance(d, AssetDescription):
        return (_cstr(d.name) + _II.pack(d.asset_type, d.id) + _I.pack(len(d.rigid_bodies))
                + b"".join(_encode_rb_description(r, v) for r in d.rigid_bodies) + _I.pack(len(d.markers))
                + b"".join(_cstr(m.name) + _I.pack(m.id) + _F3.pack(*m.position) + _F.pack(m.size)
                           + _h.pack(m.params) for m in d.markers))
    raise TypeError(f"not a NatNet description: {type(d).__name__}")


def encode_modeldef(model: ModelDef, version: Version = (3, 0)) -> bytes:
    parts = [_I.pack(len(model.descriptions))]
    for d in model.descriptions:
        body = _encode_description(d, version)
        kind = _DESC_TYPES[type(d)]
        parts.append(_II.pack(kind, len(body)) + body if version >= (4, 1) else _I.pack(kind) + body)
    return packet(MODELDEF, b"".join(parts))


def encode_request(command: str) -> bytes:
    return packet(REQUEST, _cstr(command))


def encode_response(value: int | str) -> bytes:
    if isinstance(value, int):
        return packet(RESPONSE, _I.pack(value))
    return packet(RESPONSE, _cstr(value))


def encode_echo_request(stamp: int) -> bytes:
    return packet(ECHOREQUEST, _Q.pack(stamp))


def encode_echo_response(request: int, received: int) -> bytes:
    return packet(ECHORESPONSE, _QQ.pack(request, received))


def encode_empty(msg_id: int) -> bytes:
    """REQUEST_MODELDEF, KEEPALIVE, DISCONNECT, UNRECOGNIZED_REQUEST ... (no payload)."""
    return packet(msg_id)
