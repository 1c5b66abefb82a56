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

from drivers.hid_imu import add_imu_driver_arguments, imu_sensor_id, run_imu_cli
from drivers.hid_socket import SocketTransport
from drivers.hid_transport import HidapiTransport, HidTransport

from . import protocol
from .driver import JoyConDriver, JoyConSession

__all__ = ["JoyConDriver", "JoyConSession", "protocol", "add_arguments", "run", "open_transport"]


def open_transport(serial: str | None = None, device: str | None = None) -> tuple[HidTransport, dict]:
    """Open a controller: the simulator at ``device`` (tcp://…) or a real one found by hidapi.

    Returns the transport and hidapi's description of the device (empty over TCP: the session
    then asks the device which controller it is).
    """
    if device:
        return SocketTransport(device), {}
    return HidapiTransport.find(protocol.VENDOR_ID, tuple(protocol.PRODUCT_CHOICES.values()), serial,
                                what="Joy-Con or Pro Controller")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_imu_driver_arguments(parser)
    parser.add_argument("--product", choices=sorted(protocol.PRODUCT_CHOICES),
                        help="which controller it is (default: from the device)")


def _open_driver(args: argparse.Namespace) -> JoyConDriver:
    transport, info = open_transport(args.serial, args.device)
    first = [transport]

    def reopen() -> HidTransport:
        return first.pop() if first else open_transport(args.serial, args.device)[0]

    product = protocol.PRODUCT_CHOICES[args.product] if args.product else info.get("product_id")
    usb = product == protocol.PRODUCT_PRO and info.get("bus_type") == 1  # hidapi: 1 = USB
    return JoyConDriver(reopen, product_id=product, sensor_id=imu_sensor_id(args, "joycon"), usb=usb)


def run(args: argparse.Namespace) -> int:
    return run_imu_cli(args, lambda: _open_driver(args))
