"""A NatNet client without threads: :meth:`NatNetClient.poll` does all socket work.

Unicast (Motive's "Unicast" transmission type): one UDP socket sends CONNECT, keep-alives and
requests to the server's command port, and the server sends frames back to that same socket.
Multicast: frames arrive on a second socket bound to the data port and joined to the group
(code path for labs; tests never use it).  The client

- re-sends CONNECT every 0.2 s until SERVERINFO arrives, then asks for MODELDEF (again whenever
  a frame says "models changed", or after the server answered a reconnect);
- sends a KEEPALIVE every second;
- treats 1 s without any packet from the server as a lost connection and goes back to sending
  CONNECT, so it picks up a restarted Motive within one CONNECT period of it answering, and a
  stream that pauses resumes by itself (``reconnects`` counts frames flowing again after such a
  re-handshake; an idle server that answers but sends nothing is not counted);
- optionally switches the bitstream with ``Bitstream,X.Y`` (servers at NatNet 4 and up);
- counts packets it cannot decode and drops them.
"""

from __future__ import annotations

import select
import socket
import time
from dataclasses import dataclass

from coach_live.errors import DecodeError, DeviceError

from . import protocol as P

CONNECT_PERIOD_S = 0.2
KEEPALIVE_PERIOD_S = 1.0
MODELDEF_PERIOD_S = 0.5
STALE_AFTER_S = 1.0
MAX_BATCH = 512


@dataclass
class ClientStats:
    packets: int = 0
    frames: int = 0
    malformed: int = 0
    reconnects: int = 0
    last_error: str = ""


@dataclass
class ReceivedFrame:
    """A decoded frame and ``time.monotonic_ns()`` right after it was read from the socket."""

    frame: P.FrameOfData
    recv_ns: int
    generation: int                    # increments with every (re)connection


class NatNetClient:
    """One NatNet connection (unicast, or multicast data): handshake, keep-alives, MODELDEF
    requests and frame decoding, all done inside :meth:`poll` (see the module docstring)."""

    def __init__(self, server: str = "127.0.0.1", *, command_port: int = 1510, data_port: int = 1511,
                 local: str = "", multicast: bool = False, multicast_group: str = "239.255.42.99",
                 bitstream: P.Version | None = None) -> None:
        try:
            self.server_ip = socket.gethostbyname(server)
        except OSError as exc:
            raise DeviceError(f"cannot resolve NatNet server '{server}': {exc}; give its IP address "
                              "with --server") from None
        self.server = (self.server_ip, command_port)
        self.multicast = multicast
        self.wanted_bitstream = bitstream
        self.stats = ClientStats()
        self.server_info: P.ServerInfo | None = None
        self.modeldef: P.ModelDef | None = None
        self.version: P.Version = (3, 0)
        self.generation = 0
        self._frame_generation: int | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        _widen_receive_buffer(self._sock)
        self._sock.bind((local or ("127.0.0.1" if self.server_ip.startswith("127.") else ""), 0))
        self._sock.setblocking(False)
        self._socks = [self._sock]
        self._data: socket.socket | None = None
        if multicast:
            self._data = _multicast_socket(multicast_group, data_port, local)
            self._socks.append(self._data)
        self._connected = False
        self._last_rx = 0.0
        self._next_connect = 0.0
        self._next_keepalive = 0.0
        self._next_modeldef = 0.0
        self._want_modeldef = True
        self._bitstream_pending: P.Version | None = None
        self._closed = False

    # ------------------------------------------------------------------ sending

    def _send(self, pkt: bytes) -> None:
        try:
            self._sock.sendto(pkt, self.server)
        except OSError as exc:          # e.g. ICMP port unreachable while Motive is down
            self.stats.last_error = (f"send to {self.server[0]}:{self.server[1]} failed: {exc.strerror}; "
                                     "check --server and --command-port and that Motive is reachable")

    def send_command(self, command: str) -> None:
        """Send a REQUEST (``TimelinePlay``, ``Bitstream,4.1`` ...); the RESPONSE is not awaited."""
        self._send(P.encode_request(command))

    def request_modeldef(self) -> None:
        self._want_modeldef = True
        self._next_modeldef = 0.0

    @property
    def connected(self) -> bool:
        return self._connected

    # ------------------------------------------------------------------ receiving

    def _timers(self, now: float) -> None:
        if self._connected and now - self._last_rx > STALE_AFTER_S:
            self._connected = False                      # server silent: Motive gone or paused
            self._next_connect = 0.0
        if not self._connected:
            if now >= self._next_connect:
                self._send(P.encode_sender(P.CONNECT, P.Sender("NatNetLib", (4, 1, 0, 0), (4, 1, 0, 0))))
                self._next_connect = now + CONNECT_PERIOD_S
            return
        if now >= self._next_keepalive:
            self._send(P.encode_empty(P.KEEPALIVE))
            self._next_keepalive = now + KEEPALIVE_PERIOD_S
        if self._want_modeldef and now >= self._next_modeldef:
            self._send(P.encode_empty(P.REQUEST_MODELDEF))
            self._next_modeldef = now + MODELDEF_PERIOD_S

    def _on_serverinfo(self, info: P.ServerInfo) -> None:
        self.server_info = info
        self.version = info.version
        self._connected = True
        self.generation += 1
        self._want_modeldef = True
        self._next_modeldef = 0.0
        want = self.wanted_bitstream
        if want and want != self.version and info.natnet_version[0] >= 4 and not self.multicast:
            self._bitstream_pending = want
            self.send_command(f"Bitstream,{want[0]}.{want[1]}")

    def _handle(self, data: bytes, now_ns: int, out: list[ReceivedFrame]) -> None:
        self.stats.packets += 1
        try:
            msg = P.decode(data, self.version)
        except DecodeError as exc:
            self.stats.malformed += 1
            self.stats.last_error = str(exc)
            return
        mid = msg.msg_id
        if mid == P.FRAMEOFDATA:
            if not self._connected and self.server_info is None:
                return                   # cannot know its layout before SERVERINFO
            frame: P.FrameOfData = msg.body  # type: ignore[assignment]
            self.stats.frames += 1
            if self._frame_generation not in (None, self.generation):
                self.stats.reconnects += 1     # frames flow again after a re-handshake
            self._frame_generation = self.generation
            if frame.models_changed:
                self.request_modeldef()
            out.append(ReceivedFrame(frame, now_ns, self.generation))
        elif mid == P.SERVERINFO:
            self._on_serverinfo(msg.body)  # type: ignore[arg-type]
        elif mid == P.MODELDEF:
            self.modeldef = msg.body       # type: ignore[assignment]
            self._want_modeldef = False
        elif mid == P.RESPONSE and self._bitstream_pending is not None:
            if msg.body == 0:
                self.version = self._bitstream_pending
                self.request_modeldef()
            self._bitstream_pending = None

    def poll(self, timeout_s: float = 0.1) -> list[ReceivedFrame]:
        """Do due sends, wait at most ``timeout_s`` for packets, and return the frames received.

        Returns as soon as one datagram has yielded a frame, without reading what queued behind
        it: that frame is published first, and the next call finds the rest ready at once.
        (Draining a burst before returning made its first frame wait for the decoding of all
        the others, and every drain ended in a failing read.)  Non-frame packets — SERVERINFO,
        MODELDEF, responses — are handled on the way, up to :data:`MAX_BATCH` per wake-up.
        """
        if self._closed:
            raise DeviceError("NatNet client is closed; create a new driver to read again")
        out: list[ReceivedFrame] = []
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            now = time.monotonic()
            self._timers(now)
            wait = min(deadline - now, CONNECT_PERIOD_S if not self._connected else KEEPALIVE_PERIOD_S)
            ready, _, _ = select.select(self._socks, [], [], max(0.0, wait))
            for s in ready:
                for _ in range(MAX_BATCH):
                    try:
                        data, addr = s.recvfrom(65535)
                    except OSError:          # nothing left, or an ICMP error for an earlier send
                        break                # (server not up yet)
                    now_ns = time.monotonic_ns()
                    if s is self._sock and addr[0] != self.server_ip:
                        continue             # not from our server
                    self._last_rx = now_ns / 1e9
                    self._handle(data, now_ns, out)
                    if out:
                        return out
            if time.monotonic() >= deadline:    # (a frame returned above already)
                return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._connected:
            self._send(P.encode_empty(P.DISCONNECT))
        for s in self._socks:
            s.close()


#: Receive buffer asked for on the data sockets (bytes).  The kernel's default (about 200 KiB on
#: Linux) holds about 0.2 s of a large Motive stream, so a driver stalled that long (a GC pause, a
#: busy machine) lost frames; 4 MiB holds seconds.  The kernel caps it at ``net.core.rmem_max``.
RECEIVE_BUFFER = 4 << 20


def _widen_receive_buffer(sock: socket.socket) -> None:
    """Ask for :data:`RECEIVE_BUFFER`; a kernel that refuses keeps its default (best effort)."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
    except OSError:
        pass


def _multicast_socket(group: str, port: int, local: str) -> socket.socket:
    """Data socket for Motive's multicast stream (joins ``group`` on ``local``'s interface)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    _widen_receive_buffer(s)
    try:
        s.bind(("", port))
        mreq = socket.inet_aton(group) + socket.inet_aton(local or "0.0.0.0")
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
    except OSError as exc:
        s.close()
        raise DeviceError(f"cannot join NatNet multicast {group}:{port}: {exc.strerror}; check the "
                          "interface address or use unicast (omit --multicast)") from None
    s.setblocking(False)
    return s
