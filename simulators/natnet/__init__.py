"""NatNet simulator: replays a recording as Motive streams it (unicast, 127.0.0.1:1510/1511).

``coach-live simulate natnet RECORDING [--bitstream 3.1|4.1] [--speed X] [--loop]
[--command-port 1510] [--data-port 1511] [--skeleton [--no-markers]] [--wait]`` plus fault
injection ``--drop F --duplicate F --reorder F --corrupt F --jitter-ms X --seed N``.

It serves 127.0.0.1 only: ``--host`` beyond loopback (``0.0.0.0``, a LAN address) is refused
unless ``--allow-remote`` says the simulator is meant to be reached from other machines.
"""

from __future__ import annotations

import argparse
import signal
import threading


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="marker file (C3D, TRC) or joint-centre recording")
    parser.add_argument("--bitstream", default="3.1", help="NatNet bitstream to speak (default 3.1; 4.1)")
    parser.add_argument("--speed", type=float, default=1.0, help="replay speed factor (default 1)")
    parser.add_argument("--loop", action="store_true", help="start over at the end (frame numbers go on)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1; others need --allow-remote)")
    parser.add_argument("--allow-remote", action="store_true",
                        help="allow a --host beyond loopback, so that other machines can connect")
    parser.add_argument("--command-port", type=int, default=1510)
    parser.add_argument("--data-port", type=int, default=1511)
    parser.add_argument("--wait", action="store_true",
                        help="start the replay when the first client connects (Motive streams regardless)")
    parser.add_argument("--skeleton", action="store_true", help="also stream the joint centres as a skeleton")
    parser.add_argument("--no-markers", action="store_true",
                        help="stream only the skeleton, no labelled markers (with --skeleton)")
    parser.add_argument("--markerset", default=None, help="marker set for the joint centres (--skeleton)")
    parser.add_argument("--joints", action="store_true",
                        help="stream the joint centres as markers of the 'coach_live' set, not the raw markers")
    for name in ("drop", "duplicate", "reorder", "corrupt"):
        parser.add_argument(f"--{name}", type=float, default=0.0, metavar="F",
                            help=f"fraction of frame packets to {name} (fault injection)")
    parser.add_argument("--jitter-ms", type=float, default=0.0, help="random extra delay per packet, up to X ms")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fault injector")


def run(args: argparse.Namespace) -> int:
    from coach_live.errors import CoachLiveError
    from drivers.natnet.protocol import parse_version

    from .recording import load_recording
    from .server import Faults, NatNetServer, check_loopback

    try:
        check_loopback(args.host, args.allow_remote)     # before a long recording is read
    except ValueError as exc:
        raise CoachLiveError(str(exc)) from None
    version = parse_version(args.bitstream)
    if version not in ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2)):
        raise CoachLiveError(f"--bitstream {args.bitstream}: the simulator speaks 3.0 to 4.2; use 3.1 or 4.1")
    rec = load_recording(args.recording, markerset=args.markerset, joints=args.joints)
    try:
        faults = Faults(args.drop, args.duplicate, args.reorder, args.corrupt, args.jitter_ms, args.seed)
        server = NatNetServer(rec, host=args.host, command_port=args.command_port, data_port=args.data_port,
                              bitstream=version, speed=args.speed, loop=args.loop, skeleton=args.skeleton,
                              markers=not args.no_markers, faults=faults, wait_for_client=args.wait,
                              allow_remote=args.allow_remote)
    except (ValueError, OSError) as exc:
        raise CoachLiveError(str(exc)) from None
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"natnet simulator: {args.recording} ({len(rec.times)} frames at {rec.rate_hz:g} Hz, "
          f"{len(rec.labels)} markers, set '{rec.set_name}') on {server.host}:{server.command_port}/"
          f"{server.data_port}, bitstream {version[0]}.{version[1]}", flush=True)
    try:
        server.serve(stop) if args.loop else _serve_once(server, stop)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    st = server.stats
    print(f"natnet simulator: sent {st.frames} frames ({st.dropped} dropped, {st.duplicated} duplicated, "
          f"{st.reordered} reordered, {st.corrupted} corrupted), {st.connects} connects", flush=True)
    return 0


def _serve_once(server, stop: threading.Event) -> None:
    """Serve until the recording has been sent once (then linger 0.5 s for late requests)."""
    t = threading.Thread(target=server.serve, args=(stop,), daemon=True)
    t.start()
    while not server.finished.wait(0.1):
        if stop.is_set():
            break
    stop.wait(0.5)
    stop.set()
    t.join(timeout=2.0)
