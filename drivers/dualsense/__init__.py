"""Sony DualSense over USB HID: IMU samples at 250 Hz in SI units.

``coach-live drive dualsense [--serial S] [--device tcp://127.0.0.1:PORT] [--performer ID]
[--frames EP] [--config SESSION.toml] [--suit TOML]`` opens the first DualSense (or Edge) that
hidapi finds (vendor 0x054C), or a simulator started with ``coach-live simulate dualsense
RECORDING``, reads the IMU calibration (feature report 0x05) and streams input report 0x01.  With ``--suit`` the samples go
through the inertial body model and frames are published (endpoint and CurveZMQ keys from the
session config; without keys only on loopback); without it they are printed as CSV.
Bluetooth report 0x31 is not decoded yet: connect the controller by USB.
"""

from __future__ import annotations

import argparse

from coach_live.errors import DeviceError
from drivers.hid_imu import add_imu_driver_arguments, imu_sensor_id, run_imu_cli
from drivers.hid_socket import SocketTransport
from drivers.hid_transport import HidapiTransport, HidTransport

from . import protocol
from .driver import DualSenseDriver, DualSenseSession

__all__ = ["DualSenseDriver", "DualSenseSession", "protocol", "add_arguments", "run", "open_transport"]


def open_transport(serial: str | None = None, device: str | None = None) -> HidTransport:
    """Open a DualSense: the simulator at ``device`` (tcp://…) or a real one found by hidapi."""
    if device:
        return SocketTransport(device)
    transport, info = HidapiTransport.find(protocol.VENDOR_ID, protocol.PRODUCT_IDS, serial, what="DualSense")
    if info.get("bus_type") == 2:  # hidapi: 2 = Bluetooth
        transport.close()
        raise DeviceError("DualSense is connected by Bluetooth, whose report 0x31 is not supported "
                          "yet; connect it with a USB cable")
    return transport


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_imu_driver_arguments(parser)


def run(args: argparse.Namespace) -> int:
    return run_imu_cli(args, lambda: DualSenseDriver(lambda: open_transport(args.serial, args.device),
                                                     sensor_id=imu_sensor_id(args, "dualsense")))
