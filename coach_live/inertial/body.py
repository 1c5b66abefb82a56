"""Body model: sensor orientations → segment orientations → joint centres (forward kinematics).

Each segment has an anatomical frame built from joint centres (x to the performer's right, y
along the segment towards its proximal end, z = x × y, backwards), so that in an N-pose every
segment frame equals the body's heading frame.  A calibration pose, held still for a few seconds,
fixes each sensor's mounting rotation; afterwards a segment's orientation is its sensor's
orientation with the mounting taken out (finding that pose in the data, and the direction the
performer faced in it, is :mod:`coach_live.inertial.calibration`'s job).  Joint centres follow
from the pelvis outwards with constant offsets in each segment frame (the segment lengths).  A
segment without a sensor keeps the orientation it had relative to its parent in the calibration
pose, and its joints are marked estimated.  World frame: coach_live's Y up (sensor orientations
arrive in ENU and are converted).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from coach_live.errors import ConfigError
from coach_live.model import JOINTS, Motion

from .rotations import ENU_TO_YUP, heading_y, quat_to_matrix, rot_y


@dataclass(frozen=True)
class SegmentDef:
    """How a segment hangs in the tree and how its frame is built from joint centres.

    The frame's ``primary`` axis (0=x, 1=y, 2=z) points along ``primary_vec`` (from its second
    joint to its first); the ``secondary`` axis is made orthogonal to it from ``secondary_ref``:
    either a joint pair or ``"<segment>.<axis>"`` (an axis of an already built segment).
    """

    parent: str | None
    origin: str
    points: tuple[str, ...]
    primary: int
    primary_vec: tuple[str, str]
    secondary: int
    secondary_ref: tuple[str, str] | str


SEGMENTS: dict[str, SegmentDef] = {
    "pelvis": SegmentDef(None, "pelvis", ("r_hip", "l_hip"), 0, ("r_hip", "l_hip"), 1, ("chest", "pelvis")),
    "trunk": SegmentDef("pelvis", "pelvis", ("chest",), 1, ("chest", "pelvis"), 0, ("r_shoulder", "l_shoulder")),
    "head": SegmentDef("trunk", "chest", ("head",), 1, ("head", "chest"), 0, "trunk.x"),
    # shoulder girdles: the shoulders move against the thorax, so they get segments of their own
    "r_clavicle": SegmentDef("trunk", "chest", ("r_shoulder",), 0, ("r_shoulder", "chest"), 1, "trunk.y"),
    "l_clavicle": SegmentDef("trunk", "chest", ("l_shoulder",), 0, ("chest", "l_shoulder"), 1, "trunk.y"),
}
for _s in ("r", "l"):
    SEGMENTS.update({
        f"{_s}_upper_arm": SegmentDef(f"{_s}_clavicle", f"{_s}_shoulder", (f"{_s}_elbow",), 1,
                                      (f"{_s}_shoulder", f"{_s}_elbow"), 2, "trunk.z"),
        f"{_s}_forearm": SegmentDef(f"{_s}_upper_arm", f"{_s}_elbow", (f"{_s}_wrist",), 1,
                                    (f"{_s}_elbow", f"{_s}_wrist"), 2, f"{_s}_upper_arm.z"),
        f"{_s}_hand": SegmentDef(f"{_s}_forearm", f"{_s}_wrist", (f"{_s}_hand",), 1,
                                 (f"{_s}_wrist", f"{_s}_hand"), 2, f"{_s}_forearm.z"),
    })
for _s in ("r", "l"):
    SEGMENTS.update({
        f"{_s}_thigh": SegmentDef("pelvis", f"{_s}_hip", (f"{_s}_knee",), 1, (f"{_s}_hip", f"{_s}_knee"),
                                  0, "pelvis.x"),
        f"{_s}_shank": SegmentDef(f"{_s}_thigh", f"{_s}_knee", (f"{_s}_ankle",), 1,
                                  (f"{_s}_knee", f"{_s}_ankle"), 0, f"{_s}_thigh.x"),
        f"{_s}_foot": SegmentDef(f"{_s}_shank", f"{_s}_ankle", (f"{_s}_heel", f"{_s}_toe"), 2,
                                 (f"{_s}_heel", f"{_s}_toe"), 1, (f"{_s}_ankle", f"{_s}_heel")),
    })

#: Joint offsets (metres, segment frame) of a 1.75 m adult in an N-pose; scaled by height.
TEMPLATE: dict[str, dict[str, tuple[float, float, float]]] = {
    "pelvis": {"r_hip": (0.09, 0.0, 0.0), "l_hip": (-0.09, 0.0, 0.0)},
    "trunk": {"chest": (0.0, 0.42, 0.0)},
    "head": {"head": (0.0, 0.25, 0.0)},
    "r_clavicle": {"r_shoulder": (0.18, 0.0, 0.0)}, "l_clavicle": {"l_shoulder": (-0.18, 0.0, 0.0)},
    "r_upper_arm": {"r_elbow": (0.0, -0.29, 0.0)}, "l_upper_arm": {"l_elbow": (0.0, -0.29, 0.0)},
    "r_forearm": {"r_wrist": (0.0, -0.26, 0.0)}, "l_forearm": {"l_wrist": (0.0, -0.26, 0.0)},
    "r_hand": {"r_hand": (0.0, -0.08, 0.0)}, "l_hand": {"l_hand": (0.0, -0.08, 0.0)},
    "r_thigh": {"r_knee": (0.0, -0.43, 0.0)}, "l_thigh": {"l_knee": (0.0, -0.43, 0.0)},
    "r_shank": {"r_ankle": (0.0, -0.42, 0.0)}, "l_shank": {"l_ankle": (0.0, -0.42, 0.0)},
    "r_foot": {"r_heel": (0.0, -0.05, 0.05), "r_toe": (0.0, -0.06, -0.17)},
    "l_foot": {"l_heel": (0.0, -0.05, 0.05), "l_toe": (0.0, -0.06, -0.17)},
}

POSES: tuple[str, ...] = ("npose", "tpose")


def pose_rotations(pose: str) -> dict[str, np.ndarray]:
    """Each segment's frame relative to the body heading frame in a calibration pose."""
    if pose not in POSES:
        raise ConfigError(f"unknown calibration pose '{pose}'; choose one of {', '.join(POSES)}")
    out = {s: np.eye(3) for s in SEGMENTS}
    if pose == "tpose":  # arms horizontal: the arm's proximal axis points towards the trunk
        c = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # +90° about z
        for part in ("upper_arm", "forearm", "hand"):
            out[f"r_{part}"], out[f"l_{part}"] = c, c.T
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _frame(primary: int, p: np.ndarray, secondary: int, s: np.ndarray) -> np.ndarray:
    """(…,3,3) rotation whose column ``primary`` is along p and ``secondary`` is in the (p, s) plane."""
    a = _unit(p)
    if secondary == (primary + 1) % 3:
        c = _unit(np.cross(a, s))
        b = np.cross(c, a)
        third = (primary + 2) % 3
    else:
        c = _unit(np.cross(s, a))
        b = np.cross(a, c)
        third = (primary + 1) % 3
    cols = [None, None, None]
    cols[primary], cols[secondary], cols[third] = a, b, c
    return np.stack(cols, axis=-1)


def segment_frames(points: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Anatomical frames (…,3,3) of every segment whose defining joints are in ``points``."""
    frames: dict[str, np.ndarray] = {}
    for name, d in SEGMENTS.items():
        need = set(d.primary_vec) | {d.origin} | set(d.points)
        if isinstance(d.secondary_ref, tuple):
            need |= set(d.secondary_ref)
        if not need <= set(points):
            if name == "pelvis" and {"r_hip", "l_hip", "pelvis"} <= set(points):
                pass  # no chest: the pelvis takes world up as its secondary reference
            else:
                continue
        if isinstance(d.secondary_ref, tuple):
            a, b = d.secondary_ref
            if a in points and b in points:
                s = points[a] - points[b]
            else:
                s = np.broadcast_to([0.0, 1.0, 0.0], np.shape(points[d.origin]))
        else:
            seg, axis = d.secondary_ref.split(".")
            if seg not in frames:
                continue
            s = frames[seg][..., :, "xyz".index(axis)]
        p = points[d.primary_vec[0]] - points[d.primary_vec[1]]
        frames[name] = _frame(d.primary, p, d.secondary, s)
    return frames


def forward_kinematics(rots: Mapping[str, np.ndarray], offsets: Mapping[str, Mapping[str, np.ndarray]],
                       root: np.ndarray) -> dict[str, np.ndarray]:
    """Joint positions (…,3) from segment rotations (…,3,3), offsets and the pelvis position."""
    pos = {"pelvis": np.asarray(root, dtype=np.float64)}
    for s, d in SEGMENTS.items():
        if s in rots and s in offsets and d.origin in pos:
            for j, off in offsets[s].items():
                pos[j] = pos[d.origin] + np.einsum("...ij,j->...i", rots[s], off)
    return pos


def measure_offsets(motion: Motion) -> dict[str, dict[str, np.ndarray]]:
    """Mean joint offsets in each segment frame over a motion: the performer's segment lengths."""
    pts = {j: motion.joint(j) for j in motion.joints}
    frames = segment_frames(pts)
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, r in frames.items():
        d = SEGMENTS[name]
        offs = {}
        for j in d.points:
            local = np.einsum("tji,tj->ti", r, pts[j] - pts[d.origin])
            ok = np.isfinite(local).all(1)
            if ok.any():
                offs[j] = local[ok].mean(0)
        out[name] = offs
    return out


def template_offsets(height: float = 1.75, lengths: Mapping[str, float] | None = None
                     ) -> dict[str, dict[str, np.ndarray]]:
    """Offsets of the template body scaled to ``height``; ``lengths`` (segment → metres) override
    the length of a segment's first point (e.g. thigh = hip to knee)."""
    lengths = dict(lengths or {})
    unknown = sorted(set(lengths) - set(SEGMENTS))
    if unknown:
        raise ConfigError(f"unknown segment(s) {', '.join(unknown)} in lengths; valid: {', '.join(SEGMENTS)}")
    out = {}
    for seg, offs in TEMPLATE.items():
        scaled = {j: np.array(v) * height / 1.75 for j, v in offs.items()}
        if seg in lengths:
            first = np.linalg.norm(next(iter(scaled.values())))
            k = float(lengths[seg]) / first
            scaled = {j: v * k for j, v in scaled.items()}
        out[seg] = scaled
    return out


class Body:
    """Forward kinematics from sensor orientations to joint centres for one performer.

    ``sensors`` maps segment → sensor id.  Call :meth:`calibrate` once with the orientations
    measured while the performer holds the calibration pose, then :meth:`solve` per frame (or
    :meth:`solve_many` for a whole recording).
    """

    def __init__(self, offsets: Mapping[str, Mapping[str, np.ndarray]], sensors: Mapping[str, str],
                 root_position: tuple[float, float, float] = (0.0, 1.0, 0.0)) -> None:
        unknown = sorted(set(sensors) - set(SEGMENTS))
        if unknown:
            raise ConfigError(f"unknown segment(s) {', '.join(unknown)}; valid segments: {', '.join(SEGMENTS)}")
        present = {"pelvis"}
        self.segments: list[str] = []
        for name, d in SEGMENTS.items():
            if d.origin in present and name in offsets:
                self.segments.append(name)
                present |= set(offsets[name])
        self.joints: tuple[str, ...] = tuple(j for j in JOINTS if j in present)
        self._jidx = {j: i for i, j in enumerate(self.joints)}
        self.offsets = {s: {j: np.asarray(v, dtype=np.float64) for j, v in offsets[s].items()}
                        for s in self.segments}
        self.sensors = {s: sid for s, sid in sensors.items() if s in self.segments}
        self.root_position = np.asarray(root_position, dtype=np.float64)
        self._sensor_segs = [s for s in self.segments if s in self.sensors]
        self.estimated = np.zeros(len(self.joints), dtype=bool)
        for s in self.segments:
            if s not in self.sensors:
                for j in self.offsets[s]:
                    self.estimated[self._jidx[j]] = True
        self.mounts: np.ndarray | None = None  # (S,3,3) sensor frame in segment frame
        self.pose = pose_rotations("npose")
        self.heading = np.eye(3)
        self.world_fix = np.eye(3)
        self.segment_fix = {s: np.eye(3) for s in self._sensor_segs}
        # Forward kinematics as linear algebra: every (segment, point) offset is rotated by its
        # segment, and each joint sums the rotated offsets on its path from the pelvis.
        self._seg_index = {s: i for i, s in enumerate(self.segments)}
        links = [(s, j) for s in self.segments for j in self.offsets[s]]
        self._link_seg = np.array([self._seg_index[s] for s, _ in links], dtype=np.int64)
        self._link_off = np.array([self.offsets[s][j] for s, j in links]).reshape(-1, 3)
        path: dict[str, list[int]] = {"pelvis": []}
        for k, (s, j) in enumerate(links):
            path[j] = path[SEGMENTS[s].origin] + [k]
        self._ancestry = np.zeros((len(self.joints), len(links)))
        for j, ks in path.items():
            self._ancestry[self._jidx[j], ks] = 1.0
        self._sensor_rows = np.array([self._seg_index[s] for s in self._sensor_segs], dtype=np.int64)
        self._free = [s for s in self.segments if s not in self.sensors]
        # the sensor segment whose orientation sets each segment's (free ones follow their parent)
        self._driver: dict[str, str | None] = {}
        for s in self.segments:
            parent = SEGMENTS[s].parent
            self._driver[s] = s if s in self.sensors else (self._driver[parent] if parent else None)
        self._left = np.tile(ENU_TO_YUP, (len(self._sensor_segs), 1, 1))
        self._right = np.tile(np.eye(3), (len(self._sensor_segs), 1, 1))

    @property
    def calibrated(self) -> bool:
        return self.mounts is not None

    @property
    def sensor_segments(self) -> list[str]:
        """Segments carrying a sensor, in the order of :meth:`solve_array`'s rows."""
        return list(self._sensor_segs)

    @property
    def sensor_ids(self) -> list[str]:
        """Sensor ids in :attr:`sensor_segments` order."""
        return [self.sensors[s] for s in self._sensor_segs]

    def joints_moved_by(self, segments: list[str]) -> np.ndarray:
        """(J,) mask of the joints whose position depends on the sensors of ``segments``: their
        own points and everything further from the pelvis, through segments held to them."""
        links = np.array([self._driver[self.segments[g]] in segments for g in self._link_seg], dtype=bool)
        return self._ancestry[:, links].any(axis=1)

    def sensor_matrices(self, quats_enu: Mapping[str, np.ndarray]) -> np.ndarray:
        """(S,3,3) sensor→Y-up-world rotations in :attr:`_sensor_segs` order."""
        q = np.stack([np.asarray(quats_enu[self.sensors[s]], dtype=np.float64) for s in self._sensor_segs])
        return ENU_TO_YUP @ quat_to_matrix(q)

    def calibrate(self, quats_enu: Mapping[str, np.ndarray], pose: str = "npose",
                  heading: float | None = None) -> None:
        """Fix the mounting of every sensor from orientations taken in a known pose.

        ``heading`` (rad about Y: the angle of the performer's right from +x; the performer
        faces −z of that frame) is the direction the performer faces.  Without it the pelvis
        sensor's +x axis is taken as the performer's right; :class:`~coach_live.inertial.
        calibration.SuitCalibrator` measures it from knee flexion instead.
        """
        missing = [s for s in self._sensor_segs if self.sensors[s] not in quats_enu]
        if missing:
            raise ConfigError(f"no calibration orientation for segment(s) {', '.join(missing)}; "
                              "keep every sensor streaming during the calibration pose")
        self.pose = pose_rotations(pose)
        r = self.sensor_matrices(quats_enu)
        if heading is None:
            ref = self._sensor_segs.index("pelvis") if "pelvis" in self._sensor_segs else 0
            heading = heading_y(r[ref] @ np.linalg.inv(self.pose[self._sensor_segs[ref]]))
        self.heading = rot_y(heading)
        self.world_fix = np.eye(3)
        self.segment_fix = {s: np.eye(3) for s in self._sensor_segs}
        seg_cal = np.stack([self.heading @ self.pose[s] for s in self._sensor_segs])
        self.mounts = np.transpose(seg_cal, (0, 2, 1)) @ r
        self._refresh()

    def clear_calibration(self) -> None:
        """Forget the mountings (until the next :meth:`calibrate`; :meth:`solve` refuses meanwhile)."""
        self.mounts = None

    def _refresh(self) -> None:
        """Fold heading corrections, the ENU→Y-up change and the mountings into two matrix stacks."""
        if self.mounts is None:
            return
        self._left = np.stack([self.segment_fix[s] @ self.world_fix @ ENU_TO_YUP for s in self._sensor_segs])
        self._right = np.transpose(self.mounts, (0, 2, 1))

    def segment_rotations(self, quats_enu: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """World rotation of every segment (sensor ones measured, the others held to their parent)."""
        return dict(zip(self.segments, self._rotations(self._quat_array(quats_enu))))

    def _quat_array(self, quats_enu: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.array([quats_enu[self.sensors[s]] for s in self._sensor_segs], dtype=np.float64)

    def _rotations(self, q: np.ndarray) -> np.ndarray:
        """(…,G,3,3) world rotations of all segments from (…,S,4) sensor quaternions (ENU)."""
        if self.mounts is None:
            raise ConfigError("the body model is not calibrated; hold the calibration pose first")
        rots = np.empty(q.shape[:-2] + (len(self.segments), 3, 3))
        rots[..., self._sensor_rows, :, :] = self._left @ quat_to_matrix(q) @ self._right
        for s in self._free:  # held to the parent as in the calibration pose
            parent = SEGMENTS[s].parent
            base = rots[..., self._seg_index[parent], :, :] @ self.pose[parent].T if parent else self.heading
            rots[..., self._seg_index[s], :, :] = base @ self.pose[s]
        return rots

    def solve(self, quats_enu: Mapping[str, np.ndarray]) -> np.ndarray:
        """(J,3) joint centres in :attr:`joints` order for one set of sensor orientations."""
        return self.solve_array(self._quat_array(quats_enu))

    def solve_array(self, q: np.ndarray) -> np.ndarray:
        """:meth:`solve` for (S,4) quaternions already in sensor-segment order (the hot path)."""
        rots = self._rotations(q)
        links = np.einsum("kij,kj->ki", rots[self._link_seg], self._link_off)
        return self.root_position + self._ancestry @ links

    def solve_many(self, q: np.ndarray, chunk: int = 4096) -> np.ndarray:
        """(T,J,3) joint centres of (T,S,4) quaternions in :attr:`sensor_segments` order, ``chunk``
        frames at a time (the rotation stacks of an hour at 100 Hz would take gigabytes)."""
        q = np.asarray(q, dtype=np.float64)
        out = np.empty((len(q), len(self.joints), 3))
        for start in range(0, len(q), chunk):
            rots = self._rotations(q[start:start + chunk])
            links = np.einsum("tkij,kj->tki", rots[:, self._link_seg], self._link_off)
            out[start:start + chunk] = self.root_position + self._ancestry @ links
        return out

    def reset_heading(self, quats_enu: Mapping[str, np.ndarray], segments: list[str] | None = None,
                      heading: float | None = None) -> None:
        """Remove accumulated heading drift while the performer faces ``heading`` (default: the
        calibration heading).  ``segments=None`` turns the whole body; naming segments aligns
        each one's heading with the pelvis (the performer stands in the calibration pose)."""
        target = heading_y(self.heading) if heading is None else heading
        if segments is None:
            self.world_fix = np.eye(3)
            self._refresh()
            rots = self.segment_rotations(quats_enu)
            ref = rots["pelvis"] @ self.pose["pelvis"].T
            self.world_fix = rot_y(target - heading_y(ref))
            self._refresh()
            return
        unknown = [s for s in segments if s not in self.segment_fix]
        if unknown:
            raise ConfigError(f"segment(s) {', '.join(unknown)} carry no sensor; "
                              f"sensor segments: {', '.join(self.segment_fix)}")
        rots = self.segment_rotations(quats_enu)
        ref = heading_y(rots["pelvis"] @ self.pose["pelvis"].T)
        for s in segments:
            self.segment_fix[s] = rot_y(ref - heading_y(rots[s] @ self.pose[s].T)) @ self.segment_fix[s]
        self._refresh()
