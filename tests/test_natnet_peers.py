"""Our NatNet simulator against the two independent PyPI clients, unicast on 127.0.0.1.

``natnet`` 0.3.0 runs in this process (it is threadless with ``update_sync``); ``natnetsdk``
4.1.1 (NaturalPoint's sample client) runs in a child process that ends with ``os._exit``
because its ``shutdown`` can hang.  Both accept a command port, so every test uses free ports
and none needs 1510/1511.  natnetsdk joins the multicast group on its unicast data socket unless
its multicast address is the broadcast placeholder; the child sets that so no group is joined.

The recording is the first 190 frames (2.7 s) of the bundled wheelchair racing, whose missing
marker samples (NaN coordinates in the file) must arrive as occluded markers.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from conftest import shared_file
from simulators.natnet.recording import load_recording
from simulators.natnet.server import NatNetServer

pytest.importorskip("natnet")
pytest.importorskip("natnetsdk")

BITSTREAMS = [(3, 1), (4, 1)]


@pytest.fixture(scope="module")
def recording():
    # real missing samples (Probe1-6 never seen, scapula, sternum and wheel markers at times):
    # they must arrive as occluded markers; 190 frames keep each real-time stream short
    rec = load_recording(shared_file("optical/kineticstoolkit/racing_full.c3d"))
    rec = dataclasses.replace(rec, times=rec.times[:190], points=rec.points[:190], valid=rec.valid[:190],
                              joints_pos=rec.joints_pos[:190], joints_valid=rec.joints_valid[:190])
    assert (~rec.valid).sum() > 190 * 6                 # more than the never-seen probes
    return rec


def _expect(rec, number: int) -> tuple[np.ndarray, np.ndarray]:
    k = number - 1                                      # our frame numbers start at 1
    return rec.points[k].astype(np.float32), rec.valid[k]


def _check_markers(rec, frames: dict[int, list[tuple[int, tuple, int]]]) -> None:
    """Every frame's labelled markers equal the recording's float32 positions, occluded where invalid."""
    missing = sorted(set(range(1, len(rec.times) + 1)) - set(frames))
    assert not missing, f"{len(missing)} frames never reached the client: {missing[:20]}"
    assert set(frames) == set(range(1, len(rec.times) + 1))
    checked = 0
    for number, markers in frames.items():
        pts, valid = _expect(rec, number)
        ids = np.array([m[0] for m in markers])
        assert list(ids & 0xFFFF) == list(range(1, len(rec.labels) + 1))
        pos = np.array([m[1] for m in markers], dtype=np.float32)
        occluded = np.array([m[2] & 1 for m in markers], dtype=bool)
        np.testing.assert_array_equal(occluded, ~valid)
        np.testing.assert_array_equal(pos[valid], pts[valid])
        checked += int(valid.sum())
    assert checked > 0


@pytest.mark.parametrize("bitstream", BITSTREAMS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_natnet_030_receives_the_recording(recording, bitstream):
    from natnet import NatNetClient
    from natnet.version import Version

    with NatNetServer(recording, command_port=0, data_port=0, bitstream=bitstream, speed=1.0,
                      wait_for_client=True) as server:
        client = NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                              command_port=server.command_port, data_port=server.data_port,
                              use_multicast=False)
        frames: dict[int, list] = {}
        models = []
        client.on_data_frame_received_event.handlers.append(
            lambda f: frames.__setitem__(f.prefix.frame_number, [(m.id_num, m.pos, m.param)
                                                                 for m in f.labeled_markers]))
        client.on_data_description_received_event.handlers.append(models.append)
        with client:
            _deep_receive_buffers(client)
            assert client.protocol_version == Version(bitstream[0], bitstream[1], 0, 0)
            assert client.server_info.application_name == "Motive"
            client.request_modeldef()
            deadline = time.monotonic() + 20
            while len(frames) < len(recording.times) and time.monotonic() < deadline:
                client.update_sync()
                time.sleep(0.002)     # update_sync does not block: poll, until all frames or the deadline
            while not models and time.monotonic() < deadline:
                client.update_sync()
        assert models, "no MODELDEF reached natnet 0.3.0"
        ms = models[0].marker_sets[0]
        assert ms.name == recording.set_name and list(ms.marker_names) == list(recording.labels)
        _check_markers(recording, frames)


def _deep_receive_buffers(client) -> None:
    """Give natnet 0.3.0's UDP sockets room for the whole recording.  Its client polls from this
    process, where the simulator's thread also runs: when a loaded machine leaves the process
    without a core for half a second, the simulator sends the overdue frames in one burst, and a
    default receive buffer (212,992 bytes, about 90 datagrams by the kernel's accounting) drops
    the rest of it, which is the machine's doing, not the peer's or ours."""
    import socket

    for sock in (client._NatNetClient__data_socket, client._NatNetClient__command_socket):
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUFFORCE, 8 << 20)   # past rmem_max (root)
        except (OSError, AttributeError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)        # up to rmem_max


_SDK_CHILD = textwrap.dedent("""
    import json, os, socket, sys, time
    from natnetsdk.NatNetClient import NatNetClient
    port, out_path, n_frames = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    c = NatNetClient()
    c.set_client_address("127.0.0.1")
    c.set_server_address("127.0.0.1")
    c.set_use_multicast(False)
    c.multicast_address = "255.255.255.255"      # no IP_ADD_MEMBERSHIP on the unicast socket
    c.command_port = port
    c.set_print_level(0)
    frames, names = {}, []
    unpack = c._NatNetClient__unpack_mocap_data
    def grab(data, packet_size, major, minor):
        off, md = unpack(data, packet_size, major, minor)
        frames[md.prefix_data.frame_number] = [
            (m.id_num, [float(v) for v in m.pos], int(m.param), float(m.residual))
            for m in md.labeled_marker_data.labeled_marker_list]
        return off, md
    c._NatNetClient__unpack_mocap_data = grab
    describe = c._NatNetClient__unpack_data_descriptions
    def grab_dd(data, packet_size, major, minor):
        off, dd = describe(data, packet_size, major, minor)
        for ms in dd.marker_set_list:
            names.append([ms.marker_set_name.decode(), [n.decode() for n in ms.marker_names_list]])
        return off, dd
    c._NatNetClient__unpack_data_descriptions = grab_dd
    ok = c.run()
    # room for the whole recording, as for natnet 0.3.0 (_deep_receive_buffers): this client decodes
    # in pure Python; on a loaded machine it fell behind the 1x stream and the default buffer
    # dropped ten frames in every twenty-odd (one suite run in seventeen beside another)
    for sock in (c.data_socket, c.command_socket):
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUFFORCE, 8 << 20)
        except (OSError, AttributeError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    deadline = time.monotonic() + 20
    while not c.connected() and time.monotonic() < deadline:
        time.sleep(0.01)
    c.send_request(c.command_socket, c.NAT_REQUEST_MODELDEF, "", ("127.0.0.1", port))
    while (len(frames) < n_frames or not names) and time.monotonic() < deadline:
        time.sleep(0.01)
    json.dump({"ok": ok, "connected": c.connected(), "version": c.get_nat_net_version_server(),
               "app": c.get_application_name(), "frames": frames, "names": names}, open(out_path, "w"))
    sys.stdout.flush()
    os._exit(0)
""")


@pytest.mark.parametrize("bitstream", BITSTREAMS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_natnetsdk_411_receives_the_recording(recording, bitstream, tmp_path):
    out = tmp_path / "sdk.json"
    with NatNetServer(recording, command_port=0, data_port=0, bitstream=bitstream, speed=1.0,
                      wait_for_client=True) as server:
        proc = subprocess.run([sys.executable, "-c", _SDK_CHILD, str(server.command_port), str(out),
                               str(len(recording.times))], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, timeout=60, env={**os.environ})
    assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    got = json.loads(out.read_text())
    assert got["connected"] and got["app"] == "Motive"
    assert got["version"][:2] == list(bitstream)
    assert got["names"][0] == [recording.set_name, list(recording.labels)]
    frames = {int(k): [(m[0], tuple(m[1]), m[2]) for m in v] for k, v in got["frames"].items()}
    _check_markers(recording, frames)
    # natnetsdk reports residuals in mm (x1000); ours are 0
    assert all(m[3] == 0.0 for v in got["frames"].values() for m in v)
