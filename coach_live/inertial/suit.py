"""Suit configs (``configs/suits/*.toml``): which sensor sits on which segment, and segment lengths.

Layout (strict keys; a wrong key is a one-line error naming the valid ones)::

    [suit]
    name = "lower-body-8"
    filter = "madgwick"          # madgwick | mahony | ekf (used when a sensor sends no quaternion)
    gain = 0.08                  # optional filter gain
    pose = "npose"               # calibration pose: npose | tpose
    calibration_s = 2.0          # seconds held still in the pose (found anywhere in the data)
    still_rad_s = 0.2            # optional: every sensor slower than this counts as still
    heading = "movement"         # movement (knee bends after the pose) | pelvis (its +x points
                                 #   right) | degrees (the performer's right, from +x about up)
    lengths = "template"         # template | measured:<motion file> | expert:<name or path>
    height = 1.75                # scales the template (metres)

    [lengths]                    # optional given lengths (metres), override the source above
    r_thigh = 0.43

    [sensors.pelvis]             # one table per segment carrying a sensor
    port = "/dev/ttyUSB0"        # serial port (Xbus); sensors sharing a port form a bus,
    bus_id = 1                   #   told apart by bus id (default: their order, from 1), or
    device_id = "037003F8"       # Xsens device id on a bus, or
    hid_serial = "..."           # HID serial number (Joy-Con, DualSense)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coach_live.config import check_keys, load_toml
from coach_live.errors import ConfigError

from .body import POSES, SEGMENTS, Body, measure_offsets, template_offsets
from .calibration import HEADING_RULES, STILL_RAD_S
from .fusion import FILTERS

_SUIT_KEYS = frozenset({"name", "filter", "gain", "pose", "calibration_s", "lengths", "height", "performer",
                        "still_rad_s", "heading"})
_SENSOR_KEYS = frozenset({"port", "bus_id", "device_id", "hid_serial", "id"})
_TOP_KEYS = frozenset({"suit", "sensors", "lengths"})


@dataclass
class SensorSpec:
    """Where one sensor is found; ``id`` is the sensor id used in samples (default: the segment)."""

    segment: str
    id: str
    port: str | None = None
    bus_id: int | None = None
    device_id: str | None = None
    hid_serial: str | None = None


@dataclass
class Suit:
    name: str = "suit"
    filter: str = "madgwick"
    gain: float | None = None
    pose: str = "npose"
    calibration_s: float = 2.0
    lengths: str = "template"
    height: float = 1.75
    performer: str = "p1"
    still_rad_s: float = STILL_RAD_S
    heading: str | float = "movement"
    given_lengths: dict[str, float] = field(default_factory=dict)
    sensors: dict[str, SensorSpec] = field(default_factory=dict)

    def heading_rule(self) -> str | float:
        """The heading rule for :class:`~coach_live.inertial.calibration.SuitCalibrator`:
        ``"movement"``, ``"pelvis"``, or the configured angle in radians."""
        return self.heading if isinstance(self.heading, str) else float(np.radians(self.heading))

    def offsets(self) -> dict[str, dict[str, np.ndarray]]:
        """Joint offsets per segment from the configured length source, given lengths applied."""
        src = self.lengths
        if src == "template":
            return template_offsets(self.height, self.given_lengths)
        kind, _, arg = src.partition(":")
        if kind == "measured" and arg:
            from coach_live.io import load_motion
            offs = measure_offsets(load_motion(arg))
        elif kind == "expert" and arg:
            from coach_live.engine.expert import resolve_expert
            offs = measure_offsets(resolve_expert(arg).motion)
        else:
            raise ConfigError(f"suit lengths '{src}' not understood; use 'template', "
                              "'measured:<motion file>' or 'expert:<name>'")
        template = template_offsets(self.height)
        for seg, L in self.given_lengths.items():
            base = offs.get(seg) or template[seg]
            first = np.linalg.norm(next(iter(base.values())))
            offs[seg] = {j: v * (L / first) for j, v in base.items()}
        return offs

    def body(self, root_position: tuple[float, float, float] = (0.0, 1.0, 0.0)) -> Body:
        return Body(self.offsets(), {seg: s.id for seg, s in self.sensors.items()}, root_position)


def parse_suit(data: dict, where: str = "suit config") -> Suit:
    """A :class:`Suit` from parsed TOML, checking every key and value."""
    check_keys(data, _TOP_KEYS, where)
    head = data.get("suit", {})
    check_keys(head, _SUIT_KEYS, f"[suit] of {where}")
    suit = Suit(**{k: head[k] for k in head})
    if suit.filter not in FILTERS:
        raise ConfigError(f"filter '{suit.filter}' in {where}; choose one of {', '.join(FILTERS)}")
    if suit.pose not in POSES:
        raise ConfigError(f"pose '{suit.pose}' in {where}; choose one of {', '.join(POSES)}")
    if not _positive_number(suit.calibration_s):
        raise ConfigError(f"calibration_s in {where} must be a positive number of seconds")
    if not _positive_number(suit.still_rad_s):
        raise ConfigError(f"still_rad_s in {where} must be a positive angular speed (rad/s), e.g. {STILL_RAD_S}")
    if not (suit.heading in HEADING_RULES or (_number(suit.heading) and np.isfinite(suit.heading))):
        raise ConfigError(f"heading {suit.heading!r} in {where}; use {' or '.join(map(repr, HEADING_RULES))} "
                          "or an angle in degrees (the performer's right, from +x about up)")
    lengths = data.get("lengths", {})
    check_keys(lengths, frozenset(SEGMENTS), f"[lengths] of {where}")
    suit.given_lengths = {k: float(v) for k, v in lengths.items()}
    sensors = data.get("sensors", {})
    check_keys(sensors, frozenset(SEGMENTS), f"[sensors] of {where}")
    for seg, tab in sensors.items():
        check_keys(tab, _SENSOR_KEYS, f"[sensors.{seg}] of {where}")
        bus_id = tab.get("bus_id")
        if bus_id is not None and (not isinstance(bus_id, int) or not 1 <= bus_id <= 254):
            raise ConfigError(f"bus_id of [sensors.{seg}] in {where} must be an integer 1..254")
        suit.sensors[seg] = SensorSpec(seg, str(tab.get("id", seg)), tab.get("port"), bus_id,
                                       None if tab.get("device_id") is None else str(tab["device_id"]),
                                       tab.get("hid_serial"))
    if not suit.sensors:
        raise ConfigError(f"{where} names no sensors; add a [sensors.<segment>] table per sensor")
    return suit


def _number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _positive_number(v: object) -> bool:
    return _number(v) and 0 < v < float("inf")


def load_suit(path: str | Path) -> Suit:
    """Read and check a suit TOML file."""
    return parse_suit(load_toml(path), f"suit config '{path}'")
