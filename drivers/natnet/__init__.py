"""OptiTrack NatNet (Motive) driver: labelled markers or a skeleton → joint-centre frames.

``coach-live drive natnet --server HOST [--markerset NAME] [--performer ID] [--frames EP]
[--multicast]`` connects to Motive (unicast by default), decodes NatNet 2.5–4.2 and publishes
``hello/<performer>`` (joint names, at start and on change), ``frame/<performer>``,
``status/natnet`` once a second and ``end`` on exit, on the frames endpoint.
"""

from __future__ import annotations

import argparse
import signal
import threading


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--server", required=True, help="Motive's IP address or host name")
    parser.add_argument("--markerset", default=None,
                        help="marker-set config (name or path); default: chosen from the labels")
    parser.add_argument("--performer", default="p1", help="performer id in the topic (default p1)")
    parser.add_argument("--frames", default="tcp://127.0.0.1:5560",
                        help="ZeroMQ endpoint to publish frames on (default tcp://127.0.0.1:5560)")
    parser.add_argument("--bind", action="store_true", help="bind the frames endpoint instead of connecting")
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
    from coach_live.runtime.bus import Publisher

    from .driver import NatNetDriver
    from .protocol import parse_version

    try:
        bitstream = parse_version(args.bitstream) if args.bitstream else None
    except CoachLiveError as exc:
        raise CoachLiveError(f"--bitstream: {exc}") from None
    driver = NatNetDriver(args.server, command_port=args.command_port, data_port=args.data_port,
                          markerset=args.markerset, performer_id=args.performer, multicast=args.multicast,
                          multicast_group=args.multicast_group, bitstream=bitstream, source=args.source,
                          local=args.local)
    pub = Publisher(args.frames, bind=args.bind)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"natnet: reading {args.server}:{args.command_port}, publishing frame/{args.performer} on "
          f"{args.frames}", flush=True)
    announced: list[tuple[str, ...]] = []

    def sink(frame) -> None:
        if not announced or announced[-1] != frame.joints:     # joint names at start and on change
            announced.append(frame.joints)
            pub.send_hello(args.performer, frame.joints, source="optical")
        pub.send_frame(frame)

    try:
        driver.run(sink, lambda st: pub.send_status("natnet", st), stop)
    except KeyboardInterrupt:
        pass
    finally:
        if announced:
            pub.send_end(args.performer)
        pub.close()
    return 0
