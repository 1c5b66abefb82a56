"""``coach-live inspect FILE``: what a recording holds and how it was read.

Prints rate, frames, duration, the joints found, the marker set chosen, gaps filled and left,
and the units and up axis detected; for a suit recording (a folder of MT Manager exports or
Xsens DOT CSVs, an OpenSim orientation ``.sto``) also the sensors and their segments, the lost
packets per sensor and how many were bridged, the still period found and where the heading came
from.  ``--json`` prints the same as one JSON object.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from ..errors import ConfigError
from ..io import load_motion
from ..model import Motion

RECORDING_HELP = ("recording: .c3d, .trc, .bvh, .csv (joint centres), .npz, or a suit recording (a folder of "
                  "MT Manager .txt exports or Xsens DOT CSVs, an OpenSim orientation .sto)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help=RECORDING_HELP)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    add_recording_arguments(parser)


def add_recording_arguments(parser: argparse.ArgumentParser) -> None:
    """How a recording is read (``inspect`` and ``convert``): marker set and up axis for marker
    files; sensor mapping, suit config and still period for suit recordings."""
    parser.add_argument("--markerset", help="marker-set name or TOML path (default: chosen from the labels)")
    parser.add_argument("--up", help="vertical axis of the file (X, Y, Z, -X, ...); default: detected")
    parser.add_argument("--mapping", metavar="XML", help="suit recordings: OpenSense sensor mapping "
                        "(default: the one beside the recording, or the DOT files' names)")
    parser.add_argument("--suit", metavar="TOML", help="suit recordings: suit config for segment lengths, "
                        "calibration pose, still period and heading rule (default: a 1.75 m template body)")
    parser.add_argument("--calibration-s", type=float, metavar="S",
                        help="suit recordings: seconds the performer stands still (default: the suit's, 2 s)")


def load_recording(args: argparse.Namespace) -> Motion:
    """The recording ``args.file`` read as the options say; a suit option on a file that is not
    a suit recording is a one-line error."""
    from ..io.imu_files import is_imu_recording

    suit_options = {k: getattr(args, k, None) for k in ("mapping", "suit", "calibration_s")}
    given = [f"--{k.replace('_', '-')}" for k, v in suit_options.items() if v is not None]
    if not is_imu_recording(args.file):
        if given:
            raise ConfigError(f"{', '.join(given)} apply to suit recordings only; '{args.file}' is not one")
        return load_motion(args.file, markerset=args.markerset, up=args.up)
    from ..inertial.recording import load_imu_motion
    from ..inertial.suit import Suit, load_suit

    suit = load_suit(args.suit) if args.suit else Suit(name="recording")
    if args.calibration_s is not None:
        if not args.calibration_s > 0:
            raise ConfigError(f"--calibration-s {args.calibration_s:g}: give a positive number of seconds")
        suit.calibration_s = args.calibration_s
    if args.markerset is not None or args.up is not None:
        raise ConfigError("--markerset and --up apply to marker files; a suit recording has neither")
    return load_imu_motion(args.file, suit=suit, mapping=args.mapping)


def describe(path: str, markerset: str | None = None, up: str | None = None, motion: Motion | None = None) -> dict:
    """The facts ``inspect`` prints, as plain data (of ``motion`` when given, read from ``path``
    otherwise)."""
    m = motion if motion is not None else load_motion(path, markerset=markerset, up=up)
    filled = m.meta.get("filled")
    info = {
        "file": str(path),
        "format": m.meta.get("format"),
        "rate_hz": float(m.rate_hz),
        "frames": int(m.n_frames),
        "duration_s": float(m.duration),
        "joints": list(m.joints),
        "markerset": m.meta.get("markerset"),
        "units": m.meta.get("units"),
        "up": m.meta.get("up"),
        "up_source": m.meta.get("up_source"),
        "marker_gaps_filled": m.meta.get("gaps_filled", 0),
        "marker_gaps_left": m.meta.get("gaps_left", 0),
        "gaps_filled": int(np.sum(filled)) if isinstance(filled, np.ndarray) else 0,
        "gaps_left": int((~m.valid).sum()),
        "valid_fraction": float(m.valid.mean()) if m.valid.size else 0.0,
    }
    if "calibration" in m.meta and "sensors" in m.meta:
        cal = m.meta["calibration"]
        info["suit"] = {"sensors": dict(m.meta["sensors"]), "packets": m.meta["gaps"],
                        "still_window": cal["still_window"], "phase": cal["phase"],
                        "heading_source": cal["heading_source"], "heading_deg": cal["heading_deg"],
                        "note": cal["note"]}
    return info


def run(args: argparse.Namespace) -> int:
    info = describe(args.file, motion=load_recording(args))
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"{info['file']}: {info['format']}, {info['frames']} frames at {info['rate_hz']:g} Hz "
          f"({info['duration_s']:.3f} s)")
    print(f"  marker set: {info['markerset'] or '-'}; units: {info['units']}; up: {info['up']} "
          f"({info['up_source'] or 'file'})")
    print(f"  joints ({len(info['joints'])}): {', '.join(info['joints'])}")
    print(f"  gaps: {info['gaps_filled']} joint samples filled, {info['gaps_left']} left invalid "
          f"(markers: {info['marker_gaps_filled']} filled, {info['marker_gaps_left']} left)")
    if "suit" in info:
        _print_suit(info["suit"])
    return 0


def _print_suit(suit: dict) -> None:
    """The suit part of ``inspect``: sensors, lost packets, still period, heading."""
    for segment, sensor in sorted(suit["sensors"].items()):
        p = suit["packets"][sensor]
        print(f"  sensor {sensor} on {segment}: {p['missing']} packets lost in {p['gaps']} gaps, "
              f"{p['bridged']} samples bridged, {p['left']} left")
    w = suit["still_window"]
    print(f"  still: {w['start_s']:.2f}-{w['end_s']:.2f} s; heading {suit['heading_deg']:.1f} deg from "
          f"{suit['heading_source']} ({suit['phase']}: {suit['note']})")
