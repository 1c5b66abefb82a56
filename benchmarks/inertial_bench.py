"""Inertial path cost per frame: decode + fusion + kinematics for a 17-sensor suit at 240 Hz.

Each frame is 17 framed Xbus MTData2 messages (packet counter, sample time fine, acceleration,
rate of turn, magnetic field; float32), as a full-body suit sends them.  Per frame the bench
deframes all 17, decodes them together (``BatchDecoder``: one configuration, one numpy view), steps the vectorised Madgwick filter for all sensors at once, and
solves the body model for the joint centres.  With ``--device-quat`` the messages carry the
device quaternion instead and fusion is skipped.  Also reports the BROAD trial 02 orientation
RMSE per filter on the whole movement phase with ``--broad``.

    python benchmarks/inertial_bench.py [--frames N] [--quick] [--json PATH] [--broad]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coach_live.inertial.body import SEGMENTS, Body, template_offsets  # noqa: E402
from coach_live.inertial.fusion import SuitMadgwick  # noqa: E402
from coach_live.inertial.rotations import matrix_to_quat, rotvec_to_matrix  # noqa: E402
from drivers.xbus import protocol as xp  # noqa: E402

RATE = 240.0


def make_messages(n_frames: int, quaternion: bool, seed: int = 0) -> list[list[bytes]]:
    """Per frame, one framed MTData2 message per sensor of a gently moving 17-sensor suit."""
    rng = np.random.default_rng(seed)
    segs = list(SEGMENTS)
    w = rng.normal(0, 0.5, (len(segs), 3))
    frames = []
    for k in range(n_frames):
        t = k / RATE
        msgs = []
        for i in range(len(segs)):
            gyr = w[i] * np.cos(t)
            r = rotvec_to_matrix(w[i] * np.sin(t))
            acc = r.T @ [0.0, 0.0, 9.81] + rng.normal(0, 0.02, 3)
            mag = r.T @ [0.0, 20.0, -44.0]
            items = [(0x1020, k & 0xFFFF), (0x1060, int(t * 10000))]
            if quaternion:
                items.append((0x2010, matrix_to_quat(r)))
            items += [(0x4020, acc), (0x8020, gyr), (0xC020, mag)]
            msgs.append(xp.encode_message(xp.MID_MTDATA2, xp.encode_mtdata2(items)))
        frames.append(msgs)
    return frames


def run(n_frames: int, quaternion: bool) -> dict:
    segs = list(SEGMENTS)
    body = Body(template_offsets(), {s: s for s in segs})
    parsers = [xp.XbusParser() for _ in segs]
    fusion = SuitMadgwick(len(segs))
    data = make_messages(n_frames, quaternion)
    decoder = xp.BatchDecoder()
    times = []
    for k, msgs in enumerate(data):
        t0 = time.perf_counter_ns()
        payloads = [parsers[i].feed(raw)[0].data for i, raw in enumerate(msgs)]
        d = decoder.decode(payloads)
        t = d["SampleTimeFine"][:, 0] / 10000.0
        acc, gyr, mag = d["Acceleration"], d["RateOfTurn"], d["MagneticField"]
        quat = d.get("Quaternion")
        q = quat if quaternion else fusion.update(t, gyr, acc, mag)
        if k == 0:
            body.calibrate(dict(zip(segs, q)))
        pos = body.solve_array(q)
        times.append(time.perf_counter_ns() - t0)
        assert np.isfinite(pos).all()
    ms = np.array(times[10:]) / 1e6
    return {"sensors": len(segs), "rate_hz": RATE, "frames": len(ms), "device_quaternion": quaternion,
            "p50_ms": round(float(np.percentile(ms, 50)), 4), "p99_ms": round(float(np.percentile(ms, 99)), 4),
            "mean_ms": round(float(ms.mean()), 4), "max_ms": round(float(ms.max()), 4),
            "budget_ms": round(1000 / RATE, 3)}


def broad_rmse() -> dict:
    """Orientation RMSE (deg, heading-aligned) per filter on BROAD 02's whole movement phase."""
    import h5py

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from conftest import SHARED_DATA
    from test_inertial_fusion import heading_aligned_rmse_deg

    from coach_live.inertial.fusion import FILTERS, filter_recording

    path = SHARED_DATA / "imu/broad/02_undisturbed_slow_rotation_B.hdf5"
    with h5py.File(path, "r") as f:
        d = {k: np.asarray(f[k]) for k in ("imu_acc", "imu_gyr", "imu_mag", "opt_quat", "movement")}
        rate = float(f.attrs["sampling_rate"])
    t = np.arange(len(d["imu_acc"])) / rate
    out = {}
    for m in FILTERS:
        q = filter_recording(t, d["imu_gyr"], d["imu_acc"], d["imu_mag"], m)
        out[m] = round(heading_aligned_rmse_deg(q, d["opt_quat"], d["movement"]), 3)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2400, help="frames to time (default 2400 = 10 s)")
    ap.add_argument("--quick", action="store_true", help="240 frames only (a smoke run)")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--broad", action="store_true", help="also run every filter over all of BROAD 02")
    args = ap.parse_args(argv)
    n = 240 if args.quick else args.frames
    result = run(n, quaternion=False)
    result["device_quaternion_path"] = run(n, quaternion=True)
    if args.broad:
        result["broad02_rmse_deg"] = broad_rmse()
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
