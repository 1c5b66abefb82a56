"""Session summary and report plot of an offline compare.

The summary holds per-joint mean/max distance, the fractions of time each joint was fast, slow
or ok, the repetitions found, the DTW distance, and how closely the online (live) alignment
followed the offline optimal DTW path with the same cost and step pattern (mean/p95 frames).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..model import TIMING_FAST, TIMING_OK, TIMING_SLOW, Feedback
from .align import LocalCost, offline_path
from .comparator import Comparator

#: Offline path agreement is skipped above this many cost-matrix cells (memory/time).
MAX_OFFLINE_CELLS = 40_000_000


def path_agreement(feedbacks: list[Feedback], comp: Comparator) -> dict:
    """Online expert_frame vs the offline optimal path, per alignment segment (same cost, pattern,
    begin), over the frames inside repetitions."""
    if comp.config.pattern != "asymmetric":
        return {"skipped": "offline path reference implemented for the asymmetric pattern"}
    aligned = [f for f in feedbacks if not f.cue]     # between repetitions nothing is aligned
    frames = np.array([f.frame for f in aligned])
    online = np.array([f.expert_frame for f in aligned])
    poses = np.array([f.learner for f in aligned])
    n = comp.expert.n_frames
    if len(frames) * n > MAX_OFFLINE_CELLS:
        return {"skipped": f"{len(frames)} x {n} cells is too large for the offline reference"}
    cost = LocalCost(np.nan_to_num(comp.expert.positions), loss=comp.config.loss,
                     truncation_m=comp.config.truncation_m)
    starts = [seg.frame for seg in comp.segments] + [int(frames[-1]) + 1 if len(frames) else 0]
    err, total, segs = [], 0.0, []
    for (k0, lead), k1 in zip(comp.segments, starts[1:]):
        sel = (frames >= k0) & (frames < k1)
        if not sel.any():
            continue
        path, dist = offline_path(cost.matrix(poses[sel]), lead_in=lead,
                                  step_weights=comp.config.step_weights)
        e = np.abs(online[sel] - path)
        err.append(e)
        total += dist
        segs.append({"start_frame": int(k0), "frames": int(sel.sum()), "offline_distance": dist,
                     "mean_frames": float(e.mean()), "p95_frames": float(np.percentile(e, 95))})
    if not err:
        return {"skipped": "no frames"}
    e = np.concatenate(err)
    return {"mean_frames": float(e.mean()), "p95_frames": float(np.percentile(e, 95)),
            "max_frames": int(e.max()), "dtw_distance": total, "segments": segs}


def summary(feedbacks: list[Feedback], comp: Comparator, *, agreement: bool = True) -> dict:
    """The JSON-able session summary."""
    joints = list(comp.joints)
    out: dict = {"expert": comp.expert.name, "frames": len(feedbacks), "joints": joints,
                 "rate_hz": comp.expert.rate_hz, "stats": comp.stats(), "settings": comp.config.to_dict()}
    if feedbacks:
        dist = np.array([f.distance for f in feedbacks])
        timing = np.array([f.timing for f in feedbacks])
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(np.where(np.isfinite(dist), dist, np.nan), axis=0)
            mx = np.nanmax(np.where(np.isfinite(dist), dist, np.nan), axis=0)
        out["per_joint"] = {j: {"mean_distance_m": _f(mean[i]), "max_distance_m": _f(mx[i]),
                                "fast": float((timing[:, i] == TIMING_FAST).mean()),
                                "slow": float((timing[:, i] == TIMING_SLOW).mean()),
                                "ok": float((timing[:, i] == TIMING_OK).mean())} for i, j in enumerate(joints)}
        out["timing"] = {"fast": float((timing == TIMING_FAST).mean()), "slow": float((timing == TIMING_SLOW).mean()),
                         "ok": float((timing == TIMING_OK).mean())}
        out["mean_distance_m"] = _f(np.nanmean(dist))
    out["repetitions"] = [{"rep_id": e.rep_id, "start_s": e.start_s, "end_s": e.end_s, "distance": e.distance,
                           "score": e.score} for e in comp.repetitions]
    out["online_vs_offline"] = path_agreement(feedbacks, comp) if (agreement and feedbacks) else {"skipped": "off"}
    out["dtw_distance"] = out["online_vs_offline"].get("dtw_distance", comp.aligner.distance)
    return out


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def write_summary(doc: dict, path: str | Path) -> Path:
    """Write :func:`summary`'s document as indented JSON (parent folders are created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(doc, indent=2))
    return p


def plot(feedbacks: list[Feedback], path: str | Path, title: str = "") -> Path:
    """Per-joint distance over time (top) and fast/slow bands per joint (bottom: red fast, blue slow)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    t = np.array([f.time_s for f in feedbacks])
    dist = np.array([f.distance for f in feedbacks]) * 100.0
    timing = np.array([f.timing for f in feedbacks]).T
    joints = feedbacks[0].joints
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 7), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    for i, j in enumerate(joints):
        ax1.plot(t, dist[:, i], lw=0.9, label=j)
    ax1.set_ylabel("distance to expert (cm)")
    ax1.legend(fontsize=6, ncol=6, loc="upper right")
    ax1.set_title(title or "learner vs expert")
    span = (t[0], t[-1] if len(t) > 1 else t[0] + 1.0)
    ax2.imshow(timing, aspect="auto", interpolation="nearest", vmin=-1, vmax=1,
               cmap=ListedColormap(["#3060ff", "#f4f4f4", "#ff3030"]),
               extent=(span[0], span[1], len(joints) - 0.5, -0.5))
    ax2.set_yticks(range(len(joints)), joints, fontsize=6)
    ax2.set_xlabel("learner time (s)")
    ax2.set_title("timing: red = too fast, blue = too slow", fontsize=9)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
