"""Where each view looks from and how close: the default view from the expert's plane of motion,
the front / side / top presets, and fit-to-panel.

*Views.*  The performer's facing is taken from the hips (else the shoulders): left = left hip −
right hip, forward = left × up.  ``front`` looks at the performer from the front, ``side`` from
its right, ``top`` from above with forward up the screen.  ``auto`` (the default) looks
perpendicular to the expert's plane of largest motion: the eigenvector of the smallest
eigenvalue of the covariance of all joint displacements (each joint's trajectory minus its
mean).  A squat or a drop jump moves in the sagittal plane (up-down and forward-back): its
normal is the body's left-right axis, so ``auto`` is a side view.  A golf swing's hands travel
in the tilted swing plane, which holds the target line (the golfer's left-right): its normal
lies in the sagittal plane, tilted, and the horizontal view along it is face-on (front), the
view in which the swing arc reads as an arc.  A plane of motion that is nearly horizontal
(normal within 25° of vertical) is seen from the top.  Side and front views are taken from
slightly above (:data:`VIEW_PITCH`).  A plane is taken only when the motion determines it: its
largest variance at least :data:`PLANE_MIN_VAR` (a few near-still frames are noise) and its
smallest at most :data:`PLANE_FLATNESS` of the middle one (a flat plane, not a blob); live,
without the expert's clip, the view is chosen again every :data:`RETRY_FRAMES` frames until it
is (until then, the classic quarter view).

*Fit to panel.*  Each frame, every sphere of a view's bodies and every arrow end, with its
radius, is expressed in the camera's right / up / toward-viewer axes relative to an anchor (the
floor point under the performer's centroid, smoothed): a box.  Within one repetition (and one
camera direction) the box only grows, as the union of the frames' boxes, so the zoom never pumps
with the movement and a take-off or the top of a swing stays inside; a new repetition lets it
shrink back smoothly (:data:`SHRINK_TAU_S`).  The box is then fitted into the panel's free
region (the panel minus the HUD bands at its top and bottom, minus :data:`MARGIN`; the bands
too only grow within a repetition, so a banner coming and going does not zoom): at the box's
nearest depth exactly, everything farther appears smaller and so stays inside.
"""

from __future__ import annotations

import math
import warnings
from typing import Callable

import numpy as np

from .camera import OrbitCamera

#: Views a camera can be set to (keys 0-3 and the view buttons); an orbit drag makes it "free".
VIEW_NAMES: tuple[str, ...] = ("auto", "front", "side", "top")
#: Side and front views look from this far above the horizontal.
VIEW_PITCH = math.radians(8.0)
#: The top view's pitch (the camera clamps at 85°).
TOP_PITCH = math.radians(85.0)
#: A plane of motion whose normal is this close to vertical is seen from the top.
TOP_COS = math.cos(math.radians(25.0))
#: Fraction of the free region left empty on each side.
MARGIN = 0.03
#: Time constant (s) of the box shrinking back after a repetition.
SHRINK_TAU_S = 0.35
#: Time constant (s) of the anchor following the performer.
ANCHOR_TAU_S = 0.25
#: The fewest expert frames the plane of motion is estimated from.
MIN_MOTION_FRAMES = 20
#: While the plane is not determined (live, no clip), it is looked for again after this many frames:
#: each try reads every remembered expert pose (seconds of them), too much for every frame.
RETRY_FRAMES = 15
#: The plane of motion is determined only when its largest variance is this or more (m²: (3 cm)²) ...
PLANE_MIN_VAR = 0.03 ** 2
#: ... and its smallest variance at most this fraction of the middle one.
PLANE_FLATNESS = 0.3
_UP = np.array([0.0, 1.0, 0.0])
#: Per entry of PanelFit's (box, region) vector: +1 where a larger value needs more room.
_MORE = np.array([-1.0, -1.0, 1.0, 1.0, 1.0, 1.0, -1.0, 1.0, -1.0])


def _horizontal(v: np.ndarray) -> np.ndarray | None:
    h = np.array([v[0], 0.0, v[2]], dtype=np.float64)
    n = float(np.linalg.norm(h))
    return h / n if np.isfinite(n) and n > 1e-9 else None


def facing(joints: tuple[str, ...], poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(forward, left): horizontal unit vectors of the performer in ``poses`` ((T, J, 3) or
    (J, 3)), from the hips, else the shoulders; +Z forward, +X left when neither is there."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, len(joints), 3)
    for right, left in (("r_hip", "l_hip"), ("r_shoulder", "l_shoulder")):
        if right in joints and left in joints:
            d = p[:, joints.index(left)] - p[:, joints.index(right)]
            d = d[np.isfinite(d).all(axis=1)]
            lh = _horizontal(d.mean(axis=0)) if len(d) else None
            if lh is not None:
                return np.cross(lh, _UP), lh
    return np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])


def yaw_of(direction: np.ndarray) -> float:
    """The camera yaw that puts the eye along horizontal ``direction`` from the target."""
    return math.atan2(float(direction[0]), float(direction[2]))


def preset_angles(view: str, forward: np.ndarray, left: np.ndarray) -> tuple[float, float]:
    """(yaw, pitch) of a named preset for a performer facing ``forward``."""
    if view == "front":
        return yaw_of(forward), VIEW_PITCH
    if view == "side":
        return yaw_of(-left), VIEW_PITCH
    if view == "top":  # from above and a little behind: forward is up on the screen
        return yaw_of(-forward), TOP_PITCH
    raise ValueError(f"unknown view {view!r}; choose one of {', '.join(VIEW_NAMES)}")


def motion_plane_normal(poses: np.ndarray) -> np.ndarray | None:
    """Unit normal of the plane of largest motion of (T, J, 3) ``poses`` (None: too few frames,
    too little motion or no clear plane, see the module): the least-variance axis of all
    joints' displacements from their means."""
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 3 or len(p) < MIN_MOTION_FRAMES:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a joint never seen: its mean is NaN
        disp = (p - np.nanmean(p, axis=0, keepdims=True)).reshape(-1, 3)
    disp = disp[np.isfinite(disp).all(axis=1)]
    if len(disp) < MIN_MOTION_FRAMES:
        return None
    values, vectors = np.linalg.eigh(disp.T @ disp / len(disp))
    if values[-1] < PLANE_MIN_VAR or values[0] > PLANE_FLATNESS * values[1]:
        return None
    return vectors[:, 0]


def principal_view(joints: tuple[str, ...], poses: np.ndarray) -> tuple[str, float, float] | None:
    """(nearest preset name, yaw, pitch) looking perpendicular to the expert's plane of largest
    motion, or None when ``poses`` cannot tell it (see the module's docstring)."""
    normal = motion_plane_normal(poses)
    if normal is None:
        return None
    forward, left = facing(joints, poses)
    if abs(normal[1]) >= TOP_COS:
        return ("top", *preset_angles("top", forward, left))
    n = _horizontal(normal)
    if abs(float(n @ forward)) >= abs(float(n @ left)):
        n = n if n @ forward > 0 else -n
        return "front", yaw_of(n), VIEW_PITCH
    n = n if n @ left < 0 else -n  # the performer's right side
    return "side", yaw_of(n), VIEW_PITCH


class ViewChooser:
    """The camera angles for ``camera.view`` on a scene.  The expert motion they come from is
    asked for (``motion()``) only when its ``key`` changes, and for ``auto`` every :data:`RETRY_FRAMES` frames while its
    plane is not determined; once it is, the view stays for the key, so it never drifts."""

    def __init__(self) -> None:
        self._key: object = None
        self._auto: tuple[str, float, float] | None = None
        self._facing: tuple[np.ndarray, np.ndarray] | None = None
        self._wait = 0  # frames until the plane is looked for again

    def angles(self, view: str, joints: tuple[str, ...], motion: Callable[[], np.ndarray | None] | None,
               pose: np.ndarray, key: object) -> tuple[str, float, float] | None:
        """(view shown, yaw, pitch), None for a free camera.  ``motion`` gives the expert's
        (T, J, 3) motion (None: not known), ``pose`` is the expert's current (J, 3) pose (its
        facing, without a motion)."""
        if view == "free":
            return None
        if key != self._key:
            self._key, self._auto, self._facing, self._wait = key, None, None, 0
        if view != "auto":
            if self._facing is not None:
                return (view, *preset_angles(view, *self._facing))
            poses = motion() if motion is not None else None
            if poses is None:
                return (view, *preset_angles(view, *facing(joints, pose)))
            self._facing = facing(joints, poses)
            return (view, *preset_angles(view, *self._facing))
        if self._auto is None and motion is not None:
            if self._wait > 0:
                self._wait -= 1
            else:
                poses = motion()
                self._auto = principal_view(joints, poses) if poses is not None else None
                self._wait = RETRY_FRAMES - 1
        if self._auto is not None:
            return self._auto
        forward, left = facing(joints, pose)  # unknown plane: the classic front-right quarter view
        fresh = OrbitCamera()
        return "auto", yaw_of(forward) + fresh.yaw, fresh.pitch


class PanelFit:
    """Fit-to-panel for one view, smoothed over time (see the module's docstring)."""

    def __init__(self) -> None:
        self._key: object = None
        self._t: float | None = None
        self._union: np.ndarray | None = None    # r0, u0, r1, u1, near, region of the repetition so far
        self._shown: np.ndarray | None = None    # the one in use (shrinks toward _union)
        self._anchor: np.ndarray | None = None

    def update(self, points: np.ndarray, radii: np.ndarray, centre: np.ndarray, camera: OrbitCamera,
               region: tuple[float, float, float, float], aspect: float, key: object,
               time_s: float) -> tuple[np.ndarray, float]:
        """(target, distance) for this frame.  ``points`` (N, 3) with ``radii`` (N,) are what is
        drawn, ``centre`` the performer's centroid, ``region`` the free part of the panel in
        normalised device coordinates (x0, x1, y0, y1), ``key`` what must stay the same for the
        box to keep growing (repetition and camera direction), ``time_s`` the feedback's time."""
        right, up, toward = camera.basis()
        dt = None if self._t is None else time_s - self._t
        orientation = (round(camera.yaw, 6), round(camera.pitch, 6))
        snap = dt is None or not 0.0 <= dt <= 1.0 or self._key is None or self._key[1] != orientation
        ground = np.array([centre[0], 0.0, centre[2]])
        if snap or self._anchor is None:
            self._anchor = ground
        else:
            self._anchor = ground + (self._anchor - ground) * math.exp(-dt / ANCHOR_TAU_S)
        rel = np.asarray(points, dtype=np.float64) - self._anchor
        ok = np.isfinite(rel).all(axis=1)
        rel, rad = rel[ok], np.asarray(radii, dtype=np.float64)[ok]
        if not len(rel):
            return self._anchor + np.array([0.0, 1.0, 0.0]), camera.distance
        cr, cu, cf = rel @ right, rel @ up, rel @ toward
        # what must fit and where: the box, then the free region, each entry signed so that larger
        # is more room needed (a wider box, a nearer front, a smaller region)
        need = np.array([(cr - rad).min(), (cu - rad).min(), (cr + rad).max(), (cu + rad).max(), (cf + rad).max(),
                         *region])
        if snap:
            self._union, self._shown = need, need.copy()
        else:
            if self._key != (key, orientation) or self._union is None:
                self._union = need                    # a new repetition: the box may shrink again
            else:
                self._union = np.where(_MORE * need > _MORE * self._union, need, self._union)
            grow = _MORE * self._union > _MORE * self._shown
            eased = self._union + (self._shown - self._union) * math.exp(-dt / SHRINK_TAU_S)
            self._shown = np.where(grow, self._union, eased)
        self._key, self._t = (key, orientation), time_s
        return self._solve(self._shown, aspect, camera, right, up, toward)

    def _solve(self, need: np.ndarray, aspect: float, camera: OrbitCamera, right: np.ndarray, up: np.ndarray,
               toward: np.ndarray) -> tuple[np.ndarray, float]:
        r0, u0, r1, u1, near, x0, x1, y0, y1 = need
        sx, sy = (x1 - x0) * (1.0 - 2 * MARGIN), (y1 - y0) * (1.0 - 2 * MARGIN)
        tan_h = math.tan(camera.fov_y / 2.0)
        dist = max((u1 - u0) / (sy * tan_h), (r1 - r0) / (sx * tan_h * aspect), 0.3)
        tu = (u0 + u1) / 2.0 - (y0 + y1) / 2.0 * dist * tan_h
        tr = (r0 + r1) / 2.0 - (x0 + x1) / 2.0 * dist * tan_h * aspect
        target = self._anchor + tr * right + tu * up + near * toward
        return target, dist
