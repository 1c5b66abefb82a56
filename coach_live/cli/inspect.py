"""``coach-live inspect FILE``: what a recording holds and how it was read.

Prints rate, frames, duration, the joints found, the marker set chosen, gaps filled and left,
and the units and up axis detected; ``--json`` prints the same as one JSON object.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from ..io import load_motion


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="recording: .c3d, .trc, .bvh, .csv (joint centres) or .npz")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--markerset", help="marker-set name or TOML path (default: chosen from the labels)")
    parser.add_argument("--up", help="vertical axis of the file (X, Y, Z, -X, ...); default: detected")


def describe(path: str, markerset: str | None = None, up: str | None = None) -> dict:
    """The facts ``inspect`` prints, as plain data."""
    m = load_motion(path, markerset=markerset, up=up)
    filled = m.meta.get("filled")
    return {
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


def run(args: argparse.Namespace) -> int:
    info = describe(args.file, markerset=args.markerset, up=args.up)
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
    return 0
