"""The driver conformance rigs: each driver on its real simulator (``tests/test_driver_conformance.py``).

A rig is a driver's simulator started on loopback, the driver connected to it through the same
sockets or transports it uses in production, and the two faults the suite needs (bad input,
silence).  The rigs live beside the tests, not in the driver packages, so that the dependency
runs one way: simulators import the drivers' codecs, and no driver imports its simulator.
``shared_file(relative_path)`` returns a file of the shared data folder (the suite passes
``conftest.shared_file``, which skips when the data is absent); ``tmp_dir`` is a fresh folder
for any file a rig must write.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from drivers.base import Driver
    from simulators.joycon.hidsim import SimulatedHidDevice
    from simulators.joycon.recording import ImuRecording

SharedFile = Callable[[str], Path]


@dataclass
class ConformanceRig:
    """A driver streaming from its simulator, and the simulator's fault controls.

    ``inject_malformed(n)`` makes ``n`` undecodable messages reach the driver through its real
    input path; ``pause()`` stops the stream so that nothing more arrives; ``close()`` stops the
    simulator (the suite closes the driver itself).
    """

    driver: "Driver"
    performer_id: str
    inject_malformed: Callable[[int], None]
    pause: Callable[[], None]
    close: Callable[[], None]


def one_sensor_suit(tmp_dir: Path, serial: str, sensor_id: str) -> Path:
    """A suit placing one HID controller (``serial``, samples named ``sensor_id``) on the pelvis,
    calibrated in 0.3 s."""
    path = tmp_dir / "one-sensor-suit.toml"
    path.write_text(f'[suit]\nname = "conformance"\ncalibration_s = 0.3\n\n'
                    f'[sensors.pelvis]\nhid_serial = "{serial}"\nid = "{sensor_id}"\n')
    return path


#: The scikit-kinematics Xsens recording's first still stretch long enough for the one-sensor
#: suit's 0.3 s calibration starts at 8.98 s (the calibrator's own report): the HID rigs play it
#: from just before, so each conformance test waits 0.4 s for frames, not 9.3 s.
HID_RECORDING = "imu/scikit-kinematics/data_xsens.txt"
HID_START_S = 8.9


def _hid_recording(shared_file: SharedFile) -> "ImuRecording":
    """:data:`HID_RECORDING` from :data:`HID_START_S` on."""
    from simulators.joycon.recording import ImuRecording, load_imu_recording

    rec = load_imu_recording(shared_file(HID_RECORDING))
    keep = rec.times >= rec.times[0] + HID_START_S
    return ImuRecording(rec.times[keep], rec.acc[keep], rec.gyr[keep], f"{rec.source} from {HID_START_S} s")


def _hid_rig(make_device: "Callable[[], SimulatedHidDevice]",
             make_driver: "Callable[[str], Driver]", bad_report: bytes) -> ConformanceRig:
    """A HID driver on a simulated controller served over loopback TCP (as the CLI pair runs).

    ``make_driver(endpoint)`` builds the driver on a ``tcp://`` endpoint; ``bad_report`` is an
    input report the driver's protocol must reject.
    """
    from simulators.joycon.hidsim import BackgroundServer

    devices: list[SimulatedHidDevice] = []

    def device() -> "SimulatedHidDevice":
        devices.append(make_device())
        return devices[-1]

    server = BackgroundServer(device)
    driver = make_driver(server.endpoint)

    def inject(n: int) -> None:
        for _ in range(n):
            devices[-1].inject(bad_report)

    return ConformanceRig(driver, getattr(driver.consumer, "performer_id", "p1"), inject,
                          pause=lambda: devices[-1].drop(10**9), close=server.close)


def natnet_rig(shared_file: SharedFile, tmp_dir: Path) -> ConformanceRig:
    """The NatNet simulator looping the bundled CMU dribble-and-shoot (41 markers, ``cmu41``) on
    loopback UDP."""
    from drivers.natnet.driver import NatNetDriver
    from simulators.natnet.recording import load_recording
    from simulators.natnet.server import NatNetServer

    recording = load_recording(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))
    server = NatNetServer(recording, command_port=0, data_port=0, loop=True).start()
    driver = NatNetDriver("127.0.0.1", command_port=server.command_port, performer_id="conformance")

    def inject(n: int) -> None:                    # datagrams no NatNet version can decode
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as evil:
            for _ in range(n):
                evil.sendto(b"\x07\x00\xff\xff", driver.client._sock.getsockname())

    def pause() -> None:
        server.faults.drop = 1.0

    return ConformanceRig(driver, "conformance", inject, pause, server.close)


def xbus_rig(shared_file: SharedFile, tmp_dir: Path) -> ConformanceRig:
    """BROAD trial 02 from a virtual MTi on a pty, fused on the host."""
    from coach_live.inertial.body import Body, template_offsets
    from drivers.xbus.device import MtiDevice
    from drivers.xbus.driver import XbusDriver
    from simulators.xbus.recordings import load_broad
    from simulators.xbus.virtual import VirtualMti

    sim = VirtualMti(load_broad(shared_file("imu/broad/02_undisturbed_slow_rotation_B.hdf5")),
                     link=str(tmp_dir / "mti"), loop=True)
    sim.start()
    driver = XbusDriver([MtiDevice(sim.path, "pelvis", quaternion=False)],
                        Body(template_offsets(), {"pelvis": "pelvis"}), "p1", calibration_s=0.2)
    driver.connect()
    return ConformanceRig(driver, "p1", inject_malformed=sim.corrupt_next, pause=sim.pause, close=sim.stop)


def joycon_rig(shared_file: SharedFile, tmp_dir: Path) -> ConformanceRig:
    """A simulated right Joy-Con over loopback TCP, one-sensor suit."""
    from drivers.hid_imu import SuitFrames
    from drivers.hid_socket import SocketTransport
    from drivers.joycon.driver import JoyConDriver
    from simulators.joycon.device import SimulatedJoyCon

    recording = _hid_recording(shared_file)
    suit = one_sensor_suit(tmp_dir, "SIM-JC-0001", "jc")
    return _hid_rig(lambda: SimulatedJoyCon(recording, realtime=True),
                    lambda ep: JoyConDriver(lambda: SocketTransport(ep), sensor_id="jc",
                                            consumer=SuitFrames(str(suit), "jc", "conformance")),
                    bad_report=b"\x30\x01\x02")  # a 0x30 report cut short


def dualsense_rig(shared_file: SharedFile, tmp_dir: Path) -> ConformanceRig:
    """A simulated DualSense over loopback TCP, one-sensor suit."""
    from drivers.dualsense.driver import DualSenseDriver
    from drivers.hid_imu import SuitFrames
    from drivers.hid_socket import SocketTransport
    from simulators.dualsense.device import SimulatedDualSense

    recording = _hid_recording(shared_file)
    suit = one_sensor_suit(tmp_dir, "SIM-DS-0001", "ds")
    return _hid_rig(lambda: SimulatedDualSense(recording, realtime=True),
                    lambda ep: DualSenseDriver(lambda: SocketTransport(ep), sensor_id="ds",
                                               consumer=SuitFrames(str(suit), "ds", "conformance")),
                    bad_report=bytes([0x01]) + bytes(20))  # an input report cut short


def mvn_rig(shared_file: SharedFile, tmp_dir: Path) -> ConformanceRig:
    """The MVN simulator looping the bundled CMU dribble-and-shoot (each joint centre at its MVN
    segment's origin, 120 Hz) to the driver's UDP port on loopback."""
    from drivers.mvn.driver import MvnDriver
    from simulators.mvn.streamer import MvnStreamer
    from simulators.mvn.take import load_take

    take = load_take(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))
    driver = MvnDriver("127.0.0.1", 0, performer_id="conformance")
    streamer = MvnStreamer(take, port=driver.port, loop=True).start()

    def inject(n: int) -> None:                    # datagrams shorter than an MXTP header
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as evil:
            for _ in range(n):
                evil.sendto(b"MXTP02\x00\x00", ("127.0.0.1", driver.port))

    return ConformanceRig(driver, "conformance", inject, streamer.pause, streamer.close)


def lsl_rig(shared_file: SharedFile, tmp_dir: Path) -> ConformanceRig:
    """The LSL simulator looping the bundled CMU dribble-and-shoot (``cmu41``) as a loopback
    outlet in millimetres, Z up (as a Z-up lab system streams), under a name of its own; bad
    input is samples of infinities pushed through the same outlet; skipped without pylsl/liblsl."""
    import secrets

    from _lsl_util import require_pylsl
    from drivers.lsl.driver import LslDriver
    from simulators.lsl.outlet import LslSimulator, load_recording

    require_pylsl()
    name = f"conformance-{secrets.token_hex(4)}"
    recording = load_recording(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))
    sim = LslSimulator(recording, name=name, loop=True, units="mm", up="Z").start()
    try:
        driver = LslDriver(name, performer_id="conformance", resolve_s=10.0)
    except BaseException:
        sim.close()
        raise
    return ConformanceRig(driver, "conformance", sim.inject_malformed, sim.pause, sim.close)


def qtm_rig(shared_file: SharedFile, tmp_dir: Path) -> ConformanceRig:
    """The QTM simulator looping the bundled CMU dribble-and-shoot (41 markers, ``cmu41``) over
    loopback TCP; malformed input is well-framed Data packets that cannot be decoded."""
    from drivers.qtm.driver import QtmDriver
    from simulators.natnet.recording import load_recording
    from simulators.qtm.server import QtmServer

    recording = load_recording(shared_file("optical/cmu/cmu_dribble_shoot_basketball.c3d"))
    server = QtmServer(recording, port=0, loop=True).start()
    driver = QtmDriver("127.0.0.1", server.port, performer_id="conformance")
    return ConformanceRig(driver, "conformance", server.inject_malformed, server.pause, server.close)


#: Driver name (as in ``drivers.DRIVERS``) → its rig.
RIGS: dict[str, Callable[[SharedFile, Path], ConformanceRig]] = {
    "lsl": lsl_rig, "qtm": qtm_rig,
    "mvn": mvn_rig, "natnet": natnet_rig, "xbus": xbus_rig, "joycon": joycon_rig, "dualsense": dualsense_rig}
