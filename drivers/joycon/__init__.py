"""Nintendo Joy-Con / Pro Controller over HID: IMU samples at 200 Hz in SI units.

``coach-live drive joycon [--serial S] [--device tcp://127.0.0.1:PORT] [--performer ID]
[--frames EP] [--suit TOML]`` opens the first Joy-Con (L/R) or Pro Controller that hidapi finds
(vendor 0x057E), or a simulator started with ``coach-live simulate joycon RECORDING``, reads its
IMU calibration, enables full input mode 0x30 and streams.  With ``--suit`` the samples go
through the inertial body model and frames are published; without it they are printed as CSV.
"""

from __future__ import annotations

import argparse

from drivers.hid_transport import (HidapiTransport, HidTransport, SocketTransport,
                                   add_imu_driver_arguments, run_imu_driver,
                                   suit_sensor_id)

from . import protocol
from .driver import JoyConDriver, JoyConSession

__all__ = ["JoyConDriver", "JoyConSession", "protocol", "add_arguments", "run", "open_transport"]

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


def run(args: argparse.Namespace) -> int:
    transport, info = open_transport(args.serial, args.device)
    first = [transport]

    def reopen() -> HidTransport:
        return first.pop() if first else open_transport(args.serial, args.device)[0]

    product = _PRODUCTS[args.product] if args.product else info.get("product_id")
    usb = product == protocol.PRODUCT_PRO and info.get("bus_type") == 1  # hidapi: 1 = USB
    driver = JoyConDriver(reopen, product_id=product, sensor_id=_sensor_id(args), usb=usb)
    return run_imu_driver(driver, args)
