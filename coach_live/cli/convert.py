"""``coach-live convert FILE -o OUT.(csv|npz)``: write a recording's joint centres."""

from __future__ import annotations

import argparse

from ..io import save_motion
from .inspect import RECORDING_HELP, add_recording_arguments, load_recording


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help=RECORDING_HELP)
    parser.add_argument("-o", "--output", required=True, help="output file, .csv (wide format) or .npz")
    add_recording_arguments(parser)


def run(args: argparse.Namespace) -> int:
    motion = load_recording(args)
    save_motion(motion, args.output)
    print(f"wrote {args.output}: {motion.n_frames} frames, {len(motion.joints)} joints")
    return 0
