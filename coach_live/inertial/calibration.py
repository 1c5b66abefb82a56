"""Calibration for real people: the still pose found in the data, the heading found from movement.

A suit is calibrated in three phases, fed one frame of sensor orientations at a time by
:class:`SuitCalibrator` (the live drivers call it per frame; :func:`solve_recording` runs the
same stage over a file, so both take one code path):

1. **waiting**: every sensor's angular speed, taken from its orientations alone (some recordings
   carry no gyro), must stay below ``still_rad_s`` for ``min_still_s``.  The first such window is
   the calibration pose; each sensor's mean orientation over it is stored.
2. **provisional**: the body is calibrated from the stored orientations with a provisional
   heading (the pelvis sensor's +x taken as the performer's right, the old mounting rule), so
   frames flow at once.
3. **final**: the heading is measured from knee flexion and the body is calibrated again from
   the stored orientations with it.  After calibration every segment frame equals the heading
   frame in the pose, whatever the heading, so the heading (one angle about vertical) is the only
   unknown left.  The rotation of a shank relative to its thigh, carried back into the pose
   (``A = C_thigh · R_thighᵀ · R_shank · C_shankᵀ``, C the still-pose sensor orientations) equals
   ``H · R_knee · Hᵀ``: the knee rotation in the thigh frame, turned by the heading frame H; it
   needs no heading to compute.  Flexion turns about the thigh's x axis (the performer's right)
   and moves the ankle backwards (+z), which is a *negative* rotation about +x; so the horizontal
   part ``v`` of A's rotation vector points to the performer's left and the heading is
   ``atan2(v_z, −v_x)``.  Within a knee, frames are weighted by their flexion (summing ``v`` does
   that); the two knees are combined with equal weights, because turned-out feet or knees falling
   in turn their axes by mirror-image angles, which then cancel (:class:`HeadingEvidence`).

This holds in both calibration poses (legs straight: thigh and shank frames equal the heading
frame in the N-pose and the T-pose alike).

What the performer does: stand still in the calibration pose for ``calibration_s`` (default 2 s),
then walk a few steps or do two knee bends.  The heading is accepted after :data:`BENDS_NEEDED`
knee bends (both knees counted together) of at least 25°, and then kept: the frames change
calibration twice at most (provisional, final), never again until :meth:`SuitCalibrator.
recalibrate`.  ``epoch`` in the status counts those changes.

Heading sources, reported in :meth:`SuitCalibrator.status`: ``"movement"`` (the default),
``"config"`` (an explicit angle from the suit config or the command line; final at once),
``"pelvis"`` (the pelvis sensor rule: chosen explicitly, used when the body has no thigh+shank
pair, and the provisional heading while the knee evidence gathers).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping

import numpy as np

from coach_live.errors import ConfigError
from coach_live.model import Motion

from .body import Body
from .rotations import ENU_TO_YUP, heading_y, quat_conj, quat_mul

if TYPE_CHECKING:
    from .suit import Suit

#: Angular speed (rad/s) below which every sensor counts as still.  A person holding a pose sways
#: at 0.01–0.05 rad/s and orientation jitter adds a few hundredths more over the speed baseline
#: below (0.1° per sample → 0.025 rad/s), so a still performer reads under about 0.1 rad/s; any
#: deliberate movement is far above 0.2 rad/s (a slow arm raise is about 0.5 rad/s, walking turns
#: the shanks at 3–6 rad/s).  0.2 rad/s leaves a factor of two on each side.
STILL_RAD_S = 0.2
#: A still stretch may wander at most this far (rad, any sensor) from its first orientation:
#: standing sway is a degree or two, while turning just under :data:`STILL_RAD_S` for 2 s would
#: sweep 23° and average the mountings over the sweep.
STILL_SPAN_RAD = math.radians(5.0)
#: Baseline (s) over which angular speed is taken: the rotation between the orientations this
#: far apart, divided by their time difference.  Successive samples at 100 Hz would amplify the
#: orientation jitter tenfold; 0.1 s still resolves the start and end of a movement to 0.1 s.
SPEED_LAG_S = 0.1
#: A knee counts as bent above this flexion; the bend is complete when it straightens below
#: :data:`STRAIGHT_RAD` again (hysteresis, so jitter around one threshold counts no bends).
BEND_RAD = math.radians(25.0)
STRAIGHT_RAD = math.radians(15.0)
#: Frames with less flexion than this add no heading evidence (their axis is mostly jitter).
MIN_FLEXION_RAD = math.radians(10.0)
#: Knee bends (both knees together) needed before the heading is accepted: two knee bends, or
#: about two strides of walking.
BENDS_NEEDED = 4
#: The flexion axes may scatter at most this much (weighted circular spread) for the heading to
#: be accepted; more means the knees turned about other axes as much as they flexed.
MAX_SPREAD_RAD = math.radians(30.0)
#: The two knees' flexion axes may disagree at most this much for the heading to be accepted.
#: Walking or bending, both knees flex about the performer's right (turned-out feet tilt each by
#: 10-15°); axes far apart mean the legs' sensors do not describe two knees of one person facing
#: one way (left and right or thigh and shank swapped, a seated or lying start, sensors whose
#: world frames differ in heading), and their bisector would be a heading from noise.
MAX_KNEE_DISAGREEMENT_RAD = math.radians(45.0)
#: The knee pairs the heading is measured on: (name, thigh segment, shank segment).
KNEES: tuple[tuple[str, str, str], ...] = (("r_knee", "r_thigh", "r_shank"), ("l_knee", "l_thigh", "l_shank"))

HEADING_RULES: tuple[str, ...] = ("movement", "pelvis")
WAITING, PROVISIONAL, FINAL = "waiting", "provisional", "final"


class NoStillPeriodError(ConfigError):
    """A recording holds no still period long enough to calibrate from."""


@dataclass(frozen=True)
class StillWindow:
    """The calibration window: frame indices (both inclusive) and times (s)."""

    start_index: int
    end_index: int
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def as_dict(self) -> dict:
        return {"start_index": self.start_index, "end_index": self.end_index,
                "start_s": round(self.start_s, 6), "end_s": round(self.end_s, 6)}


def angular_speed(q0: np.ndarray, q1: np.ndarray, dt: float) -> np.ndarray:
    """(S,) angular speed (rad/s) of each sensor turning from ``q0`` to ``q1`` (S,4) in ``dt`` s."""
    rel = quat_mul(quat_conj(q0), q1)
    angle = 2.0 * np.arctan2(np.linalg.norm(rel[..., 1:], axis=-1), np.abs(rel[..., 0]))
    return angle / dt


def mean_quaternion(q: np.ndarray) -> np.ndarray:
    """(S,4) mean of (N,S,4) unit quaternions of nearby orientations (signs aligned to the first)."""
    sign = np.where(np.sum(q * q[:1], axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    m = np.sum(q * sign, axis=0)
    return m / np.linalg.norm(m, axis=-1, keepdims=True)


class StillDetector:
    """Finds the earliest stretch of ``min_still_s`` in which every sensor is still, frame by frame.

    :meth:`update` takes each frame's (S,4) orientations (None, or a non-finite row, when a
    sensor is missing: that breaks the stretch).  A frame is still when every sensor turned
    slower than ``still_rad_s`` since the frame :data:`SPEED_LAG_S` earlier; the stretch then
    covers that earlier frame too, and lasts while no sensor has turned more than
    :data:`STILL_SPAN_RAD` from the stretch's first frame.
    """

    def __init__(self, min_still_s: float, still_rad_s: float = STILL_RAD_S, lag_s: float = SPEED_LAG_S) -> None:
        self.min_still_s = float(min_still_s)
        self.still_rad_s = float(still_rad_s)
        self.lag_s = float(lag_s)
        self.longest_s = 0.0
        self._k = 0
        self._history: deque[tuple[int, float, np.ndarray]] = deque()
        self._run: list[tuple[int, float, np.ndarray]] | None = None

    def update(self, t: float, q: np.ndarray | None) -> StillWindow | None:
        """The still window once this frame completes one, else None."""
        k, self._k = self._k, self._k + 1
        q = None if q is None else np.asarray(q, dtype=np.float64)
        usable = q is not None and bool(np.isfinite(q).all()) and bool((np.linalg.norm(q, axis=-1) > 0.0).all())
        if not usable or (self._history and not t > self._history[-1][1]):
            # a missing sensor, a zero quaternion, or a clock that restarted (a reconnected
            # device): the stretch breaks, and the old clock's history is no baseline
            self._history.clear()
            self._run = None
            if not usable:
                return None
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        base = self._base(t)
        self._history.append((k, t, q))
        if base is None:
            return None
        if not np.all(angular_speed(base[2], q, t - base[1]) < self.still_rad_s):   # NaN is not still
            self._run = None
            return None
        if self._run is not None and np.any(angular_speed(self._run[0][2], q, 1.0) > STILL_SPAN_RAD):
            self._run = None   # crept away from where the stretch began: no pose, however slowly
        if self._run is None:
            self._run = [h for h in self._history if h[0] >= base[0]]
        else:
            self._run.append((k, t, q))
        start = self._run[0]
        self.longest_s = max(self.longest_s, t - start[1])
        if t - start[1] < self.min_still_s - 1e-9:
            return None
        return StillWindow(start[0], k, float(start[1]), float(t))

    def _base(self, t: float) -> tuple[int, float, np.ndarray] | None:
        """The newest earlier frame at least ``lag_s`` old (older ones are dropped)."""
        h = self._history
        while len(h) >= 2 and h[1][1] <= t - self.lag_s + 1e-9:
            h.popleft()
        return h[0] if h and h[0][1] <= t - self.lag_s + 1e-9 else None

    def window_orientations(self) -> np.ndarray:
        """(S,4) mean orientation of every sensor over the current still stretch."""
        if self._run is None:
            raise ValueError("no still stretch in progress")
        return mean_quaternion(np.stack([q for _, _, q in self._run]))

    def failure(self, pose: str = "npose") -> str:
        """The one-line message for a recording without a long enough still period."""
        name = {"npose": "N-pose", "tpose": "T-pose"}.get(pose, pose)
        return (f"no still period of {self.min_still_s:g} s: the longest stretch with every sensor below "
                f"{self.still_rad_s:g} rad/s lasted {self.longest_s:.2f} s; stand still in the {name} "
                f"for {self.min_still_s:g} s")


def find_still_window(times: np.ndarray, quats: np.ndarray, min_still_s: float,
                      still_rad_s: float = STILL_RAD_S, pose: str = "npose") -> StillWindow:
    """The earliest still window of (T,S,4) orientations at ``times`` (NaN rows: missing).

    Raises :class:`NoStillPeriodError` (one line: the longest still stretch and what to do) when
    there is none.
    """
    det = StillDetector(min_still_s, still_rad_s)
    for t, q in zip(np.asarray(times, dtype=np.float64), np.asarray(quats, dtype=np.float64)):
        window = det.update(float(t), q)
        if window is not None:
            return window
    raise NoStillPeriodError(det.failure(pose))


def knee_rotation_vectors(c_thigh: np.ndarray, c_shank: np.ndarray, q_thigh: np.ndarray,
                          q_shank: np.ndarray) -> np.ndarray:
    """(K,3) rotation vectors (Y-up coordinates) of the knee rotations ``A`` of the module
    docstring, from (K,4) sensor→ENU quaternions: still-pose ``c_*`` and current ``q_*``.

    ``A = C_thigh · R_thighᵀ · R_shank · C_shankᵀ`` is the quaternion
    ``c_thigh ⊗ q_thigh* ⊗ q_shank ⊗ c_shank*`` (ENU); turning its vector part by ENU→Y-up gives
    the rotation vector in Y-up coordinates.
    """
    a = quat_mul(quat_mul(c_thigh, quat_conj(q_thigh)), quat_mul(q_shank, quat_conj(c_shank)))
    a = a * np.where(a[:, :1] < 0.0, -1.0, 1.0)
    s = np.linalg.norm(a[:, 1:], axis=1)
    angle = 2.0 * np.arctan2(s, a[:, 0])
    f = np.divide(angle, s, out=np.zeros_like(s), where=s > 1e-15)   # no rotation: a zero vector
    return (a[:, 1:] * f[:, None]) @ ENU_TO_YUP.T


def heading_of(v: np.ndarray) -> float:
    """Heading (rad about Y) from the horizontal (x, z) part of flexion rotation vectors summed.

    Flexion is a negative rotation about the performer's right, so ``-v`` points right, and the
    heading is the angle of the right axis about Y (as :func:`~coach_live.inertial.rotations.heading_y`).
    """
    return math.atan2(float(v[1]), -float(v[0]))


def circular_spread(resultant: float, total: float) -> float:
    """Weighted circular standard deviation (rad) from the resultant length and total weight."""
    if total <= 0.0:
        return math.pi
    r = min(1.0, resultant / total)
    return math.sqrt(-2.0 * math.log(r)) if r > 0.0 else math.pi


class KneeEvidence:
    """Flexion of one knee since the still pose: bends counted, rotation vectors summed."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.sum = np.zeros(2)   # Σ horizontal (x, z) rotation vectors of frames that count
        self.weight = 0.0        # Σ of their lengths (the flexion angles)
        self.frames = 0
        self.bends = 0
        self.peak = 0.0
        self._bent = False

    def add(self, v: np.ndarray) -> None:
        """One frame's knee rotation vector (Y-up, see :func:`knee_rotation_vectors`)."""
        h = np.array([v[0], v[2]])
        flex = float(np.hypot(*h))
        self.peak = max(self.peak, flex)
        if not self._bent and flex >= BEND_RAD:
            self._bent = True
        elif self._bent and flex < STRAIGHT_RAD:
            self._bent = False
            self.bends += 1
        if flex >= MIN_FLEXION_RAD:
            self.sum += h
            self.weight += flex
            self.frames += 1

    def as_dict(self) -> dict:
        have = self.weight > 0.0
        return {"bends": self.bends, "peak_deg": round(math.degrees(self.peak), 2), "frames": self.frames,
                "heading_deg": round(math.degrees(heading_of(self.sum)), 3) if have else None,
                "spread_deg": round(math.degrees(circular_spread(float(np.linalg.norm(self.sum)), self.weight)), 3)
                if have else None}


class HeadingEvidence:
    """The knees of one calibration: the combined heading, its spread, and whether it suffices.

    Each knee gives a direction (its flexion-weighted mean); the heading bisects them with equal
    weights.  Turning the feet out (hip external rotation) or letting the knees fall in turns the
    two flexion axes by mirror-image angles, so an equal-weight bisector cancels that bias where a
    pooled mean would favour the knee that happened to bend more.
    """

    def __init__(self, knees: list[KneeEvidence], bends_needed: int = BENDS_NEEDED) -> None:
        self.knees = knees
        self.bends_needed = bends_needed

    @property
    def bends(self) -> int:
        return sum(k.bends for k in self.knees)

    def _counted(self) -> list[KneeEvidence]:
        """The knees that count: at least one complete bend (a knee that barely flexed once would
        otherwise weigh as much as one that bent four times)."""
        return [k for k in self.knees if k.bends >= 1 and k.weight > 0.0]

    def _directions(self) -> list[np.ndarray]:
        return [k.sum / np.linalg.norm(k.sum) for k in self._counted()]

    @property
    def heading(self) -> float:
        return heading_of(sum(self._directions()))

    @property
    def spread(self) -> float:
        """Flexion-weighted circular spread (rad) of all frames' axes about their pooled mean."""
        total = sum(k.sum for k in self.knees)
        return circular_spread(float(np.linalg.norm(total)), sum(k.weight for k in self.knees))

    @property
    def knee_spread(self) -> float:
        """The largest spread of one knee's axes (rad): what acceptance looks at."""
        return max((circular_spread(float(np.linalg.norm(k.sum)), k.weight) for k in self._counted()),
                   default=math.pi)

    @property
    def knee_disagreement(self) -> float:
        """Angle (rad) between the two knees' flexion directions; 0 with one knee's evidence."""
        d = self._directions()
        return float(np.arccos(np.clip(d[0] @ d[1], -1.0, 1.0))) if len(d) == 2 else 0.0

    @property
    def sufficient(self) -> bool:
        return (self.bends >= self.bends_needed and self.knee_spread <= MAX_SPREAD_RAD
                and self.knee_disagreement <= MAX_KNEE_DISAGREEMENT_RAD)

    def as_dict(self) -> dict:
        """JSON-ready; the angles are None until a knee has flexed (no evidence to measure)."""
        have = bool(self._directions())
        names = ("heading_deg", "spread_deg", "knee_spread_deg", "knee_disagreement_deg")
        angles = dict(zip(names, (self.heading, self.spread, self.knee_spread, self.knee_disagreement))) \
            if have else dict.fromkeys(names)
        return {"bends": self.bends, "bends_needed": self.bends_needed,
                **{k: None if v is None else round(math.degrees(v), 3) for k, v in angles.items()},
                "knees": {k.name: k.as_dict() for k in self.knees}}


def check_heading_rule(heading: str | float) -> str | float:
    """``"movement"``, ``"pelvis"`` or a finite angle (rad), else a one-line ConfigError."""
    if isinstance(heading, str):
        if heading not in HEADING_RULES:
            raise ConfigError(f"heading '{heading}' not understood; use {' or '.join(HEADING_RULES)} "
                              "or an angle in degrees")
        return heading
    if isinstance(heading, bool) or not isinstance(heading, (int, float)) or not math.isfinite(heading):
        raise ConfigError(f"heading {heading!r} must be 'movement', 'pelvis' or a finite angle")
    return float(heading)


class SuitCalibrator:
    """The calibration stage of one performer: still pose, provisional heading, heading from movement.

    Feed every frame to :meth:`update` (orientations by sensor id, sensor→ENU, w x y z); the
    body is calibrated (``body.calibrated``) from the end of the still window on, and calibrated
    again when the heading from movement is accepted.  ``heading``: ``"movement"``,
    ``"pelvis"`` or an angle (rad about Y, the direction of the performer's right from +x).
    """

    def __init__(self, body: Body, *, pose: str = "npose", min_still_s: float = 2.0,
                 still_rad_s: float = STILL_RAD_S, heading: str | float = "movement",
                 bends_needed: int = BENDS_NEEDED) -> None:
        if not min_still_s >= 0 or not still_rad_s > 0:
            raise ConfigError(f"min_still_s ({min_still_s}) must be >= 0 and still_rad_s ({still_rad_s}) > 0")
        self.body = body
        self.pose = pose
        self.min_still_s = float(min_still_s)
        self.still_rad_s = float(still_rad_s)
        self.heading_rule = check_heading_rule(heading)
        self.bends_needed = int(bends_needed)
        self.knees = [(name, body.sensors[th], body.sensors[sh]) for name, th, sh in KNEES
                      if th in body.sensors and sh in body.sensors]
        self.epoch = 0           #: how many times this stage has (re)calibrated the body
        self._restart()

    @classmethod
    def from_suit(cls, suit: "Suit", body: Body) -> "SuitCalibrator":
        """The stage with a suit config's pose, still period, threshold and heading rule."""
        return cls(body, pose=suit.pose, min_still_s=suit.calibration_s, still_rad_s=suit.still_rad_s,
                   heading=suit.heading_rule())

    def recalibrate(self) -> None:
        """Start over: forget the calibration and wait for a new still period (no frames until
        then, so none of the old calibration follows the request)."""
        self.body.clear_calibration()
        self._restart()

    def _restart(self) -> None:
        self.phase = WAITING
        self.window: StillWindow | None = None
        self.still_quats: dict[str, np.ndarray] | None = None
        self.evidence: HeadingEvidence | None = None
        self.heading_source: str | None = None
        self.final_s: float | None = None
        self._detector = StillDetector(self.min_still_s, self.still_rad_s)

    def update(self, t: float, quats: Mapping[str, np.ndarray]) -> str:
        """Take one frame (a sensor may be missing); returns the phase after it."""
        if self.phase == WAITING:
            self._look_for_stillness(t, quats)
        elif self.phase == PROVISIONAL:
            self._gather(t, quats)
        return self.phase

    def _look_for_stillness(self, t: float, quats: Mapping[str, np.ndarray]) -> None:
        ids = self.body.sensor_ids
        q = np.array([quats[s] for s in ids], dtype=np.float64) if all(s in quats for s in ids) else None
        window = self._detector.update(t, q)
        if window is None:
            return
        self.window = window
        self.still_quats = dict(zip(ids, self._detector.window_orientations()))
        rule = self.heading_rule
        if not isinstance(rule, str):
            self._finish(t, rule, "config")
        elif rule == "pelvis" or not self.knees:
            self._finish(t, None, "pelvis")
        else:
            self._calibrate(None)
            self.phase, self.heading_source = PROVISIONAL, "pelvis"
            self.evidence = HeadingEvidence([KneeEvidence(n) for n, _, _ in self.knees], self.bends_needed)

    def _gather(self, t: float, quats: Mapping[str, np.ndarray]) -> None:
        seen = [k for k, (_, a, b) in enumerate(self.knees) if _finite(quats.get(a)) and _finite(quats.get(b))]
        if seen:
            ids = [self.knees[k][1:] for k in seen]                                   # (thigh, shank)
            now = np.array([[quats[a], quats[b]] for a, b in ids], dtype=np.float64)  # (K,2,4)
            still = np.array([[self.still_quats[a], self.still_quats[b]] for a, b in ids])
            for k, v in zip(seen, knee_rotation_vectors(still[:, 0], still[:, 1], now[:, 0], now[:, 1])):
                self.evidence.knees[k].add(v)
        if self.evidence.sufficient:
            self._finish(t, self.evidence.heading, "movement")

    def _finish(self, t: float, heading: float | None, source: str) -> None:
        self._calibrate(heading)
        self.phase, self.heading_source, self.final_s = FINAL, source, t

    def _calibrate(self, heading: float | None) -> None:
        self.body.calibrate(self.still_quats, self.pose, heading)
        self.epoch += 1

    def status(self) -> dict:
        """Phase, still window, heading source and angle (degrees), knee evidence: JSON-ready."""
        st = {"phase": self.phase, "still_window": self.window.as_dict() if self.window else None,
              "longest_still_s": round(self._detector.longest_s, 3), "min_still_s": self.min_still_s,
              "still_rad_s": self.still_rad_s, "heading_source": self.heading_source,
              "heading_deg": round(math.degrees(heading_y(self.body.heading)), 3) if self.body.calibrated else None,
              "final_s": None if self.final_s is None else round(self.final_s, 6), "epoch": self.epoch,
              "evidence": self.evidence.as_dict() if self.evidence else None}
        st["note"] = self._note()
        return st

    def no_still_message(self) -> str:
        """One line: how long the longest still stretch was and what to do."""
        return self._detector.failure(self.pose)

    def _note(self) -> str:
        name = {"npose": "N-pose", "tpose": "T-pose"}.get(self.pose, self.pose)
        if self.phase == WAITING:
            return f"stand still in the {name} for {self.min_still_s:g} s"
        if self.phase == PROVISIONAL and self.evidence.bends >= self.bends_needed \
                and self.evidence.knee_spread > MAX_SPREAD_RAD:
            return (f"heading provisional (pelvis sensor's +x taken as the performer's right): the knees turned "
                    f"about axes scattered {math.degrees(self.evidence.knee_spread):.0f} deg (at most "
                    f"{math.degrees(MAX_SPREAD_RAD):.0f}); bend them straight forwards, without twisting")
        if self.phase == PROVISIONAL and self.evidence.bends >= self.bends_needed \
                and self.evidence.knee_disagreement > MAX_KNEE_DISAGREEMENT_RAD:
            return (f"heading provisional (pelvis sensor's +x taken as the performer's right): the knees bend "
                    f"about axes {math.degrees(self.evidence.knee_disagreement):.0f} deg apart; check that "
                    "left/right and thigh/shank sensors are mapped right, or give the heading")
        if self.phase == PROVISIONAL:
            return (f"heading provisional (pelvis sensor's +x taken as the performer's right): walk a few "
                    f"steps or do two knee bends ({self.evidence.bends} of {self.bends_needed} bends)")
        if self.heading_source == "pelvis" and self.heading_rule == "movement":
            return "no thigh+shank pair: heading from the pelvis sensor's +x (the performer's right)"
        return "calibrated"


def _finite(q: np.ndarray | None) -> bool:
    return q is not None and bool(np.isfinite(q).all())


def solve_recording(times: np.ndarray, quats: Mapping[str, np.ndarray], body: "Body | Suit", *,
                    pose: str | None = None, min_still_s: float | None = None, still_rad_s: float | None = None,
                    heading: str | float | None = None) -> tuple[Motion, dict]:
    """Joint centres of a recording of sensor orientations, calibrated with hindsight.

    ``quats`` maps segment → (T,4) sensor→ENU quaternions (w, x, y, z) at ``times``; NaN rows are
    missing samples.  ``body`` is a :class:`Body` or a suit config (whose pose, calibration_s,
    still_rad_s and heading are the defaults of the keywords).  The frames run through
    :class:`SuitCalibrator` as a live driver would feed them; then *every* frame, those before
    and during the still period included (the performer standing is useful data, and the
    mountings held all along), is solved with the final calibration, so a file gets the converged
    heading from its first frame.  A frame missing a sensor keeps its other joints; the joints
    that sensor moves are NaN and invalid.  Returns the motion and the stage's :meth:`status`
    (still window, heading source and estimate, knee evidence), with ``valid_fraction`` added.
    """
    if not isinstance(body, Body):
        suit, body = body, body.body()
        pose = suit.pose if pose is None else pose
        min_still_s = suit.calibration_s if min_still_s is None else min_still_s
        still_rad_s = suit.still_rad_s if still_rad_s is None else still_rad_s
        heading = suit.heading_rule() if heading is None else heading
    times = np.asarray(times, dtype=np.float64)
    q = _stack_segments(times, quats, body)
    stage = SuitCalibrator(body, pose=pose or "npose", min_still_s=2.0 if min_still_s is None else min_still_s,
                           still_rad_s=STILL_RAD_S if still_rad_s is None else still_rad_s,
                           heading="movement" if heading is None else heading)
    ids = body.sensor_ids
    for t, row in zip(times, q):
        stage.update(float(t), dict(zip(ids, row)))
    if stage.window is None:
        raise NoStillPeriodError(stage.no_still_message())
    missing = ~np.isfinite(q).all(axis=-1)                       # (T,S)
    pos = body.solve_many(np.where(missing[..., None], [1.0, 0.0, 0.0, 0.0], q))
    valid = np.ones(pos.shape[:2], dtype=bool)
    for i, seg in enumerate(body.sensor_segments):
        if missing[:, i].any():
            valid[np.ix_(missing[:, i], body.joints_moved_by([seg]))] = False
    pos[~valid] = np.nan
    dt = np.diff(times)
    rate = float(1.0 / np.median(dt)) if len(dt) else 0.0
    report = stage.status()
    report["valid_fraction"] = round(float(valid.mean()), 6)
    motion = Motion(times, pos, valid, body.joints, rate,
                    meta={"source": "inertial", "estimated": [j for j, e in zip(body.joints, body.estimated) if e],
                          "calibration": report})
    return motion, report


def _stack_segments(times: np.ndarray, quats: Mapping[str, np.ndarray], body: Body) -> np.ndarray:
    """(T,S,4) orientations in the body's sensor order from segment-keyed (T,4) arrays."""
    missing = [s for s in body.sensor_segments if s not in quats]
    if missing:
        raise ConfigError(f"no orientations for segment(s) {', '.join(missing)} that the body carries sensors on")
    arrays = [np.asarray(quats[s], dtype=np.float64) for s in body.sensor_segments]
    bad = [s for s, a in zip(body.sensor_segments, arrays) if a.shape != (len(times), 4)]
    if bad:
        raise ConfigError(f"orientations of segment(s) {', '.join(bad)} are not {len(times)}×4 "
                          "(one w, x, y, z row per time)")
    return np.stack(arrays, axis=1)
