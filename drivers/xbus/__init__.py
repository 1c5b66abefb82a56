"""Xsens MTi (Xbus, MTData2) driver: serial ports → fused orientations → joint-centre frames.

``coach-live drive xbus --port [SEGMENT=]PATH [--port ...] [--bus PATH=SEG,SEG,...] [--suit TOML]
[--performer ID] [--frames EP] [--config SESSION.toml]`` configures each MTi (quaternion, acceleration,
rate of turn, magnetic field, packet counter, sample time fine), calibrates once the performer has
stood still in the suit's pose for ``calibration_s`` and takes the heading from the first knee
bends after it (:mod:`coach_live.inertial.calibration`; ``--heading`` or the suit's ``heading``
chooses another rule), and publishes ``hello/<performer>`` (joint names, source "inertial"),
``frame/<performer>`` (source kind "inertial" in the wire header), ``status/drive-xbus`` once a second
and ``end`` on exit.  The session config gives the default frames endpoint and the CurveZMQ
keys; without keys the frames endpoint must be on loopback.  A frame's ``capture_ns`` is
``time.monotonic_ns()`` right after the serial read that brought its reference sensor's sample.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ..publish import add_publisher_arguments

if TYPE_CHECKING:
    from .driver import XbusDriver

_PRECISIONS = {"float32": 0, "fp1220": 1, "fp1632": 2, "float64": 3}
_COORDS = {"enu": 0x0, "ned": 0x4, "nwu": 0x8}
#: Segments given to ports named without one, in this order.
_DEFAULT_ORDER = ("pelvis", "trunk", "r_thigh", "l_thigh", "r_shank", "l_shank", "r_foot", "l_foot", "head",
                  "r_clavicle", "l_clavicle", "r_upper_arm", "l_upper_arm", "r_forearm", "l_forearm",
                  "r_hand", "l_hand")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", action="append", default=[], metavar="[SEGMENT=]PATH",
                        help="serial port of one MTi, optionally with its segment (repeat per sensor; "
                             "unnamed ports take pelvis, trunk, r_thigh, l_thigh, ... in turn); "
                             "default: the ports in the suit config")
    parser.add_argument("--bus", action="append", default=[], metavar="PATH=SEG,SEG,...",
                        help="several sensors on one port, bus ids 1, 2, ... in the order given")
    parser.add_argument("--suit", default=None, help="suit config TOML (sensor → segment, lengths)")
    parser.add_argument("--performer", default=None, help="performer id in the topic (default: suit's, or p1)")
    parser.add_argument("--heading", default=None, metavar="movement|pelvis|DEGREES",
                        help="where the heading comes from: knee bends after the still pose (movement, the "
                             "default), the pelvis sensor's +x pointing right (pelvis), or a fixed angle "
                             "about the vertical in degrees; overrides the suit's heading")
    add_publisher_arguments(parser)
    parser.add_argument("--baud", type=int, default=115200)
    parser.add_argument("--precision", choices=sorted(_PRECISIONS), default="float32",
                        help="MTData2 precision to request (default float32)")
    parser.add_argument("--coords", choices=sorted(_COORDS), default="enu",
                        help="orientation coordinate system to request (default enu)")
    parser.add_argument("--raw", action="store_true",
                        help="ask for raw signals only and fuse on the host (no device quaternion)")


def build_driver(args: argparse.Namespace) -> "XbusDriver":
    """The driver described by the CLI arguments (also used by tests)."""
    from coach_live.errors import ConfigError
    from coach_live.inertial.body import SEGMENTS
    from coach_live.inertial.suit import SensorSpec, Suit, load_suit

    from .device import MtiDevice
    from .driver import XbusDriver

    suit = load_suit(args.suit) if args.suit else Suit(name="cli")
    if getattr(args, "heading", None) is not None:
        suit.heading = _heading_option(args.heading)
    if args.port or args.bus:
        suit.sensors = {}
        for spec in args.bus:
            path, sep, segs = spec.rpartition("=")
            if not sep or not path or not segs:
                raise ConfigError(f"--bus {spec}: write PATH=SEGMENT,SEGMENT,...")
            for k, seg in enumerate(segs.split(",")):
                if seg not in SEGMENTS:
                    raise ConfigError(f"--bus {spec}: unknown segment '{seg}'; use one of {', '.join(SEGMENTS)}")
                suit.sensors[seg] = SensorSpec(seg, seg, port=path, bus_id=k + 1)
        unnamed = iter(s for s in _DEFAULT_ORDER if not any(p.startswith(f"{s}=") for p in args.port))
        for spec in args.port:
            seg, sep, path = spec.partition("=")
            if not sep:
                seg, path = next(unnamed, "pelvis"), spec
            if seg not in SEGMENTS:
                raise ConfigError(f"--port {spec}: unknown segment '{seg}'; use one of {', '.join(SEGMENTS)}")
            suit.sensors[seg] = SensorSpec(seg, seg, port=path)
    if not suit.sensors:
        raise ConfigError("no sensors: give --port [SEGMENT=]PATH, --bus PATH=SEG,SEG or a --suit config with ports")
    noport = [s for s, spec in suit.sensors.items() if not spec.port]
    if noport:
        raise ConfigError(f"segment(s) {', '.join(noport)} have no serial port; add port = \"...\" "
                          "to their [sensors.<segment>] table or pass --port SEGMENT=PATH")
    order = ["pelvis"] + [s for s in suit.sensors if s != "pelvis"] if "pelvis" in suit.sensors else list(suit.sensors)
    ports: dict[str, list[str]] = {}
    for seg in order:
        ports.setdefault(suit.sensors[seg].port, []).append(seg)
    devices = []
    for port, segs in ports.items():
        bus = None
        if len(segs) > 1:  # several sensors on one port: a bus
            bus = {suit.sensors[s].bus_id or k + 1: suit.sensors[s].id for k, s in enumerate(segs)}
            if len(bus) < len(segs):
                raise ConfigError(f"sensors on '{port}' share a bus id; give each a distinct bus_id")
        devices.append(MtiDevice(port, suit.sensors[segs[0]].id, bus=bus, baudrate=args.baud,
                                 precision=_PRECISIONS[args.precision], coords=_COORDS[args.coords],
                                 quaternion=not args.raw))
    return XbusDriver(devices, suit.body(), args.performer or suit.performer, filter=suit.filter,
                      gain=suit.gain, pose=suit.pose, calibration_s=suit.calibration_s,
                      still_rad_s=suit.still_rad_s, heading=suit.heading_rule())


def _heading_option(text: str) -> str | float:
    """``--heading``: a rule name or an angle in degrees (the suit's ``heading`` key, from the CLI)."""
    import math

    from coach_live.errors import ConfigError
    from coach_live.inertial.calibration import HEADING_RULES

    if text in HEADING_RULES:
        return text
    try:
        degrees = float(text)
    except ValueError:
        degrees = math.nan
    if not math.isfinite(degrees):
        raise ConfigError(f"--heading {text!r}: use {' or '.join(HEADING_RULES)} or an angle in degrees")
    return degrees


def run(args: argparse.Namespace) -> int:
    from coach_live.errors import DeviceError
    from ..publish import open_with_publisher, publish_frames

    driver = build_driver(args)

    def connect() -> "XbusDriver":
        driver.connect()
        if not any(d.connected for d in driver.devices):
            driver.close()
            raise DeviceError(driver.devices[0].last_error or "no MTi answered")
        return driver

    pub, _ = open_with_publisher(args, connect)          # the publisher before any port is opened
    print(f"xbus: {len(driver.devices)} sensor(s); stand still in the calibration pose, then walk a few "
          f"steps or bend the knees twice; publishing "
          f"frame/{driver.performer_id} on {pub.endpoint}", flush=True)
    publish_frames(driver, pub, driver.performer_id)
    return 0
