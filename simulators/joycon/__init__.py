"""Simulated Joy-Con / Pro Controller replaying a real IMU recording over a loopback socket.

``coach-live simulate joycon RECORDING [--port P] [--product left|right|pro] [--loop]`` serves a
simulated controller (:class:`~simulators.joycon.device.SimulatedJoyCon`: real report layouts,
SPI flash with calibration, subcommand replies, 0x30 reports every 15 ms with three samples at
200 Hz) on ``tcp://127.0.0.1:PORT`` and prints that endpoint; run
``coach-live drive joycon --device tcp://127.0.0.1:PORT`` against it.  No process can create a
real HID device here, so the device crosses processes through
:class:`drivers.hid_socket.SocketTransport`; in one process (tests) a driver takes the
simulated device object itself as its transport.  Each new connection gets a freshly plugged
device that starts the recording from the beginning.
"""

from __future__ import annotations

import argparse

from drivers.joycon import protocol

from .device import SimulatedJoyCon
from .hidsim import serve
from .recording import load_imu_recording

__all__ = ["SimulatedJoyCon", "add_arguments", "run", "add_hid_simulator_arguments"]


def add_hid_simulator_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by the simulated HID controllers."""
    parser.add_argument("recording", help="IMU recording: x-io Fusion CSV, Xsens text export or BROAD .hdf5 "
                                          "(e.g. shared/data/imu/xio-fusion/sensor_data.csv)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1; others need --allow-remote)")
    parser.add_argument("--allow-remote", action="store_true",
                        help="let --host be an address other than loopback: anyone who can reach it "
                             "drives the device (the link is unencrypted)")
    parser.add_argument("--port", type=int, default=0, help="TCP port (default 0: any free port, printed)")
    parser.add_argument("--loop", action="store_true", help="repeat the recording instead of going quiet at its end")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_hid_simulator_arguments(parser)
    parser.add_argument("--product", choices=sorted(protocol.PRODUCT_CHOICES), default="right",
                        help="which controller to simulate (default right)")


def run(args: argparse.Namespace) -> int:
    recording = load_imu_recording(args.recording)
    product = protocol.PRODUCT_CHOICES[args.product]
    try:
        serve(lambda: SimulatedJoyCon(recording, product_id=product, loop=args.loop), args.host, args.port,
              allow_remote=args.allow_remote)
    except KeyboardInterrupt:
        pass
    return 0
