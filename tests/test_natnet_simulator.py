"""The simulator's server contract, spoken to over a raw UDP socket on 127.0.0.1.

It streams the joint centres of the bundled CMU dribble-and-shoot recording (as the
``coach_live`` marker set), or Motive's own capture ``traffic.pcapng``."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from _bundled import dribble_shoot, dribble_shoot_path
from drivers.natnet import protocol as P
from drivers.natnet.driver import NatNetDriver
from simulators.natnet.recording import Recording
from simulators.natnet.server import Faults, NatNetServer, check_loopback


@pytest.fixture(scope="module")
def rec():
    return Recording.from_motion(dribble_shoot())


class Peer:
    """A bare UDP client: send packets to the server, read what comes back."""

    def __init__(self, server: NatNetServer) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.addr = ("127.0.0.1", server.command_port)

    def send(self, pkt: bytes) -> None:
        self.sock.sendto(pkt, self.addr)

    def recv(self, version=(3, 1)) -> P.Message:
        data, _ = self.sock.recvfrom(65535)
        return P.decode(data, version)

    def until(self, msg_id: int, version=(3, 1), limit: int = 500) -> P.Message:
        for _ in range(limit):
            m = self.recv(version)
            if m.msg_id == msg_id:
                return m
        raise AssertionError(f"no message {msg_id} in {limit} packets")

    def close(self) -> None:
        self.sock.close()


def test_serverinfo_comes_before_any_frame(rec):
    with NatNetServer(rec, command_port=0, data_port=0, loop=True).start() as server:
        for connect in (P.packet(P.CONNECT, b"Ping\0"), P.packet(P.KEEPALIVE, b"\0"),
                        P.packet(P.CONNECT, b"Ping" + bytes(266) + b"\0")):
            peer = Peer(server)
            peer.send(connect)                       # natnet 0.3.0, a restarted client, natnetsdk
            first = peer.recv()
            assert first.msg_id == P.SERVERINFO
            info = first.body
            assert info.version == (3, 1) and info.clock_hz == server.clock_hz
            assert info.data_port == server.data_port and not info.multicast
            assert peer.until(P.FRAMEOFDATA).body.frame_number >= 1
            peer.close()
        silent = Peer(server)                        # never said hello: gets nothing
        silent.sock.settimeout(0.3)
        with pytest.raises(socket.timeout):
            silent.recv()
        silent.close()


def test_commands_echo_modeldef_and_unknown(rec):
    with NatNetServer(rec, command_port=0, data_port=0, bitstream=(4, 1), wait_for_client=True).start() as server:
        peer = Peer(server)
        peer.send(P.encode_echo_request(42))         # before connecting: commands still answered
        echo = peer.until(P.ECHORESPONSE)
        assert echo.body.request == 42 and echo.body.received > 0
        peer.send(P.encode_request("Bitstream"))
        assert peer.until(P.RESPONSE).body == "Bitstream,4.1"
        peer.send(P.encode_empty(P.REQUEST_MODELDEF))
        md = peer.until(P.MODELDEF, version=(4, 1)).body
        assert md.descriptions[0].name == "coach_live" and tuple(md.descriptions[0].markers) == rec.labels
        peer.send(P.encode_request("TimelineStop"))
        assert peer.until(P.RESPONSE).body == 0
        peer.send(P.encode_request("NoSuchCommand"))
        assert peer.until(P.RESPONSE).body == -1
        peer.send(P.encode_request("Bitstream,9.9"))
        assert peer.until(P.RESPONSE).body == 1 and server.version == (4, 1)
        peer.send(P.packet(77))
        assert peer.until(P.UNRECOGNIZED_REQUEST).body is None
        peer.send(b"\x01")                           # malformed: counted, no answer
        peer.send(P.encode_request("Bitstream,3.1"))
        assert peer.until(P.RESPONSE).body == 0 and server.version == (3, 1)
        assert server.stats.malformed_in == 1
        peer.close()


def test_serves_several_clients(rec):
    with NatNetServer(rec, command_port=0, data_port=0, speed=4.0, wait_for_client=True).start() as server:
        drivers = [NatNetDriver("127.0.0.1", command_port=server.command_port, performer_id=f"p{i}")
                   for i in range(3)]
        got = {i: [] for i in range(3)}
        deadline = time.monotonic() + 20
        while min(len(v) for v in got.values()) < 100 and time.monotonic() < deadline:
            for i, d in enumerate(drivers):
                got[i] += d.read(0.01)
        assert len(server.clients) == 3
        for d in drivers:
            d.close()
    for i, frames in got.items():
        assert len(frames) >= 100 and all(f.performer_id == f"p{i}" for f in frames)
        times = [f.time_s for f in frames]
        assert times == sorted(times)


def test_frames_carry_numbers_timestamps_and_stamps(rec):
    server = NatNetServer(rec, command_port=0, data_port=0, loop=True)
    try:
        n = len(rec.times)
        t = time.monotonic_ns()
        a = server.frame(3, 0, t)
        b = server.frame(3, 1, t + 10_000_000)
    finally:
        server.close()
    assert (a.frame_number, b.frame_number) == (4, 4 + n)
    assert a.timestamp == rec.times[3]
    assert b.timestamp == pytest.approx(rec.times[3] + rec.times[-1] - rec.times[0] + 1 / rec.rate_hz)
    assert a.stamp_camera_mid_exposure < a.stamp_data_received <= a.stamp_transmit
    np.testing.assert_array_equal(a.labeled["pos"], rec.points[3].astype(np.float32))
    assert list(a.labeled["id"] >> 16) == [1] * len(rec.labels)


def test_fault_arguments_are_checked():
    with pytest.raises(ValueError, match="between 0 and 1"):
        Faults(drop=1.5)
    with pytest.raises(ValueError, match="negative"):
        Faults(jitter_ms=-1)


def test_busy_port_is_a_clear_error(rec):
    with NatNetServer(rec, command_port=0, data_port=0) as server:
        with pytest.raises(OSError, match="choose other ports"):
            NatNetServer(rec, command_port=server.command_port, data_port=0)


def test_replays_a_raw_motive_capture():
    """traffic.pcapng replayed: a client receives Motive's labelled markers and timestamps again."""
    from _natnet_util import V3, read_pcapng_udp
    from drivers.natnet.client import NatNetClient
    from simulators.natnet.recording import load_recording

    path = V3 / "raw" / "traffic.pcapng"
    original = [P.decode(d["payload"], (3, 0)).body for d in read_pcapng_udp(path) if d["dport"] == 1511]
    rec = load_recording(path)
    assert rec.set_name == "RaceQuad" and rec.labels == tuple(f"Marker{i}" for i in range(1, 6))
    assert rec.rate_hz == pytest.approx(120.0)
    with NatNetServer(rec, command_port=0, data_port=0, speed=4.0, wait_for_client=True).start() as server:
        client = NatNetClient("127.0.0.1", command_port=server.command_port)
        got, deadline = [], time.monotonic() + 20
        while len(got) < len(original) and time.monotonic() < deadline:
            got += client.poll(0.05)
        client.close()
    assert len(got) == len(original) == 518
    for rf, f in zip(got, original):
        assert rf.frame.timestamp == f.timestamp
        mine = f.labeled[(f.labeled["id"] >> 16) == 2]          # RaceQuad's 5 labelled markers
        np.testing.assert_array_equal(rf.frame.labeled["pos"], mine["pos"])


@pytest.mark.parametrize("host", ["0.0.0.0", "", "192.0.2.7"])
def test_a_bind_beyond_loopback_is_refused_without_the_opt_in(rec, host):
    with pytest.raises(ValueError, match="not a loopback address.*--allow-remote"):
        NatNetServer(rec, host=host, command_port=0, data_port=0)


def test_loopback_binds_need_no_opt_in_and_the_opt_in_lifts_the_check():
    for host in ("127.0.0.1", "localhost", "127.4.5.6"):
        check_loopback(host, allow_remote=False)
    check_loopback("0.0.0.0", allow_remote=True)


def test_cli_refuses_host_0000_with_one_line_naming_the_flag():
    path = dribble_shoot_path()
    out = subprocess.run([sys.executable, "-m", "coach_live", "simulate", "natnet", str(path), "--host", "0.0.0.0"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "--allow-remote" in lines[0] and "0.0.0.0" in lines[0]
    usage = subprocess.run([sys.executable, "-m", "coach_live", "simulate", "natnet", "--help"],
                           capture_output=True, text=True, timeout=120)
    assert "--allow-remote" in usage.stdout
