"""The HID transport: hidapi wrapper errors, and the loopback TCP transport both ways."""

from __future__ import annotations

import socket
import threading

import pytest

from _runtime_util import wait_for
from conftest import shared_file
from coach_live.errors import DeviceError
from drivers.hid_socket import SocketTransport, parse_tcp_endpoint, serve_transport
from drivers.hid_transport import HidapiTransport, HidTransport, enumerate_devices
from simulators.dualsense.device import SimulatedDualSense
from simulators.joycon.device import SimulatedJoyCon
from simulators.joycon.recording import load_imu_recording


@pytest.fixture(scope="module")
def recording():
    return load_imu_recording(shared_file("imu/scikit-kinematics/data_xsens.txt"))


class _Served:
    """A device served on a real loopback socket pair (server side in a thread)."""

    def __init__(self, device) -> None:
        self.device = device
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.endpoint = f"tcp://127.0.0.1:{self.listener.getsockname()[1]}"
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.listener.accept()
        with conn:
            serve_transport(self.device, conn, self.stop)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.listener.close()


def test_simulated_devices_and_transports_implement_the_interface(recording):
    assert isinstance(SimulatedJoyCon(recording), HidTransport)
    assert isinstance(SimulatedDualSense(recording), HidTransport)
    assert issubclass(SocketTransport, HidTransport) and issubclass(HidapiTransport, HidTransport)


def test_socket_transport_carries_reports_both_ways(recording):
    served = _Served(SimulatedDualSense(recording, realtime=True))
    try:
        t = SocketTransport(served.endpoint)
        first = t.read(64, 1000)
        assert first[0] == 0x01 and len(first) == 64
        # input reports keep arriving while we wait for the feature reply; none is lost
        feature = t.get_feature_report(0x05, 41)
        assert feature == served.device.calibration.to_feature()
        seqs = [first[7]] + [t.read(64, 1000)[7] for _ in range(20)]
        assert all((b - a) & 0xFF == 1 for a, b in zip(seqs, seqs[1:]))
        assert t.write(b"\x02\x01\x02") == 3
        assert t.send_feature_report(b"\x80\x01") == 2
        wait_for(lambda: served.device.writes, every_s=0.01)  # the write reaches the device
        assert served.device.writes == [b"\x02\x01\x02"]
        assert t.get_feature_report(0x09, 20)[0] == 0x09
        assert t.get_feature_report(0x42, 20) == b""     # a report the device lacks
        t.close()
        t.close()                                  # safe twice
        with pytest.raises(DeviceError):
            t.read(64, 10)
    finally:
        served.close()


def test_timeout_returns_empty(recording):
    served = _Served(SimulatedJoyCon(recording))   # a Joy-Con streams only after mode 0x30
    try:
        t = SocketTransport(served.endpoint)
        assert t.read(64, 50) == b""
        t.close()
    finally:
        served.close()


def test_server_gone_is_a_one_line_device_error(recording):
    served = _Served(SimulatedDualSense(recording))
    t = SocketTransport(served.endpoint)
    assert t.read(64, 1000)
    served.device.unplug()                         # the device fails → the server drops the client
    with pytest.raises(DeviceError) as err:
        for _ in range(1000):
            t.read(64, 100)
    assert "\n" not in str(err.value) and "went away" in str(err.value)
    served.close()


def test_unreachable_and_malformed_endpoints():
    with socket.socket() as s:                     # a port that nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(DeviceError, match="cannot connect"):
        SocketTransport(f"tcp://127.0.0.1:{port}")
    for bad in ("127.0.0.1:5000", "tcp://localhost", "udp://127.0.0.1:1", ""):
        with pytest.raises(DeviceError, match="tcp://127.0.0.1:PORT"):
            parse_tcp_endpoint(bad)


def test_hidapi_finds_nothing_and_reports_it():
    """Real hidapi; this machine has no HID devices, so discovery must say so in one line."""
    assert isinstance(enumerate_devices(0x057E, (0x2006,)), list)
    with pytest.raises(DeviceError) as err:
        HidapiTransport.find(0x057E, (0x2006, 0x2007), serial="no-such-serial", what="Joy-Con")
    assert "\n" not in str(err.value) and "no Joy-Con with serial 'no-such-serial'" in str(err.value)


def test_hidapi_open_failure_is_a_device_error():
    with pytest.raises(DeviceError, match="cannot open HID device"):
        HidapiTransport(path=b"/dev/hidraw-does-not-exist")
