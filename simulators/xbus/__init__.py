"""Virtual Xsens MTi(s) on ptys, streaming MTData2 from an IMU or optical recording.

``coach-live simulate xbus RECORDING [--link PATH] [--noise ...] [--bias ...] [--drift ...]``:
a BROAD ``.hdf5`` or Xsens ``.txt`` export gives one device; a real suit recording (a folder of MT
Manager exports or Xsens DOT CSVs, an OpenSim orientation ``.sto``) one device per sensor with
the recorded orientations; an optical recording (C3D, TRC, …) one device per segment with
signals synthesised from the joint centres.  Each device's
port path is printed; ``--link PATH`` makes a symlink instead (``PATH-<segment>`` for several).
"""

from __future__ import annotations

import argparse
import signal
import threading


def _floats(text: str, n: int, what: str) -> list[float]:
    from coach_live.errors import ConfigError
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise ConfigError(f"--{what} '{text}' needs {n} comma-separated numbers")
    return vals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", help="IMU recording (.hdf5 BROAD, Xsens .txt), suit recording (folder of MT "
                        "Manager exports or DOT CSVs, orientation .sto) or optical recording")
    parser.add_argument("--link", default=None, help="symlink to create for the device path (PATH-<segment> per sensor when there are several)")
    parser.add_argument("--noise", default="0,0,0", metavar="ACC,GYR,MAG|realistic",
                        help="white-noise σ added to synthesised signals (m/s², rad/s, µT), or 'realistic' "
                             "(MEMS-grade noise, bias and drift)")
    parser.add_argument("--bias", default="0,0", metavar="ACC,GYR", help="constant bias magnitudes")
    parser.add_argument("--drift", type=float, default=0.0, help="gyro bias random walk (rad/s per √s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--segments", default=None,
                        help="comma-separated segments for optical recordings (default the 8 lower-body ones)")
    parser.add_argument("--raw", action="store_true", help="no device quaternion (host must fuse)")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    parser.add_argument("--loop", action="store_true", help="start over at the end")
    parser.add_argument("--bus", action="store_true",
                        help="all sensors on one port, as a bus (bus ids 1, 2, ... in segment order)")


def run(args: argparse.Namespace) -> int:
    from simulators.imu_synth import LOWER_BODY_8, NoiseModel

    from .recordings import load_recordings
    from .virtual import VirtualMti

    if args.noise == "realistic":
        noise = NoiseModel.realistic(args.seed)
    else:
        a, g, m = _floats(args.noise, 3, "noise")
        noise = NoiseModel(acc_noise=a, gyr_noise=g, mag_noise=m, seed=args.seed)
    if args.bias != "0,0":
        noise.acc_bias, noise.gyr_bias = _floats(args.bias, 2, "bias")
    if args.drift:
        noise.gyr_drift = args.drift
    segments = tuple(args.segments.split(",")) if args.segments else LOWER_BODY_8
    recs = load_recordings(args.recording, segments=segments, noise=noise, quaternion=not args.raw)
    if args.bus and len(recs) > 1:
        dev = VirtualMti(recs, link=args.link, speed=args.speed, loop=args.loop)
        print(f"xbus simulator: bus of {', '.join(r.sensor_id for r in recs)} on {dev.start()}", flush=True)
        recs, devices = [], [dev]
    else:
        devices = []
    for k, rec in enumerate(recs):
        link = None
        if args.link:
            link = args.link if len(recs) == 1 else f"{args.link}-{rec.sensor_id}"
        dev = VirtualMti(rec, link=link, device_id=0x037003F8 + k, speed=args.speed, loop=args.loop)
        print(f"xbus simulator: {rec.sensor_id} on {dev.start()}", flush=True)
        devices.append(dev)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.is_set():
            if not args.loop and all(d.finished for d in devices):
                break
            stop.wait(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        for d in devices:
            d.stop()
    return 0
