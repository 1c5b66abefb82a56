"""Nintendo Joy-Con / Pro Controller over HID: IMU samples at 200 Hz in SI units.

``coach-live drive joycon [--serial S] [--device tcp://127.0.0.1:PORT] [--performer ID]
[--frames EP] [--config SESSION.toml] [--suit TOML]`` opens the first Joy-Con (L/R) or Pro
Controller that hidapi finds (vendor 0x057E), or a simulator started with ``coach-live simulate
joycon RECORDING``, reads its IMU calibration, enables full input mode 0x30 and streams.  With ``--suit`` the samples go
through the inertial body model and frames are published (endpoint and CurveZMQ keys from the
session config; without keys only on loopback); without it they are printed as CSV.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drivers.conformance import ConformanceRig, SharedFile, hid_rig, one_sensor_suit
from drivers.hid_imu import (SuitFrames, add_imu_driver_arguments, run_imu_driver,
                             suit_sensor_id)
from drivers.hid_socket import SocketTransport
from drivers.hid_transport import HidapiTransport, HidTransport
from drivers.publish import open_frames_publisher

from . import protocol
from .driver import JoyConDriver, JoyConSession

__all__ = ["JoyConDriver", "JoyConSession", "protocol", "add_arguments", "run", "open_transport",
           "conformance_setup"]

_PRODUCTS = {"left": protocol.PRODUCT_JOYCON_LEFT, "right": protocol.PRODUCT_JOYCON_RIGHT,
             "pro": protocol.PRODUCT_PRO}


def open_transport(serial: str | None = None, device: str | None = None) -> tuple[HidTransport, dict]:
    """Open a controller: the simulator at ``device`` (tcp://…) or a real one found by hidapi.

    Returns the transport and hidapi's description of the device (empty over TCP: the session
    then asks the device which controller it is).
    """
    if device:
        return SocketTransport(device), {}
    ids = (protocol.PRODUCT_JOYCON_LEFT, protocol.PRODUCT_JOYCON_RIGHT, protocol.PRODUCT_PRO)
    return HidapiTransport.find(protocol.VENDOR_ID, ids, serial, what="Joy-Con or Pro Controller")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_imu_driver_arguments(parser)
    parser.add_argument("--product", choices=sorted(_PRODUCTS),
                        help="which controller it is (default: from the device)")


def _sensor_id(args: argparse.Namespace) -> str:
    if args.sensor_id:
        return args.sensor_id
    return suit_sensor_id(args.suit, args.serial, "joycon") if args.suit else "joycon"


def _open_driver(args: argparse.Namespace) -> JoyConDriver:
    transport, info = open_transport(args.serial, args.device)
    first = [transport]

    def reopen() -> HidTransport:
        return first.pop() if first else open_transport(args.serial, args.device)[0]

    product = _PRODUCTS[args.product] if args.product else info.get("product_id")
    usb = product == protocol.PRODUCT_PRO and info.get("bus_type") == 1  # hidapi: 1 = USB
    return JoyConDriver(reopen, product_id=product, sensor_id=_sensor_id(args), usb=usb)


def run(args: argparse.Namespace) -> int:
    # before the controller is opened: a bad endpoint, config or missing keys stop here
    publisher = open_frames_publisher(args) if args.suit else None
    try:
        driver = _open_driver(args)
    except BaseException:
        if publisher is not None:
            publisher.close()
        raise
    return run_imu_driver(driver, args, publisher=publisher)


def conformance_setup(shared_file: SharedFile, tmp_dir: Path) -> ConformanceRig:
    """The driver conformance suite's rig: a simulated right Joy-Con over loopback TCP, one-sensor suit."""
    from simulators.joycon.device import SimulatedJoyCon
    from simulators.joycon.recording import load_imu_recording

    recording = load_imu_recording(shared_file("imu/scikit-kinematics/data_xsens.txt"))
    suit = one_sensor_suit(tmp_dir, "SIM-JC-0001", "jc")
    return hid_rig(lambda: SimulatedJoyCon(recording, realtime=True),
                   lambda ep: JoyConDriver(lambda: SocketTransport(ep), sensor_id="jc",
                                           consumer=SuitFrames(str(suit), "jc", "conformance")),
                   bad_report=b"\x30\x01\x02")  # a 0x30 report cut short
