"""Simulated DualSense (USB) replaying a real IMU recording over a loopback socket.

``coach-live simulate dualsense RECORDING [--port P] [--loop]`` serves a simulated DualSense
(:class:`~simulators.dualsense.device.SimulatedDualSense`: report 0x01 at 250 Hz, calibration
feature report 0x05) on ``tcp://127.0.0.1:PORT`` and prints that endpoint; run
``coach-live drive dualsense --device tcp://127.0.0.1:PORT`` against it.  As with the Joy-Con
simulator, the device crosses processes through :class:`drivers.hid_socket.SocketTransport`,
and a driver in the same process takes the device object itself as its transport.
"""

from __future__ import annotations

import argparse

from simulators.joycon import add_hid_simulator_arguments
from simulators.joycon.hidsim import serve
from simulators.joycon.recording import load_imu_recording

from .device import SimulatedDualSense

__all__ = ["SimulatedDualSense", "add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_hid_simulator_arguments(parser)


def run(args: argparse.Namespace) -> int:
    recording = load_imu_recording(args.recording)
    try:
        serve(lambda: SimulatedDualSense(recording, loop=args.loop), args.host, args.port,
              allow_remote=args.allow_remote)
    except KeyboardInterrupt:
        pass
    return 0
