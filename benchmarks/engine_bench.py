"""Engine benchmark: per-frame latency and throughput of the whole Comparator, a naive baseline,
a scaling table, and memory growth over a simulated long stream.

    python benchmarks/engine_bench.py [--json PATH] [--quick]

Setup (algorithms.md §10): a synthetic 21-joint expert of 1,000 frames at 100 Hz (smooth
sinusoidal joint motion on a full skeleton), a 200-frame DTW band, and a learner that is the
expert time-warped (0.8–1.25x) with 2 mm noise.  Per-frame latency is ``Comparator.update`` on
one frame — normalise, B-spline, repetition tracker, DTW column, tempo, differences, arrows,
directive, Feedback — timed with ``perf_counter_ns``, also with the left elbow (and so its
wrist) occluded throughout (``occluded_p50_us``) and with the joints in another order
(``reordered_p50_us``, as a driver may send them); the stage breakdown times each stage as
the comparator calls it on the same frames.  Per-part timing (each joint's bone aligned on its
own, ``EngineConfig.part_timing``) is timed against the whole-body tempo alone twice: two whole
comparators, with and without it, fed each frame in turn, and the temporal stage alone on the
very inputs a comparator gave it.  The naive baseline recomputes a DTW path over the last 200 learner
frames against the 200-frame band at every frame with dtaidistance's C implementation
(``dtw_ndim.warping_path``), i.e. the cheapest correct thing without an incremental column.
The scaling table times the aligner's column update (the part whose cost grows with joints and
band) for 21/50/100 joints and bands of 100/200/400 frames.  Memory: RSS is sampled while a
long stream runs through one comparator; growth per hour is the least-squares slope of RSS
after warm-up, extrapolated linearly to 360,000 frames (one hour at 100 Hz).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

# The engine's arrays are small: BLAS threads only add wake-up latency (and fight over shared
# cores), so the benchmark runs single-threaded BLAS, as the engine process should.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coach_live.engine.align import OnlineAligner  # noqa: E402
from coach_live.engine.comparator import Comparator  # noqa: E402
from coach_live.engine.config import EngineConfig  # noqa: E402
from coach_live.engine.expert import Expert  # noqa: E402
from coach_live.model import JOINTS, Frame, Motion, Skeleton  # noqa: E402

RATE = 100.0


def synthetic_motion(n: int, seed: int = 0, joints: tuple[str, ...] = JOINTS) -> Motion:
    """A smooth full-body motion: each joint a fixed offset from its parent plus slow sinusoids."""
    rng = np.random.default_rng(seed)
    sk = Skeleton(joints)
    parents = sk.parent_indices()
    t = np.arange(n) / RATE
    pos = np.zeros((n, len(sk), 3))
    pos[:, 0] = np.array([0.0, 1.3, 0.0]) + 0.05 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    for c, p in enumerate(parents):
        if p >= 0:
            off = rng.normal(0.0, 0.15, 3)
            freq = rng.uniform(0.3, 1.2, 3)
            phase = rng.uniform(0, 2 * np.pi, 3)
            pos[:, c] = pos[:, p] + off + 0.12 * np.sin(2 * np.pi * freq * t[:, None] + phase)
    return Motion(times=t, positions=pos, valid=np.ones((n, len(sk)), bool), joints=sk.joints, rate_hz=RATE)


def warped_frames(expert: Motion, n: int, seed: int = 1) -> list[Frame]:
    """Learner frames: the expert played at a speed drifting between 0.8x and 1.25x, looped, + noise."""
    rng = np.random.default_rng(seed)
    speed = 1.0 + 0.2 * np.sin(np.arange(n) / 97.0)
    src = np.cumsum(speed) % (expert.n_frames - 1)
    i = src.astype(int)
    f = (src - i)[:, None, None]
    pos = (1 - f) * expert.positions[i] + f * expert.positions[i + 1]
    pos += rng.normal(scale=0.002, size=pos.shape)
    valid = np.ones(len(expert.joints), bool)
    return [Frame("p1", k, k / RATE, 0, expert.joints, pos[k], valid) for k in range(n)]


def occluded(frames: list[Frame], joint: str) -> list[Frame]:
    """``frames`` with ``joint`` occluded (invalid, its coordinates NaN, as a driver sends a
    lost marker): a joint an optical session does not see, or an IMU that dropped out."""
    j = frames[0].joints.index(joint)
    out = []
    for fr in frames:
        pos, valid = fr.positions.copy(), fr.valid.copy()
        pos[j], valid[j] = np.nan, False
        out.append(replace(fr, positions=pos, valid=valid))
    return out


def reordered(frames: list[Frame], seed: int = 2) -> list[Frame]:
    """``frames`` with their joints in another order (one permutation), as a driver may send them."""
    perm = np.random.default_rng(seed).permutation(len(frames[0].joints))
    joints = tuple(frames[0].joints[i] for i in perm)
    return [replace(fr, joints=joints, positions=fr.positions[perm], valid=fr.valid[perm]) for fr in frames]


def percentiles(ns: np.ndarray) -> tuple[float, float]:
    return float(np.percentile(ns, 50)) / 1e3, float(np.percentile(ns, 99)) / 1e3


def time_comparator(expert: Expert, frames: list[Frame], cfg: EngineConfig) -> np.ndarray:
    comp = Comparator(expert, cfg)
    out = np.empty(len(frames), dtype=np.int64)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k, fr in enumerate(frames):
            t0 = clock()
            comp.update(fr)
            out[k] = clock() - t0
    finally:
        gc.enable()
    return out[int(cfg.calibration_s * RATE) + 5:]          # after the calibration window


def time_interleaved(expert: Expert, frames: list[Frame], configs: tuple[EngineConfig, ...]) -> list[np.ndarray]:
    """Per-frame ``update`` ns of one comparator per config, fed the same frames in turn (the
    first one first on even frames, last on odd ones), so a shared machine's load falls on all
    alike: the fair way to time a setting's extra cost."""
    comps = [Comparator(expert, cfg) for cfg in configs]
    out = [np.empty(len(frames), dtype=np.int64) for _ in comps]
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k, fr in enumerate(frames):
            order = range(len(comps)) if k % 2 == 0 else range(len(comps) - 1, -1, -1)
            for i in order:
                t0 = clock()
                comps[i].update(fr)
                out[i][k] = clock() - t0
    finally:
        gc.enable()
    skip = int(configs[0].calibration_s * RATE) + 5
    return [ts[skip:] for ts in out]


def stage_breakdown(expert: Expert, frames: list[Frame], cfg: EngineConfig) -> dict[str, float]:
    """Median µs per frame spent in each stage, as the Comparator calls it on the same stream.

    Each stage's entry point is wrapped, on this comparator only, by a timer that adds its time
    to the current frame's row, so the comparator runs its own code path (whatever its internal
    order) and the breakdown needs none of its private methods.
    """
    comp = Comparator(expert, cfg)
    clock = time.perf_counter_ns
    names = {"normalize": (comp.normalizer, "update"), "spline": (comp.spline, "update"),
             "reps": (comp.reps, "update"), "align": (comp.aligner, "update"),
             "temporal": (comp.temporal, "update"), "arrows": (comp.aggregator, "arrays")}
    spent = dict.fromkeys(names, 0)

    def timed(name: str, fn):
        def call(*args, **kwargs):
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += clock() - t0
        return call

    for name, (stage, method) in names.items():
        setattr(stage, method, timed(name, getattr(stage, method)))
    warm = int(cfg.calibration_s * RATE) + 5
    acc: dict[str, list[int]] = {k: [] for k in names}
    for k, fr in enumerate(frames):
        for name in spent:
            spent[name] = 0
        comp.update(fr)
        if k >= warm:
            for name, ns in spent.items():
                acc[name].append(ns)
    return {k: float(np.median(v)) / 1e3 for k, v in acc.items() if v}


def temporal_pair(expert: Expert, frames: list[Frame], cfg: EngineConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-item ns of ``TemporalAnalyzer.update`` alone with and without per-part timing, on the
    items a comparator gave its analyser (the same learner poses and aligned frames for both,
    fed to the two in turn)."""
    from coach_live.engine.temporal import TemporalAnalyzer

    comp = Comparator(expert, cfg)
    items: list = []                                  # the analyser's inputs, None for a reset
    stage = comp.temporal
    update, reset = stage.update, stage.reset
    stage.update = lambda item: items.append(item) or update(item)
    stage.reset = lambda: items.append(None) or reset()
    for fr in frames:
        comp.update(fr)
    pair = [TemporalAnalyzer(np.nan_to_num(expert.positions), expert.rate_hz, expert.joints, profile=expert.profile,
                             threshold_s=cfg.extremum_threshold_s, tolerance=cfg.tolerance,
                             weights=np.array(cfg.event_weights), part_timing=on, step_weights=cfg.step_weights)
            for on in (True, False)]
    ts: tuple[list[int], list[int]] = ([], [])
    clock = time.perf_counter_ns
    for n, item in enumerate(items):
        for i in ((0, 1) if n % 2 == 0 else (1, 0)):
            if item is None:
                pair[i].reset()
                continue
            t0 = clock()
            pair[i].update(item)
            ts[i].append(clock() - t0)
    return np.array(ts[0][10:]), np.array(ts[1][10:])


def align_only(expert: Expert, frames: list[Frame], cfg: EngineConfig) -> tuple[float, float, float]:
    """The DTW column alone (cost + recurrence + band move) on the same learner poses."""
    al = OnlineAligner(expert.positions, band=cfg.band, loss=cfg.loss, truncation_m=cfg.truncation_m,
                       step_weights=cfg.step_weights)
    valid = np.ones(len(expert.joints), bool)
    ts = np.empty(len(frames), dtype=np.int64)
    for k, fr in enumerate(frames):
        t0 = time.perf_counter_ns()
        al.update((fr.positions, valid))
        ts[k] = time.perf_counter_ns() - t0
    p50, p99 = percentiles(ts[10:])
    return p50, p99, float(len(ts) / (ts.sum() / 1e9))


def naive_baseline(expert_pos: np.ndarray, learner_pos: np.ndarray, band: int, n: int) -> float:
    """Frames/s of recomputing a banded DTW path over the last ``band`` learner frames every frame."""
    from dtaidistance import dtw_ndim

    e = np.ascontiguousarray(expert_pos.reshape(len(expert_pos), -1))
    x = np.ascontiguousarray(learner_pos.reshape(len(learner_pos), -1))
    t0 = time.perf_counter()
    for k in range(band, band + n):
        lo = max(0, min(k - band // 4, len(e) - band))
        dtw_ndim.warping_path(x[k - band:k], e[lo:lo + band], use_c=True)
    return n / (time.perf_counter() - t0)


def scaling(bands: tuple[int, ...], joint_counts: tuple[int, ...], n: int) -> list[dict]:
    rows = []
    rng = np.random.default_rng(3)
    for j in joint_counts:
        expert = np.cumsum(rng.normal(scale=0.01, size=(1000, j, 3)), axis=0)
        learner = expert[(np.arange(n) * 0.9).astype(int) % 1000] + rng.normal(scale=0.002, size=(n, j, 3))
        for b in bands:
            al = OnlineAligner(expert, band=b, step_weights=(1.5, 1.0, 1.5), truncation_m=0.2)
            ts = np.empty(n, dtype=np.int64)
            for k in range(n):
                t0 = time.perf_counter_ns()
                al.update(learner[k])
                ts[k] = time.perf_counter_ns() - t0
            p50, p99 = percentiles(ts[10:])
            rows.append({"joints": j, "band": b, "align_p50_us": round(p50, 1), "align_p99_us": round(p99, 1)})
    return rows


def rss_mb() -> float:
    import psutil

    return psutil.Process(os.getpid()).memory_info().rss / 2 ** 20


def memory_growth(expert: Expert, n: int, cfg: EngineConfig) -> dict:
    """RSS while ``n`` frames stream through one comparator (outputs dropped, as a live engine does)."""
    src = warped_frames(expert.motion, 4000, seed=5)
    comp = Comparator(expert, cfg)
    samples = []
    step = max(n // 40, 1)
    for k in range(n):
        fr = src[k % len(src)]
        comp.update(Frame(fr.performer_id, k, k / RATE, 0, fr.joints, fr.positions, fr.valid))
        if k % step == 0:
            samples.append((k, rss_mb()))
    ks, mb = np.array(samples[len(samples) // 4:]).T               # after warm-up
    slope = float(np.polyfit(ks, mb, 1)[0]) if len(ks) > 2 else 0.0
    return {"frames": n, "rss_start_mb": round(samples[0][1], 1), "rss_end_mb": round(samples[-1][1], 1),
            "rss_growth_mb_per_hour": round(slope * RATE * 3600, 2),
            "method": "least-squares slope of RSS over the last 3/4 of the run, times 360,000 frames"}


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--quick", action="store_true", help="short runs (a functional check, noisy numbers)")
    args = ap.parse_args(argv)
    n_frames = 600 if args.quick else 5000
    n_naive = 60 if args.quick else 400
    n_scale = 150 if args.quick else 1000
    n_mem = 3000 if args.quick else 60000

    cfg = EngineConfig(band=200)
    motion = synthetic_motion(1000)
    expert = Expert.build(motion, "bench", config=cfg)
    frames = warped_frames(motion, n_frames)
    n_runs = 1 if args.quick else 3
    runs = [time_comparator(expert, frames, cfg) for _ in range(n_runs)]
    p50s, p99s = zip(*(percentiles(r) for r in runs))
    p50, p99 = float(np.median(p50s)), float(np.median(p99s))
    fps = float(np.median([len(r) / (r.sum() / 1e9) for r in runs]))
    gaps, shuffled = occluded(frames, "l_elbow"), reordered(frames)
    occ50, occ99 = (float(np.median(v)) for v in zip(*(percentiles(time_comparator(expert, gaps, cfg))
                                                         for _ in range(n_runs))))
    ord50, ord99 = (float(np.median(v)) for v in zip(*(percentiles(time_comparator(expert, shuffled, cfg))
                                                         for _ in range(n_runs))))
    summary_only = replace(cfg, part_timing=False)     # the whole-body tempo alone, per joint
    pairs = [time_interleaved(expert, frames, (cfg, summary_only)) for _ in range(n_runs)]
    on50, on99 = (float(np.median(v)) for v in zip(*(percentiles(on) for on, _ in pairs)))
    off50, off99 = (float(np.median(v)) for v in zip(*(percentiles(off) for _, off in pairs)))
    t_on, t_off = (percentiles(ts) for ts in temporal_pair(expert, frames, cfg))
    learner_pos = np.array([f.positions for f in frames[:n_naive + 200]])
    naive = naive_baseline(expert.positions, learner_pos, 200, n_naive)
    result = {
        "p50_us": round(p50, 1), "p99_us": round(p99, 1), "frames_per_s": round(fps, 1),
        "occluded_p50_us": round(occ50, 1), "occluded_p99_us": round(occ99, 1),
        "reordered_p50_us": round(ord50, 1), "reordered_p99_us": round(ord99, 1),
        "naive_frames_per_s": round(naive, 1), "speedup": round(fps / naive, 2),
        "joints": len(expert.joints), "band": 200, "expert_frames": expert.n_frames,
        "stage_p50_us": {k: round(v, 1) for k, v in stage_breakdown(expert, frames, cfg).items()},
        "part_timing": {"comparator_on_p50_us": round(on50, 1), "comparator_on_p99_us": round(on99, 1),
                        "comparator_off_p50_us": round(off50, 1), "comparator_off_p99_us": round(off99, 1),
                        "comparator_extra_p50_us": round(on50 - off50, 1),
                        "temporal_on_p50_us": round(t_on[0], 1), "temporal_on_p99_us": round(t_on[1], 1),
                        "temporal_off_p50_us": round(t_off[0], 1), "temporal_off_p99_us": round(t_off[1], 1),
                        "temporal_extra_p50_us": round(t_on[0] - t_off[0], 1)},
        "scaling": scaling((100, 200, 400), (21, 50, 100), n_scale),
    }
    al = align_only(expert, frames, cfg)
    result.update({"align_p50_us": round(al[0], 1), "align_p99_us": round(al[1], 1),
                   "align_frames_per_s": round(al[2], 1), "align_speedup": round(al[2] / naive, 2)})
    result.update(memory_growth(expert, n_mem, cfg))
    result["environment"] = {"python": platform.python_version(), "numpy": np.__version__,
                             "machine": platform.machine(), "processor": _cpu_name(),
                             "cpus": os.cpu_count(), "load_average": list(os.getloadavg()),
                             "quick": bool(args.quick)}
    targets = {"p50_us": ("<=", 50), "p99_us": ("<=", 250), "frames_per_s": (">=", 5000), "speedup": (">=", 20),
               "rss_growth_mb_per_hour": ("<=", 10)}
    result["targets_met"] = {k: (result[k] <= v if op == "<=" else result[k] >= v) for k, (op, v) in targets.items()}
    print(f"comparator per frame: p50 {p50:.1f} µs, p99 {p99:.1f} µs, {fps:.0f} frames/s "
          f"(21 joints, band 200, expert 1000 frames)")
    print(f"the same with l_elbow (and so its wrist) occluded: p50 {occ50:.1f} µs, p99 {occ99:.1f} µs; "
          f"its joints in another order: p50 {ord50:.1f} µs, p99 {ord99:.1f} µs")
    print(f"naive dtaidistance recompute: {naive:.0f} frames/s -> speedup {fps / naive:.1f}x")
    print(f"DTW column alone: p50 {result['align_p50_us']} µs, p99 {result['align_p99_us']} µs, "
          f"{result['align_frames_per_s']:.0f} frames/s -> {result['align_speedup']}x naive")
    print("stage medians (µs): " + ", ".join(f"{k} {v}" for k, v in result["stage_p50_us"].items()))
    pt = result["part_timing"]
    print(f"per-part timing: comparator p50/p99 {pt['comparator_on_p50_us']}/{pt['comparator_on_p99_us']} µs with, "
          f"{pt['comparator_off_p50_us']}/{pt['comparator_off_p99_us']} µs with the whole-body tempo alone "
          f"(+{pt['comparator_extra_p50_us']} µs, interleaved); temporal stage p50/p99 "
          f"{pt['temporal_on_p50_us']}/{pt['temporal_on_p99_us']} µs with, "
          f"{pt['temporal_off_p50_us']}/{pt['temporal_off_p99_us']} µs without (+{pt['temporal_extra_p50_us']} µs)")
    print("aligner scaling (p50/p99 µs):")
    for row in result["scaling"]:
        print(f"  joints {row['joints']:3d}  band {row['band']:3d}: {row['align_p50_us']:7.1f} / {row['align_p99_us']:7.1f}")
    print(f"RSS growth: {result['rss_growth_mb_per_hour']} MB/hour ({result['frames']} frames simulated)")
    print("targets met: " + ", ".join(f"{k}={v}" for k, v in result["targets_met"].items()))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
