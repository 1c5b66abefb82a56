"""Feedback truth on real recordings: the figures of docs/placement.md, printed and as JSON.

    python benchmarks/feedback_truth.py [--json PATH] [--data DIR]

Every case streams a real recording through the offline comparison (the live code path) and
measures what a coach would check:

- **cut**: an expert cut out of a recording (loose, mid-movement, another repetition), compared
  with the whole recording: the largest arrow on the very frames of the cut (median and max),
  the repetitions found, and the other repetitions' median largest arrow;
- **scaled**: the recording scaled about a ground point, turned and moved, against itself: the
  largest arrow inside the first repetition, and the size ratio found (should be 1 / scale);
- **shallower**: squatsAsym1 against a squat cut from squats1: the pelvis difference at the
  five bottoms (README minima);
- **loop**: a drop jump looped three times: the largest joint difference near each boundary
  beyond that frame's own difference (the recording compared on its own), and the repetitions.

It needs the shared real-data folder (``../shared/data`` beside the checkout, or ``--data``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from coach_live.engine.expert import Expert
from coach_live.engine.offline import run_compare
from coach_live.io import load_motion
from coach_live.normalize import yaw_matrix

CUTS = (("opencap-subject4/squats1.trc", ((0.5, 2.3), (0.9, 2.4), (3.0, 4.8), (6.0, 7.9))),
        ("opencap-subject4/squatsAsym1.trc", ((0.4, 2.4), (3.3, 5.2))),
        ("cmu/cmu_02_05.c3d", ((1.0, 3.0), (2.0, 3.5))))
SCALED = ("opencap-subject4/DJ1.trc", "opencap-subject4/squats1.trc", "cmu/cmu_02_05.c3d")
COPIES = ((1.15, 0.7, (2.0, 0.0, -1.0)), (0.85, -2.0, (-0.5, 0.2, 3.0)))
#: squatsAsym1's pelvis minima (shared data README)
ASYM_MINIMA = (1.29, 4.02, 6.75, 9.43, 12.27)


def _largest(f) -> float:
    return float(np.nanmax(f.distance))


def cut_case(data: Path, rec: str, cut: tuple[float, float]) -> dict:
    m = load_motion(data / "optical" / rec)
    fb, comp = run_compare(Expert.build(m, "rep", start=cut[0], stop=cut[1]), m)
    inside = [f for f in fb if not f.cue]
    same = np.array([_largest(f) for f in inside if cut[0] + 0.05 <= f.time_s <= cut[1] - 0.05])
    others = np.array([_largest(f) for f in inside if not cut[0] <= f.time_s <= cut[1]])
    return {"recording": rec, "cut_s": list(cut), "identical_median_m": float(np.median(same)),
            "identical_max_m": float(same.max()), "identical_p99_m": float(np.percentile(same, 99)),
            "repetitions": [[round(r.start_s, 2), round(r.end_s, 2)] for r in comp.repetitions],
            "others_median_largest_m": float(np.median(others))}


def scaled_case(data: Path, rec: str, scale: float, yaw: float, move: tuple) -> dict:
    m = load_motion(data / "optical" / rec)
    ground = np.array([0.3, 0.0, -0.2])
    pos = ((m.positions - ground) * scale + ground) @ yaw_matrix(yaw).T + np.array(move)
    fb, comp = run_compare(Expert.build(m, "expert"), replace(m, positions=pos))
    end = comp.segments[1].frame if len(comp.segments) > 1 else len(fb)
    inside = [_largest(f) for f in fb if not f.cue and f.frame < end]
    return {"recording": rec, "scale": scale, "yaw_rad": yaw, "move_m": list(move),
            "max_m": float(max(inside)), "size_ratio": float(comp.placement.scale),
            "expected_ratio": 1.0 / scale}


def shallower_case(data: Path) -> dict:
    squats = load_motion(data / "optical/opencap-subject4/squats1.trc")
    fb, comp = run_compare(Expert.build(squats, "rep", start=0.5, stop=2.3),
                           load_motion(data / "optical/opencap-subject4/squatsAsym1.trc"))
    pelvis = comp.joints.index("pelvis")
    dy = [float(min(fb, key=lambda f: abs(f.time_s - t)).diff[pelvis, 1]) for t in ASYM_MINIMA]
    return {"pelvis_dy_at_bottoms_m": dy}


def loop_case(data: Path, learner: str) -> dict:
    expert = Expert.build(load_motion(data / "optical/opencap-subject4/DJ1.trc"), "dj1")
    m = load_motion(data / f"optical/opencap-subject4/{learner}.trc")
    single, _ = run_compare(expert, m)
    real = {f.frame: _largest(f) for f in single if not f.cue}
    n = m.n_frames
    looped = replace(m, positions=np.concatenate([m.positions] * 3), valid=np.concatenate([m.valid] * 3),
                     times=np.arange(3 * n) / m.rate_hz)
    fb, comp = run_compare(expert, looped)
    beyond = [_largest(f) - real.get(f.frame % n, np.inf) for f in fb
              if not f.cue and min(abs(f.frame - n), abs(f.frame - 2 * n)) <= 30]
    return {"learner": learner, "largest_beyond_own_difference_m": float(max(beyond)),
            "repetitions": len(comp.repetitions), "cues": sorted({f.cue for f in fb if f.cue})[:3]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"),
                    help="the shared real-data folder")
    args = ap.parse_args(argv)
    data = Path(args.data)
    if not (data / "optical").is_dir():
        print(f"feedback_truth: no real data under {data}; pass --data", file=sys.stderr)
        return 2
    out = {"cut": [cut_case(data, rec, cut) for rec, cuts in CUTS for cut in cuts],
           "scaled": [scaled_case(data, rec, *c) for rec in SCALED for c in COPIES],
           "shallower": shallower_case(data),
           "loop": [loop_case(data, name) for name in ("DJ1", "DJAsym1")]}
    for c in out["cut"]:
        print(f"cut {c['recording']} {c['cut_s']}: identical median {c['identical_median_m'] * 1e3:.1f} mm, "
              f"max {c['identical_max_m'] * 1e3:.1f} mm; {len(c['repetitions'])} repetitions; "
              f"other repetitions {c['others_median_largest_m'] * 100:.1f} cm")
    for c in out["scaled"]:
        print(f"scaled {c['recording']} x{c['scale']}: max {c['max_m'] * 1e3:.2f} mm, size ratio "
              f"{c['size_ratio']:.5f} (expected {c['expected_ratio']:.5f})")
    print("shallower squats, pelvis dy at the 5 bottoms (cm):",
          " ".join(f"{d * 100:+.1f}" for d in out["shallower"]["pelvis_dy_at_bottoms_m"]))
    for c in out["loop"]:
        print(f"loop {c['learner']}: largest beyond its own difference {c['largest_beyond_own_difference_m'] * 100:.1f} cm, "
              f"{c['repetitions']} repetitions, cue e.g. {c['cues'][:1]}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
