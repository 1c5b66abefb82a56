"""``coach-live convert FILE -o OUT.(csv|npz)``: write a recording's joint centres."""

from __future__ import annotations

import argparse

from ..io import load_motion, save_motion


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="recording: .c3d, .trc, .bvh, .csv or .npz")
    parser.add_argument("-o", "--output", required=True, help="output file, .csv (wide format) or .npz")
    parser.add_argument("--markerset", help="marker-set name or TOML path (default: chosen from the labels)")
    parser.add_argument("--up", help="vertical axis of the input (X, Y, Z, -X, ...); default: detected")


def run(args: argparse.Namespace) -> int:
    motion = load_motion(args.file, markerset=args.markerset, up=args.up)
    save_motion(motion, args.output)
    print(f"wrote {args.output}: {motion.n_frames} frames, {len(motion.joints)} joints")
    return 0
