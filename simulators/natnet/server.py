"""A NatNet server that replays a recording the way Motive streams it, in unicast on loopback.

Contract (``protocols.md`` §1.7–1.8): every sender of CONNECT gets SERVERINFO *before* any frame
and only then becomes a frame destination; a KEEPALIVE from an unknown sender (a client that
outlived a server restart) is answered the same way; keep-alives are never rate-limited.
REQUEST_MODELDEF gets MODELDEF, ``Bitstream[,X.Y]`` queries or switches the bitstream, timeline
commands are acknowledged (this is a live stream: they change nothing), ECHOREQUEST gets
ECHORESPONSE with the server's clock.  Frames carry frame numbers, the recording's timestamps and
hi-res stamps of a simulated camera clock; faults (drop, duplicate, reorder, corrupt, jitter) can
be injected per packet and destination from a seeded generator.

What is streamed covers Motive's asset combinations: the recording's labelled markers (a marker
set), its joint centres as a skeleton's bone origins, or both; :meth:`NatNetServer.set_assets`
changes that mid-stream as a user adding or removing an asset in Motive does (frames then say
"models changed").  The server binds loopback only unless ``allow_remote`` is given: nothing
listens beyond the machine without a reason.
"""

from __future__ import annotations

import heapq
import itertools
import select
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from coach_live.errors import DecodeError
from coach_live.runtime.security import is_loopback_host
from drivers.natnet import protocol as P
from drivers.natnet.labels import BONE_JOINTS

from .recording import Recording

#: Parent of each Motive bone we stream (bone origins carry the joint centres, see BONE_JOINTS).
BONE_PARENTS: dict[str, str] = {
    "Hip": "", "Chest": "Hip", "Head": "Chest",
    "RUArm": "Chest", "RFArm": "RUArm", "RHand": "RFArm", "RFinger": "RHand",
    "LUArm": "Chest", "LFArm": "LUArm", "LHand": "LFArm", "LFinger": "LHand",
    "RThigh": "Hip", "RShin": "RThigh", "RFoot": "RShin", "RHeel": "RFoot", "RToe": "RFoot",
    "LThigh": "Hip", "LShin": "LThigh", "LFoot": "LShin", "LHeel": "LFoot", "LToe": "LFoot",
}

MARKER_SIZE = 0.014                    # m, a typical passive marker
MODEL_ID = 1                           # streaming id of the replayed marker set
SKELETON_ID = 2
DESTINATION_TIMEOUT_S = 10.0
SEND_BUFFER = 4 << 20                  # bytes; on loopback a slow reader's backlog counts here


@dataclass
class Faults:
    """Fractions of frame packets to drop / duplicate / reorder / corrupt, and jitter (ms)."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    jitter_ms: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder", "corrupt"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"--{name} {v} is not a fraction; give a value between 0 and 1")
        if self.jitter_ms < 0:
            raise ValueError(f"--jitter-ms {self.jitter_ms} is negative; give 0 or more")


@dataclass(frozen=True)
class _Assets:
    """One consistent snapshot of what is streamed (swapped whole, so frames never mix two)."""

    markers: bool
    skeleton: bool
    modeldef: P.ModelDef
    bone_cols: tuple[int, ...] = ()    # joint column streamed as bone 1, 2, ...


def check_loopback(host: str, allow_remote: bool) -> None:
    """Refuse a bind address beyond loopback (``0.0.0.0``, a LAN address, a host name) unless
    ``allow_remote``; the same rule as every other listener (``runtime.security.is_loopback_host``)."""
    if not allow_remote and not is_loopback_host(host):
        raise ValueError(f"--host {host or repr(host)} is not a loopback address; the simulator serves "
                         "127.0.0.1 unless you pass --allow-remote to serve the network")


@dataclass
class ServerStats:
    frames: int = 0                    # frames produced from the recording
    packets_sent: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    malformed_in: int = 0
    send_overflows: int = 0
    connects: int = 0
    commands: list[str] = field(default_factory=list)


class NatNetServer:
    """Replays ``recording`` to every connected client; run it with :meth:`start` or :meth:`serve`."""

    def __init__(self, recording: Recording, *, host: str = "127.0.0.1", command_port: int = 1510,
                 data_port: int = 1511, bitstream: P.Version = (3, 1), speed: float = 1.0,
                 loop: bool = False, skeleton: bool = False, markers: bool = True,
                 faults: Faults | None = None, clock_hz: int = 10_000_000,
                 pipeline_latency_s: float = 0.004, wait_for_client: bool = False,
                 allow_remote: bool = False) -> None:
        if speed <= 0:
            raise ValueError(f"--speed {speed} must be positive")
        check_loopback(host, allow_remote)
        self.recording = recording
        self.version = bitstream
        self.speed, self.loop = speed, loop
        self._ids = (MODEL_ID << 16) | np.arange(1, len(recording.labels) + 1, dtype=np.int32)
        self._points = np.ascontiguousarray(recording.points, dtype=np.float32)
        self._valid = np.asarray(recording.valid, dtype=bool)
        self._assets = self._prepare(markers, skeleton)
        self.faults = faults or Faults()
        self.clock_hz = clock_hz
        self.wait_for_client = wait_for_client
        self.latency_s = pipeline_latency_s
        self.stats = ServerStats()
        self._rng = np.random.default_rng(self.faults.seed)
        self._cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._cmd.bind((host, command_port))
            self._data.bind((host, data_port))
        except OSError as exc:
            self._cmd.close()
            self._data.close()
            raise OSError(f"cannot serve NatNet on {host}:{command_port}/{data_port}: {exc.strerror}; "
                          "is Motive or another simulator running? choose other ports with "
                          "--command-port/--data-port") from None
        for sock in (self._cmd, self._data):
            sock.setblocking(False)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        self.host = host
        self.command_port = self._cmd.getsockname()[1]
        self.data_port = self._data.getsockname()[1]
        self._clients: dict[tuple[str, int], float] = {}
        self._held: dict[tuple[str, int], bytes] = {}
        self._queue: list[tuple[float, int, bytes, tuple[str, int]]] = []
        self._tie = itertools.count()
        self._epoch_ns = time.monotonic_ns() - 60_000_000_000   # the camera clock runs before us
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_frame: bytes | None = None
        self._models_changed = False
        self.finished = threading.Event()

    # ------------------------------------------------------------------ content

    def _prepare(self, markers: bool, skeleton: bool) -> _Assets:
        """The MODELDEF and bone layout for streaming the markers, the skeleton or both."""
        rec = self.recording
        if not (markers or skeleton):
            raise ValueError("nothing to stream: serve the markers, the skeleton or both")
        if skeleton and rec.joints is None:
            raise ValueError("--skeleton needs joint centres: give a recording whose marker set is known")
        descs: list[P.Description] = [P.MarkerSetDescription(rec.set_name, list(rec.labels))] if markers else []
        if not skeleton:
            return _Assets(markers, False, P.ModelDef(descs))
        names = tuple(b for b, j in BONE_JOINTS.items() if j in rec.joints)
        rbs = []
        for k, bone in enumerate(names):
            parent = BONE_PARENTS[bone]
            pid = names.index(parent) + 1 if parent in names else -1
            rbs.append(P.RigidBodyDescription(name=bone, id=k + 1, parent_id=pid))
        descs.append(P.SkeletonDescription(rec.set_name + "_skeleton", SKELETON_ID, rbs))
        return _Assets(markers, True, P.ModelDef(descs), tuple(rec.joints.index(BONE_JOINTS[b]) for b in names))

    @property
    def modeldef(self) -> P.ModelDef:
        """The model definitions a REQUEST_MODELDEF is answered with."""
        return self._assets.modeldef

    def set_assets(self, *, markers: bool = True, skeleton: bool = False) -> None:
        """Stream the markers, the skeleton or both from the next frame on, as when an asset is
        added or removed in Motive; frames say "models changed" until a client asks again."""
        self._assets = self._prepare(markers, skeleton)
        self._models_changed = True

    def set_modeldef(self, model: P.ModelDef) -> None:
        """Replace the model definitions; frames say "models changed" until a client asks again."""
        a = self._assets
        self._assets = _Assets(a.markers, a.skeleton, model, a.bone_cols)
        self._models_changed = True

    def ticks(self, t_ns: int | None = None) -> int:
        """The simulated high-resolution clock (``clock_hz`` ticks since the server started)."""
        t = time.monotonic_ns() if t_ns is None else t_ns
        return max(0, t - self._epoch_ns) * self.clock_hz // 1_000_000_000

    def server_info(self) -> P.ServerInfo:
        return P.ServerInfo(app_name="Motive", app_version=(3, 1, 0, 0),
                            natnet_version=(self.version[0], self.version[1], 0, 0),
                            clock_hz=self.clock_hz, data_port=self.data_port, multicast=False)

    def frame(self, k: int, loop_index: int, due_ns: int) -> P.FrameOfData:
        """Frame ``k`` of the recording in its ``loop_index``-th repetition, due at ``due_ns``."""
        rec, assets = self.recording, self._assets
        t = float(rec.times[k] + loop_index * rec.loop_period)
        params = P.FRAME_LIVE | (P.FRAME_MODELS_CHANGED if self._models_changed else 0)
        f = P.FrameOfData(frame_number=1 + k + loop_index * len(rec.times), timestamp=t, params=params)
        if assets.markers:
            pts, ok = self._points[k], self._valid[k]
            lab = np.zeros(len(rec.labels), P.MARKER_DTYPE)
            lab["id"] = self._ids
            lab["pos"] = np.where(ok[:, None], pts, 0.0)
            lab["size"] = MARKER_SIZE
            lab["params"] = np.where(ok, P.MARKER_HAS_MODEL | P.MARKER_MODEL_SOLVED, P.MARKER_OCCLUDED)
            f.marker_sets, f.labeled = [(rec.set_name, lab["pos"].copy())], lab
        if assets.skeleton:
            cols = list(assets.bone_cols)
            rb = np.zeros(len(cols), P.RIGID_BODY_DTYPE)
            rb["id"] = (SKELETON_ID << 16) | np.arange(1, len(cols) + 1)
            jp = np.asarray(rec.joints_pos[k][cols], np.float32)
            jv = rec.joints_valid[k][cols]
            rb["pos"] = np.where(jv[:, None], jp, 0.0)
            rb["rot"][:, 3] = 1.0
            rb["params"] = jv.astype(np.int16)
            f.skeletons = [P.SkeletonData(SKELETON_ID, rb)]
        exposure = due_ns - int(self.latency_s * 1e9)
        f.stamp_camera_mid_exposure = self.ticks(exposure)
        f.stamp_data_received = self.ticks(exposure + int(self.latency_s * 0.5e9))
        f.stamp_transmit = self.ticks()
        return f

    # ------------------------------------------------------------------ network

    def _send_now(self, sock: socket.socket, pkt: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(pkt, addr)
            self.stats.packets_sent += 1
        except BlockingIOError:        # send buffer full (a client not reading): lose the packet
            self.stats.send_overflows += 1
        except OSError:                # the client went away (ICMP unreachable): forget it
            self._clients.pop(addr, None)

    def _enqueue(self, at: float, pkt: bytes, addr: tuple[str, int]) -> None:
        heapq.heappush(self._queue, (at, next(self._tie), pkt, addr))

    def _dispatch_frame(self, pkt: bytes) -> None:
        """Send one frame packet to every destination through the fault injector."""
        fl, rng, now = self.faults, self._rng, time.monotonic()
        for addr in list(self._clients):
            if fl.drop and rng.random() < fl.drop:
                self.stats.dropped += 1
                continue
            out = pkt
            if fl.corrupt and rng.random() < fl.corrupt:
                out = self._corrupt(pkt)
                self.stats.corrupted += 1
            copies = [out]
            if fl.duplicate and rng.random() < fl.duplicate:
                copies.append(out)
                self.stats.duplicated += 1
            if fl.reorder and addr not in self._held and rng.random() < fl.reorder:
                self._held[addr] = copies.pop(0)   # goes out after the next packet to this client
                self.stats.reordered += 1
            elif addr in self._held:
                copies.append(self._held.pop(addr))
            for c in copies:
                delay = rng.random() * fl.jitter_ms / 1000.0 if fl.jitter_ms else 0.0
                if delay or self._queue:
                    self._enqueue(now + delay, c, addr)
                else:
                    self._send_now(self._data, c, addr)

    def _corrupt(self, pkt: bytes) -> bytes:
        rng = self._rng
        b = bytearray(pkt)
        if rng.random() < 0.5:                          # truncate
            return bytes(b[: int(rng.integers(0, len(b)))])
        for i in rng.integers(0, len(b), size=int(rng.integers(1, 5))):
            b[int(i)] = int(rng.integers(0, 256))
        return bytes(b)

    def _reply(self, pkt: bytes, addr: tuple[str, int]) -> None:
        self._send_now(self._cmd, pkt, addr)

    def _welcome(self, addr: tuple[str, int]) -> None:
        self._reply(P.encode_serverinfo(self.server_info()), addr)
        self._clients[addr] = time.monotonic()
        self.stats.connects += 1

    def _command(self, text: str) -> int | str:
        self.stats.commands.append(text)
        name, _, arg = text.partition(",")
        if name == "Bitstream":
            if not arg:
                return f"Bitstream,{self.version[0]}.{self.version[1]}"
            try:
                self.version = P.parse_version(arg)
            except DecodeError:
                return 1
            return 0
        if name in ("TimelinePlay", "TimelineStop", "SetPlaybackCurrentFrame", "LiveMode",
                    "SetPlaybackLooping", "FrameRate", "UnitsToMillimeters"):
            return 0
        return -1

    def _handle(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            msg = P.decode(data, self.version)
        except DecodeError:
            if len(data) >= 4 and int.from_bytes(data[:2], "little") not in P.KNOWN_IDS:
                self._reply(P.encode_empty(P.UNRECOGNIZED_REQUEST), addr)   # as Motive does
            else:
                self.stats.malformed_in += 1
            return
        mid = msg.msg_id
        if mid == P.CONNECT:
            self._welcome(addr)
        elif mid == P.KEEPALIVE:
            if addr in self._clients:
                self._clients[addr] = time.monotonic()
            else:
                self._welcome(addr)
        elif mid == P.REQUEST_MODELDEF:
            self._models_changed = False
            self._reply(P.encode_modeldef(self.modeldef, self.version), addr)
        elif mid == P.REQUEST:
            self._reply(P.encode_response(self._command(str(msg.body))), addr)
        elif mid == P.ECHOREQUEST:
            self._reply(P.encode_echo_response(int(msg.body), self.ticks()), addr)
        elif mid == P.REQUEST_FRAMEOFDATA:
            if self._last_frame is not None:
                self._reply(self._last_frame, addr)
        elif mid == P.DISCONNECT:
            self._clients.pop(addr, None)
        elif mid == P.DISCOVERY:
            self._reply(P.encode_serverinfo(self.server_info()), addr)

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self._cmd.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:            # ICMP error from an earlier reply: ignore
                continue
            self._handle(data, addr)

    # ------------------------------------------------------------------ loop

    def serve(self, stop: threading.Event | None = None) -> None:
        """Stream until ``stop`` is set (or the recording ends without ``loop``)."""
        stop = stop or self._stop
        rec = self.recording
        n = len(rec.times)
        period_ns = [int((rec.times[k] - rec.times[0]) / self.speed * 1e9) for k in range(n)]
        loop_ns = int(rec.loop_period / self.speed * 1e9)
        start_ns: int | None = None if self.wait_for_client else time.monotonic_ns()
        k, rep = 0, 0
        try:
            while not stop.is_set():
                now_ns = time.monotonic_ns()
                if start_ns is None and self._clients:      # replay starts with the first client
                    start_ns = now_ns
                due_ns = start_ns + rep * loop_ns + period_ns[k] if k < n and start_ns is not None else None
                wake = [0.05]
                if due_ns is not None:
                    wake.append((due_ns - now_ns) / 1e9)
                if self._queue:
                    wake.append(self._queue[0][0] - time.monotonic())
                timeout = max(0.0, min(wake))
                r, _, _ = select.select([self._cmd], [], [], timeout)
                if r:
                    self._drain()
                now_ns = time.monotonic_ns()
                if due_ns is not None and now_ns >= due_ns:
                    self._expire()
                    pkt = P.encode_frame(self.frame(k, rep, due_ns), self.version)
                    self._last_frame = pkt
                    self.stats.frames += 1
                    self._dispatch_frame(pkt)
                    k += 1
                    if k >= n and self.loop:
                        k, rep = 0, rep + 1
                now = time.monotonic()
                while self._queue and self._queue[0][0] <= now:
                    _, _, pkt, addr = heapq.heappop(self._queue)
                    self._send_now(self._data, pkt, addr)
                if k >= n and not self.loop:
                    for addr, held in list(self._held.items()):   # release what reorder held back
                        self._enqueue(time.monotonic(), held, addr)
                    self._held.clear()
                    if not self._queue:
                        self.finished.set()
        finally:
            self.finished.set()

    def _expire(self) -> None:
        cutoff = time.monotonic() - DESTINATION_TIMEOUT_S
        for addr, seen in list(self._clients.items()):
            if seen < cutoff:
                del self._clients[addr]

    def start(self) -> "NatNetServer":
        """Serve in a background thread (tests, the demo); stop with :meth:`close`.  Idempotent."""
        if self._thread is not None:
            return self
        self._thread = threading.Thread(target=self.serve, name="natnet-sim", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._cmd.close()
        self._data.close()

    @property
    def clients(self) -> list[tuple[str, int]]:
        return list(self._clients)

    def __enter__(self) -> "NatNetServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
