"""Every tunable of the comparison engine in one dataclass, with defaults that suit 100–240 Hz capture."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping

from ..config import check_keys
from ..errors import ConfigError
from ..model import GROUP_LEVELS
from .events import TABLE_4_1, event_weights


@dataclass
class EngineConfig:
    """Tunables of :class:`~coach_live.engine.comparator.Comparator` and of building experts.

    Distances are metres, times seconds.  The run-time controls (sensitivity, level, tolerance,
    enabled joints, event weights, extremum threshold) start from these values and can be
    changed while the comparator runs.

    ``lag`` defaults to 3 frames (lag / the expert's rate of latency: 30 ms at 100 Hz), live and
    offline alike.  Each frame of lag takes about 0.1-0.15 frames off the online match's mean
    distance from the offline optimal path on real pairs (``benchmarks/lag_study.py``,
    docs/latency.md: the demo's CMU pair 4.41 → 3.96 frames mean from lag 0 to 3, DJ1 vs
    DJAsym1 1.78 → 1.49).

    Placement (where the learner's body is put before it is compared; docs/placement.md):
    ``"repetition"`` (default; optical and file learners) refits yaw and translation at the
    start of every repetition on its first ``placement_fit_s`` of aligned frames and scales the
    body's path by the leg-length ratio (:mod:`coach_live.engine.placement`); ``"once"`` fits
    them once on the first ``calibration_s`` of each stream; ``"per_frame"`` (the engine's
    choice for inertial learners, whose suit does not know where the body is) places the root
    on the expert's every frame; ``"none"`` compares where the learner is.

    Repetitions (see :mod:`coach_live.engine.reps`): SPRING runs always armed; a match counts
    when its RMS joint distance is at most ``rep_accept_rms_m`` *and* at most
    ``rep_still_ratio`` × the RMS of holding the template's best still pose (ε from the
    template's own scale, so standing still is never a repetition).  A repetition starts when
    the learner leaves rest (``rest_speed_mps`` for ``rest_s``), or, without rest, when it moves
    off the template's start pose (within ``rep_near_ratio`` × the template's largest RMS
    excursion from that pose), or right after the previous one ended in continuous motion.
    """

    # normalisation (engine-core's Normalizer)
    calibration_s: float = 0.5          #: learner window for bone lengths and the first placement guess
    placement: str = "repetition"       #: "repetition", "once", "per_frame" or "none" (see below)
    placement_fit_s: float = 0.25       #: aligned time at each repetition's start that fits its placement
    retarget: bool = True               #: retarget the learner onto the expert's bone lengths
    # frame-level alignment
    pattern: str = "asymmetric"         #: "asymmetric" (expert advances 0..2 per frame) or "symmetric1"
    band: int = 200                     #: expert frames searched around the current match
    loss: str = "truncated"             #: local cost over joints: "truncated", "squared" or "euclidean"
    truncation_m: float = 0.2           #: per-joint distance where the truncated cost saturates
    lag: int = 3                        #: fixed-lag smoothing in frames (0 = live argmin, asymmetric only)
    step_weights: tuple[float, float, float] = (1.5, 1.0, 1.5)  #: cost weight when the expert advances 0, 1, 2 frames
    # temporal analysis (engine-core's TemporalAnalyzer)
    extremum_threshold_s: float = 0.05  #: rises/falls that confirm an extremum, as a duration (5 samples at 100 Hz)
    #: type weights of the extremum matching, rows/columns V, P, S, E (the source design's Table 4.1)
    event_weights: tuple[tuple[float, ...], ...] = tuple(map(tuple, TABLE_4_1.tolist()))
    part_timing: bool = True            #: tempo per body part (each joint's bone aligned on its own), not one path
    tolerance: float = 0.15             #: tempo within 1 ± tolerance is "ok"
    # spatial feedback
    sensitivity_m: float = 0.03         #: arrows shorter than this are hidden
    level: str = "joint"                #: aggregation level: "joint", "segment" or "limb"
    enabled: dict[str, bool] = field(default_factory=dict)  #: joint name → arrow shown (default True)
    directive_min_m: float = 0.01       #: components below this are left out of the directive text
    # repetitions
    rest_speed_mps: float = 0.12        #: mean joint speed below which the learner is still
    rest_s: float = 0.2                 #: stillness that counts as rest (arms repetition matching)
    rep_accept_rms_m: float = 0.15      #: a template match with a larger RMS joint distance is no repetition
    rep_still_ratio: float = 0.8        #: ... nor one above this fraction of the RMS of standing still
    rep_near_ratio: float = 0.25        #: start-pose neighbourhood, as a fraction of the template's excursion
    rep_joints: tuple[str, ...] | None = None  #: joints used for repetition matching (None = all)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first out-of-range value and what it may be."""
        def bad(name: str, why: str) -> None:
            raise ConfigError(f"engine setting '{name}' = {getattr(self, name)!r} is invalid; {why}")

        if self.placement not in ("repetition", "once", "per_frame", "none"):
            bad("placement", "use 'repetition', 'once', 'per_frame' or 'none'")
        if self.pattern not in ("asymmetric", "symmetric1"):
            bad("pattern", "use 'asymmetric' or 'symmetric1'")
        if self.loss not in ("truncated", "squared", "euclidean"):
            bad("loss", "use 'truncated', 'squared' or 'euclidean'")
        if self.level not in GROUP_LEVELS:
            bad("level", f"use one of {', '.join(GROUP_LEVELS)}")
        if int(self.band) < 3:
            bad("band", "use at least 3 expert frames")
        if int(self.lag) < 0 or (self.lag and self.pattern != "asymmetric"):
            bad("lag", "use 0, or a positive number of frames with pattern 'asymmetric'")
        for name in ("calibration_s", "placement_fit_s", "truncation_m", "tolerance", "rest_speed_mps", "rest_s",
                     "rep_accept_rms_m", "rep_still_ratio", "rep_near_ratio"):
            if not float(getattr(self, name)) > 0:
                bad(name, "use a positive number")
        for name in ("sensitivity_m", "directive_min_m"):
            if not float(getattr(self, name)) >= 0:
                bad(name, "use zero or a positive number of metres")
        if len(tuple(self.step_weights)) != 3 or min(self.step_weights) <= 0 or (
                tuple(self.step_weights) != (1.0, 1.0, 1.0) and self.pattern != "asymmetric"):
            bad("step_weights", "use three positive weights (expert advancing 0, 1, 2), asymmetric pattern only")
        self.step_weights = tuple(float(w) for w in self.step_weights)
        if not 0 < float(self.extremum_threshold_s) < math.inf:
            bad("extremum_threshold_s", "use a positive number of seconds (0.05 is 5 samples at 100 Hz)")
        try:
            self.event_weights = tuple(map(tuple, event_weights(self.event_weights).tolist()))
        except ValueError as exc:
            bad("event_weights", str(exc))

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for tuples), e.g. to store inside an expert file or a summary."""
        d = asdict(self)
        d["step_weights"] = list(d["step_weights"])
        d["event_weights"] = [list(row) for row in d["event_weights"]]
        if d["rep_joints"] is not None:
            d["rep_joints"] = list(d["rep_joints"])
        return d

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], where: str = "engine config") -> "EngineConfig":
        """Build from a TOML/JSON table; unknown keys are a ConfigError naming the closest valid key."""
        check_keys(table, {f.name for f in fields(cls)}, where)
        values = dict(table)
        if "step_weights" in values:
            values["step_weights"] = tuple(values["step_weights"])
        if values.get("rep_joints") is not None:
            values["rep_joints"] = tuple(values["rep_joints"])
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:     # e.g. band = "abc": int() raises ValueError
            raise ConfigError(f"{where}: {exc}; check the value types") from None
