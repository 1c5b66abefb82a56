"""OptiTrack NatNet (Motive) driver: labelled markers or a skeleton → joint-centre frames.

``coach-live drive natnet --server HOST [--markerset NAME] [--performer ID] [--frames EP]
[--config SESSION.toml] [--multicast]`` connects to Motive (unicast by default), decodes NatNet
2.5–4.2 and publishes ``hello/<performer>`` (joint names, at start and on change),
``frame/<performer>``, ``status/drive-natnet`` once a second and ``end`` on exit, on the frames
endpoint.  The session config gives the default frames endpoint and the CurveZMQ keys; without
keys the frames endpoint must be on loopback.
"""

from __future__ import annotations

import argparse

from drivers.publish import add_publisher_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--server", required=True, help="Motive's IP address or host name")
    parser.add_argument("--markerset", default=None,
                        help="marker-set config (name or path); default: chosen from the labels")
    parser.add_argument("--performer", default="p1", help="performer id in the topic (default p1)")
    add_publisher_arguments(parser)
    parser.add_argument("--multicast", action="store_true",
                        help="receive Motive's multicast stream instead of unicast")
    parser.add_argument("--multicast-group", default="239.255.42.99")
    parser.add_argument("--local", default="", help="local interface address (multicast, remote Motive)")
    parser.add_argument("--command-port", type=int, default=1510)
    parser.add_argument("--data-port", type=int, default=1511)
    parser.add_argument("--bitstream", default=None, help="ask Motive (NatNet ≥ 4) for this bitstream, e.g. 4.1")
    parser.add_argument("--source", choices=("auto", "markers", "skeleton"), default="auto",
                        help="joint centres from labelled markers or the streamed skeleton (default auto)")


def run(args: argparse.Namespace) -> int:
    from coach_live.errors import CoachLiveError
    from ..publish import open_with_publisher, publish_frames
    from .driver import NatNetDriver
    from .protocol import parse_version

    try:
        bitstream = parse_version(args.bitstream) if args.bitstream else None
    except CoachLiveError as exc:
        raise CoachLiveError(f"--bitstream: {exc}") from None
    pub, driver = open_with_publisher(args, lambda: NatNetDriver(  # the publisher before Motive is contacted
        args.server, command_port=args.command_port, data_port=args.data_port, markerset=args.markerset,
        performer_id=args.performer, multicast=args.multicast, multicast_group=args.multicast_group,
        bitstream=bitstream, source=args.source, local=args.local))
    print(f"natnet: reading {args.server}:{args.command_port}, publishing frame/{args.performer} on "
          f"{pub.endpoint}", flush=True)
    publish_frames(driver, pub, args.performer)
    return 0
