"""NatNet message ids, flags, packed record layouts and the decoded message types.

The shared vocabulary of :mod:`.decode` and :mod:`.encode` (``../shared/reference/protocols.md``
§1).  A *version* is a ``(major, minor)`` tuple: the bitstream the server speaks (SERVERINFO's
NatNet version, or what a ``Bitstream,X.Y`` command selected).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Union

import numpy as np

Version = tuple[int, int]

# Message ids (protocols.md §1.2).
CONNECT, SERVERINFO, REQUEST, RESPONSE = 0, 1, 2, 3
REQUEST_MODELDEF, MODELDEF, REQUEST_FRAMEOFDATA, FRAMEOFDATA = 4, 5, 6, 7
MESSAGESTRING, DISCONNECT, KEEPALIVE, DISCONNECTBYTIMEOUT = 8, 9, 10, 11
ECHOREQUEST, ECHORESPONSE, DISCOVERY, UNRECOGNIZED_REQUEST = 12, 13, 14, 100

#: Every message id this codec knows.
KNOWN_IDS = frozenset({CONNECT, SERVERINFO, REQUEST, RESPONSE, REQUEST_MODELDEF, MODELDEF,
                       REQUEST_FRAMEOFDATA, FRAMEOFDATA, MESSAGESTRING, DISCONNECT, KEEPALIVE,
                       DISCONNECTBYTIMEOUT, ECHOREQUEST, ECHORESPONSE, DISCOVERY, UNRECOGNIZED_REQUEST})

#: Frame-suffix parameter bits.
FRAME_RECORDING, FRAME_MODELS_CHANGED, FRAME_LIVE = 0x01, 0x02, 0x04
#: Labelled-marker parameter bits.
MARKER_OCCLUDED, MARKER_PC_SOLVED, MARKER_MODEL_SOLVED = 0x01, 0x02, 0x04
MARKER_HAS_MODEL, MARKER_UNLABELED, MARKER_ACTIVE = 0x08, 0x10, 0x20

#: Bitstreams this codec reads and writes.
SUPPORTED_VERSIONS: tuple[Version, ...] = ((2, 5), (2, 6), (2, 7), (2, 8), (2, 9), (2, 10), (2, 11),
                                          (3, 0), (3, 1), (4, 0), (4, 1), (4, 2))

#: Packed records (numpy structured dtypes carry no padding unless asked to).
RIGID_BODY_DTYPE = np.dtype([("id", "<i4"), ("pos", "<f4", (3,)), ("rot", "<f4", (4,)),
                             ("error", "<f4"), ("params", "<i2")])                      # 38 bytes
MARKER_DTYPE = np.dtype([("id", "<i4"), ("pos", "<f4", (3,)), ("size", "<f4"),
                         ("params", "<i2"), ("residual", "<f4")])                       # 26 bytes
_MARKER_26 = np.dtype([("id", "<i4"), ("pos", "<f4", (3,)), ("size", "<f4"), ("params", "<i2")])
_MARKER_23 = np.dtype([("id", "<i4"), ("pos", "<f4", (3,)), ("size", "<f4")])
_RB_LEGACY_HEAD = np.dtype([("id", "<i4"), ("pos", "<f4", (3,)), ("rot", "<f4", (4,))])
_VEC3 = np.dtype("<f4")

_H = struct.Struct("<HH")
_I = struct.Struct("<i")
_II = struct.Struct("<ii")
_F = struct.Struct("<f")
_D = struct.Struct("<d")
_Q = struct.Struct("<Q")
_QQ = struct.Struct("<QQ")
_h = struct.Struct("<h")
_TC = struct.Struct("<II")
_SUFFIX3 = struct.Struct("<IIdQQQh")
_SUFFIX41 = struct.Struct("<IIdQQQIIh")
_VER = struct.Struct("<4B")
_INFO3 = struct.Struct("<QHB4B")
_F3 = struct.Struct("<3f")
_F4 = struct.Struct("<4f")


# --------------------------------------------------------------------------- data classes


@dataclass
class RigidBodyMarkers:
    """Per-rigid-body marker list of bitstreams before 3.0 (later it lives in MODELDEF)."""

    pos: np.ndarray                      # (n, 3) float32
    ids: np.ndarray | None = None        # (n,) int32, from 2.0
    sizes: np.ndarray | None = None      # (n,) float32, from 2.0


@dataclass
class SkeletonData:
    id: int
    rigid_bodies: np.ndarray             # RIGID_BODY_DTYPE; ids are skeleton_id << 16 | bone id
    rigid_body_markers: list[RigidBodyMarkers] | None = None


@dataclass
class AssetData:
    id: int
    rigid_bodies: np.ndarray             # RIGID_BODY_DTYPE
    markers: np.ndarray                  # MARKER_DTYPE


@dataclass
class AnalogData:
    """A force plate or device: one float32 array per channel (several samples per frame)."""

    id: int
    channels: list[np.ndarray]


@dataclass
class FrameOfData:
    """One FRAMEOFDATA message.  Arrays may be read-only views into the packet."""

    frame_number: int
    marker_sets: list[tuple[str, np.ndarray]] = field(default_factory=list)
    unlabeled: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    rigid_bodies: np.ndarray = field(default_factory=lambda: np.zeros(0, RIGID_BODY_DTYPE))
    rigid_body_markers: list[RigidBodyMarkers] | None = None
    skeletons: list[SkeletonData] = field(default_factory=list)
    assets: list[AssetData] = field(default_factory=list)
    labeled: np.ndarray = field(default_factory=lambda: np.zeros(0, MARKER_DTYPE))
    force_plates: list[AnalogData] = field(default_factory=list)
    devices: list[AnalogData] = field(default_factory=list)
    latency: float = 0.0                 # before 3.0 only
    timecode: int = 0
    timecode_sub: int = 0
    timestamp: float = 0.0               # seconds (float32 before 2.7; absent before 2.6)
    stamp_camera_mid_exposure: int = 0   # high-resolution clock ticks, from 3.0
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_secs: int = 0              # PTP time, from 4.1 (0 without PTP)
    precision_frac: int = 0
    params: int = 0
    trailing: int = 0                    # bytes left after the end-of-data tag (0 when well formed)

    @property
    def models_changed(self) -> bool:
        return bool(self.params & FRAME_MODELS_CHANGED)

    @property
    def is_recording(self) -> bool:
        return bool(self.params & FRAME_RECORDING)


@dataclass
class ServerInfo:
    app_name: str = "Motive"
    app_version: tuple[int, int, int, int] = (2, 1, 0, 0)
    natnet_version: tuple[int, int, int, int] = (3, 1, 0, 0)
    clock_hz: int | None = None          # from 3.0
    data_port: int = 1511
    multicast: bool = False
    multicast_group: str = "239.255.42.99"

    @property
    def version(self) -> Version:
        return (self.natnet_version[0], self.natnet_version[1])


@dataclass
class Sender:
    """CONNECT and DISCOVERY payloads: who is asking (all fields optional: clients vary)."""

    name: str = ""
    app_version: tuple[int, int, int, int] | None = None
    natnet_version: tuple[int, int, int, int] | None = None
    raw: bytes = b""


@dataclass
class MarkerSetDescription:
    name: str
    markers: list[str]


@dataclass
class RigidBodyDescription:
    name: str
    id: int
    parent_id: int = -1
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] | None = None   # 4.2
    marker_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    marker_labels: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    marker_names: list[str] | None = None                             # 4.0


@dataclass
class SkeletonDescription:
    name: str
    id: int
    rigid_bodies: list[RigidBodyDescription]


@dataclass
class ForcePlateDescription:
    id: int
    serial: str
    width: float
    length: float
    origin: tuple[float, float, float]
    calibration: np.ndarray              # (144,) float32 (12 x 12)
    corners: np.ndarray                  # (12,) float32 (4 x 3)
    plate_type: int
    channel_data_type: int
    channels: list[str]


@dataclass
class DeviceDescription:
    id: int
    name: str
    serial: str
    device_type: int
    channel_data_type: int
    channels: list[str]


@dataclass
class CameraDescription:
    name: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


@dataclass
class AssetMarkerDescription:
    name: str
    id: int
    position: tuple[float, float, float]
    size: float
    params: int


@dataclass
class AssetDescription:
    name: str
    asset_type: int
    id: int
    rigid_bodies: list[RigidBodyDescription]
    markers: list[AssetMarkerDescription]


Description = Union[MarkerSetDescription, RigidBodyDescription, SkeletonDescription,
                    ForcePlateDescription, DeviceDescription, CameraDescription, AssetDescription]
_DESC_TYPES: dict[type, int] = {MarkerSetDescription: 0, RigidBodyDescription: 1, SkeletonDescription: 2,
                                ForcePlateDescription: 3, DeviceDescription: 4, CameraDescription: 5,
                                AssetDescription: 6}


@dataclass
class ModelDef:
    descriptions: list[Description] = field(default_factory=list)

    def of(self, kind: type) -> list:
        return [d for d in self.descriptions if isinstance(d, kind)]


@dataclass
class EchoResponse:
    request: int
    received: int


@dataclass
class Message:
    """A decoded packet: ``body`` depends on ``msg_id`` (FrameOfData, ServerInfo, ModelDef, ...)."""

    msg_id: int
    body: object
