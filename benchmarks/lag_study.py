"""The fixed lag's trade-off on real pairs: alignment error against lag, and the latency it adds.

    python benchmarks/lag_study.py [--json PATH] [--quick] [--data DIR]

The figures of docs/latency.md.  Pairs (expert, learner):

- **cmu strike** (bundled, always): the first strike of ``coach_live/data/cmu_02_05.c3d``, cut
  as ``coach-live demo`` cuts it, against the whole trial (nine strikes at three heights);
- **squats** and **drop jump** (when the shared real-data folder is there, else skipped with
  the reason printed): a squat cut from OpenCap subject 4's ``squats1.trc`` (0.5-2.3 s, as
  benchmarks/feedback_truth.py cuts it) against ``squatsAsym1.trc``; ``DJ1.trc`` against
  ``DJAsym1.trc``.

Each learner is streamed once through the offline comparison at the default settings (the
live code path); its output frames inside repetitions, per alignment segment (a repetition,
with the lead-in its first frame may match), are the poses the aligner works on.  For each lag
an :class:`~coach_live.engine.align.OnlineAligner` with the engine's band, loss and step weights
streams those poses as the comparator does (restarted at each segment, its lag flushed at the
segment's end), and its expert frame for every learner frame is compared with
:func:`~coach_live.engine.align.offline_path` of the same segment (the optimal path over the
whole segment, same cost, step pattern, weights and begin).  Every lag sees the same poses, so
the rows differ by the lag alone.  Reported per lag: mean and p95 of |expert frame live −
expert frame offline| in frames and in milliseconds of expert time, the fraction of learner
frames matched exactly, and the latency the lag adds (lag / the output rate, which is the
expert's: the learner is resampled to it).  A segment's last ``lag`` frames come out when it
ends, backtracked from its final best cell, which is where the offline path ends too: so that
this flush does not flatter the larger lags, ``mid_mean_frames`` is the mean error over the
frames at least the largest lag studied before their segment's end, the same frames for every
lag.  The JSON also holds each segment's mean error.

Unless ``--quick``, each lag also gets the whole comparison run at that lag (``engine``
columns): the ``online_vs_offline`` agreement of its summary, as ``coach-live compare --lag N
--summary`` reports it, where the lag also moves the placement fit and the repetition ends.
``--quick``: the bundled pair's aligner figures only.

These are alignment errors, not timings: the same numbers on any machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from coach_live.cli.demo import TRIAL, first_strike
from coach_live.engine.align import LocalCost, OnlineAligner, offline_path
from coach_live.engine.comparator import Comparator
from coach_live.engine.config import EngineConfig
from coach_live.engine.expert import Expert
from coach_live.engine.offline import run_compare
from coach_live.engine.report import path_agreement
from coach_live.io import load_motion
from coach_live.model import Feedback, Motion
from coach_live.paths import bundled_data_dir
from coach_live.runtime.session_config import MAX_LAG

LAGS = (0, 1, 2, 3, 5, 8, 15, MAX_LAG)
OPENCAP = "optical/opencap-subject4"


def cmu_pair() -> tuple[Expert, Motion]:
    """The demo's pair: its first strike as the expert, the whole trial as the learner."""
    trial = load_motion(bundled_data_dir() / TRIAL)
    start, stop = first_strike(trial.times, trial.joint("r_hand"), trial.rate_hz)
    return Expert.build(trial, "cmu_02_05_first_strike", start=start, stop=stop), trial


def opencap_pairs(data: Path) -> dict[str, tuple[Expert, Motion]]:
    """Squat and drop-jump pairs of OpenCap subject 4 (same subject, another variant)."""
    squats = load_motion(data / OPENCAP / "squats1.trc")
    dj = load_motion(data / OPENCAP / "DJ1.trc")
    return {"squats1 rep vs squatsAsym1": (Expert.build(squats, "squat", start=0.5, stop=2.3),
                                           load_motion(data / OPENCAP / "squatsAsym1.trc")),
            "DJ1 vs DJAsym1": (Expert.build(dj, "dj1"), load_motion(data / OPENCAP / "DJAsym1.trc"))}


def compare(expert: Expert, learner: Motion, lag: int) -> tuple[list[Feedback], Comparator]:
    """The whole offline comparison at ``lag`` (every other setting the default)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return run_compare(expert, learner, EngineConfig(lag=lag))


def aligned_segments(feedbacks: list[Feedback], comp: Comparator) -> list[tuple[np.ndarray, int]]:
    """(poses, lead-in) of each alignment segment: the output frames inside repetitions (between
    them nothing is aligned) from one segment's first frame to the next one's."""
    inside = [f for f in feedbacks if not f.cue]
    frames = np.array([f.frame for f in inside])
    poses = np.array([f.learner for f in inside])
    ends = [seg.frame for seg in comp.segments[1:]] + [len(feedbacks)]
    out = []
    for seg, end in zip(comp.segments, ends):
        sel = (frames >= seg.frame) & (frames < end)
        if sel.any():
            out.append((poses[sel], seg.lead_in))
    return out


def live_path(aligner: OnlineAligner, poses: np.ndarray, lead_in: int) -> np.ndarray:
    """The expert frame the aligner reports for each pose of one segment, as the comparator
    streams it: restarted with the segment's lead-in, the lag flushed at its end."""
    aligner.restart(lead_in)
    matches = [m for x in poses for m in aligner.update(x)] + aligner.finish()
    assert [m.frame for m in matches] == list(range(len(poses))), "every learner frame matched once"
    return np.array([m.expert_frame for m in matches])


def lag_rows(expert: Expert, segments: list[tuple[np.ndarray, int]], lags: tuple[int, ...]) -> list[dict]:
    """Per lag: the live path's error against the offline optimal path over ``segments``."""
    cfg = EngineConfig()
    positions = np.nan_to_num(expert.positions)
    cost = LocalCost(positions, loss=cfg.loss, truncation_m=cfg.truncation_m)
    offline = [offline_path(cost.matrix(poses), lead_in=lead, step_weights=cfg.step_weights)[0]
               for poses, lead in segments]
    ms_per_frame = 1e3 / expert.rate_hz
    rows = []
    for lag in lags:
        aligner = OnlineAligner(positions, band=cfg.band, pattern=cfg.pattern, loss=cfg.loss,
                                truncation_m=cfg.truncation_m, lag=lag, step_weights=cfg.step_weights)
        errs = [np.abs(live_path(aligner, poses, lead) - path) for (poses, lead), path in zip(segments, offline)]
        err = np.concatenate(errs)
        mid = np.concatenate([e[:len(e) - max(lags)] for e in errs])
        mean, p95 = float(err.mean()), float(np.percentile(err, 95))
        rows.append({"lag": lag, "latency_ms": lag * ms_per_frame, "mean_frames": mean, "p95_frames": p95,
                     "mean_ms": mean * ms_per_frame, "p95_ms": p95 * ms_per_frame,
                     "max_frames": int(err.max()), "exact_fraction": float((err == 0).mean()),
                     "frames": int(len(err)), "mid_mean_frames": float(mid.mean()) if len(mid) else None,
                     "mid_frames": int(len(mid)), "segment_mean_frames": [float(e.mean()) for e in errs]})
    return rows


def study(name: str, expert: Expert, learner: Motion, lags: tuple[int, ...], engine: bool) -> dict:
    """One pair's rows: the aligner on fixed poses and (``engine``) the whole comparison per lag."""
    fb, comp = compare(expert, learner, EngineConfig().lag)
    segments = aligned_segments(fb, comp)
    rows = lag_rows(expert, segments, lags)
    if engine:
        for row in rows:
            agreement = path_agreement(*compare(expert, learner, row["lag"]))
            row["engine_mean_frames"] = agreement["mean_frames"]
            row["engine_p95_frames"] = agreement["p95_frames"]
    return {"pair": name, "expert_rate_hz": expert.rate_hz, "learner_rate_hz": learner.rate_hz,
            "expert_frames": expert.n_frames, "learner_frames": learner.n_frames,
            "segments": len(segments), "rows": rows}


def print_table(result: dict) -> None:
    rows = result["rows"]
    engine = "engine_mean_frames" in rows[0]
    print(f"\n{result['pair']}: expert {result['expert_frames']} frames at {result['expert_rate_hz']:g} Hz, "
          f"learner {result['learner_frames']} frames at {result['learner_rate_hz']:g} Hz, "
          f"{rows[0]['frames']} aligned frames in {result['segments']} segments")
    head = "lag  latency    mean err        p95 err          exact   mid mean"
    print(head + ("   engine mean/p95" if engine else ""))
    for r in rows:
        mid = "   -  " if r["mid_mean_frames"] is None else f"{r['mid_mean_frames']:.3f}"
        line = (f"{r['lag']:>3}  {r['latency_ms']:5.1f} ms  {r['mean_frames']:.3f} fr {r['mean_ms']:5.1f} ms  "
                f"{r['p95_frames']:4.1f} fr {r['p95_ms']:5.1f} ms  {100 * r['exact_fraction']:5.1f} %   {mid} fr")
        if engine:
            line += f"   {r['engine_mean_frames']:.3f} / {r['engine_p95_frames']:.1f} fr"
        print(line)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--quick", action="store_true", help="the bundled pair's aligner figures only")
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"),
                    help="the shared real-data folder (default ../shared/data beside the checkout)")
    args = ap.parse_args(argv)
    pairs = {"cmu 02_05 first strike vs trial": cmu_pair()}
    data = Path(args.data)
    if args.quick:
        print("lag_study: --quick: the bundled pair only, no whole-comparison runs")
    elif not (data / OPENCAP).is_dir():
        print(f"lag_study: no OpenCap pairs: {data / OPENCAP} is not there (pass --data)")
    else:
        pairs.update(opencap_pairs(data))
    results = [study(name, expert, learner, LAGS, engine=not args.quick)
               for name, (expert, learner) in pairs.items()]
    for result in results:
        print_table(result)
    if args.json:
        Path(args.json).write_text(json.dumps({"lags": list(LAGS), "pairs": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
