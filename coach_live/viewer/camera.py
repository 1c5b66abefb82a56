"""Orbit camera shared by both views, projection to pixels, and ray picking on joint spheres.

The camera orbits a target point (yaw about +Y, pitch above the floor, distance).  Its
direction is a named ``view`` (``auto``, ``front``, ``side``, ``top``: ``framing.py`` turns it
into yaw and pitch each frame) until an orbit drag makes it ``free``.  With ``follow`` on, each
view fits its own bodies and arrows into its panel (``framing.PanelFit``) so a travelling or
jumping athlete stays in frame; the wheel zoom then scales the fitted distance.  Pixel coordinates everywhere in the viewer are window pixels with the origin at the
top-left corner, as GLFW reports the cursor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Viewport = tuple[int, int, int, int]  # x, y (from the top-left), width, height in pixels
#: The camera's distance (m) when nothing is fitted; with fitting, the zoom is relative to it.
DEFAULT_DISTANCE = 3.6


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b for two 3-vectors (``np.cross`` costs ten times as much for one pair, a few times per frame)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 1.0, 0.0])) -> np.ndarray:
    """Right-handed view matrix (4x4, column vectors)."""
    f = target - eye
    f = f / np.linalg.norm(f)
    s = _cross(f, up)
    s = s / np.linalg.norm(s)
    u = _cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective(fov_y_rad: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection matrix (4x4)."""
    f = 1.0 / np.tan(fov_y_rad / 2.0)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = f / aspect, f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


@dataclass
class OrbitCamera:
    """Yaw/pitch/distance around a target; one instance is shared by the expert and learner views."""

    yaw: float = np.radians(30.0)
    pitch: float = np.radians(15.0)
    distance: float = DEFAULT_DISTANCE
    target: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov_y: float = np.radians(40.0)
    follow: bool = True
    view: str = "auto"  # a name of framing.VIEW_NAMES, or "free" after an orbit drag

    def reset(self) -> None:
        """Back to the default view."""
        fresh = OrbitCamera()
        self.yaw, self.pitch, self.distance, self.target = fresh.yaw, fresh.pitch, fresh.distance, fresh.target
        self.follow, self.view = True, "auto"

    def orbit(self, d_yaw: float, d_pitch: float) -> None:
        """Turn the camera by hand: it leaves the named view it was in."""
        self.view = "free"
        self.yaw += d_yaw
        self.pitch = float(np.clip(self.pitch + d_pitch, np.radians(-80.0), np.radians(85.0)))

    def zoom(self, factor: float) -> None:
        self.distance = float(np.clip(self.distance * factor, 0.5, 30.0))

    def eye(self, target: np.ndarray) -> np.ndarray:
        cp = np.cos(self.pitch)
        offset = np.array([cp * np.sin(self.yaw), np.sin(self.pitch), cp * np.cos(self.yaw)])
        return target + self.distance * offset

    @property
    def zoom_scale(self) -> float:
        """The wheel zoom as a factor on a fitted distance (1 at the default distance)."""
        return self.distance / DEFAULT_DISTANCE

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, toward the viewer) unit vectors of the current direction, as the view
        matrix of :meth:`matrices` has them."""
        toward = self.eye(np.zeros(3)) / self.distance
        right = _cross(-toward, np.array([0.0, 1.0, 0.0]))
        right /= np.linalg.norm(right)
        return right, _cross(right, -toward), toward

    def matrices(self, aspect: float, target: np.ndarray | None = None,
                 distance: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(view, projection) for a viewport of the given aspect, centred on ``target`` from
        ``distance`` (default: the camera's own)."""
        tgt = self.target if target is None else target
        d = self.distance if distance is None else distance
        view = look_at(tgt + d * (self.eye(tgt) - tgt) / self.distance, tgt)
        proj = perspective(self.fov_y, aspect, 0.05, 100.0)
        return view, proj


def project(points: np.ndarray, view: np.ndarray, proj: np.ndarray, viewport: Viewport) -> np.ndarray:
    """World points (N, 3) → window pixels (N, 2), origin top-left (NaN behind the camera)."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    hom = np.hstack([pts, np.ones((len(pts), 1))]) @ (proj @ view).T
    w = hom[:, 3:4]
    ndc = np.where(w > 1e-9, hom[:, :3] / np.where(w > 1e-9, w, 1.0), np.nan)
    x0, y0, vw, vh = viewport
    px = x0 + (ndc[:, 0] + 1.0) * 0.5 * vw
    py = y0 + (1.0 - ndc[:, 1]) * 0.5 * vh
    return np.stack([px, py], axis=-1)


def pixel_ray(px: float, py: float, view: np.ndarray, proj: np.ndarray, viewport: Viewport) -> tuple[np.ndarray, np.ndarray]:
    """World-space ray (origin, unit direction) through window pixel (px, py)."""
    x0, y0, vw, vh = viewport
    nx = 2.0 * (px - x0) / vw - 1.0
    ny = 1.0 - 2.0 * (py - y0) / vh
    inv = np.linalg.inv(proj @ view)
    near = inv @ np.array([nx, ny, -1.0, 1.0])
    far = inv @ np.array([nx, ny, 1.0, 1.0])
    near, far = near[:3] / near[3], far[:3] / far[3]
    d = far - near
    return near, d / np.linalg.norm(d)


def pick_sphere(origin: np.ndarray, direction: np.ndarray, centres: np.ndarray, radius: float) -> int | None:
    """Index of the nearest sphere hit by the ray (centres (N, 3); NaN centres never hit), or None."""
    c = np.asarray(centres, dtype=np.float64) - origin
    along = c @ direction
    perp2 = np.einsum("ij,ij->i", c, c) - along ** 2
    hit = np.isfinite(perp2) & (perp2 <= radius ** 2) & (along > 0)
    if not hit.any():
        return None
    depth = np.where(hit, along - np.sqrt(np.clip(radius ** 2 - perp2, 0, None)), np.inf)
    return int(np.argmin(depth))
