"""The one renderer used by the window and by headless snapshots.

It draws into whatever framebuffer is bound (the window's, or an offscreen one): two views
(expert, learner) that share one camera direction (a named view, ``framing.py``), each fitted to
its own bodies and arrows, with a floor grid and a shaded mannequin; the learner view adds the
translucent expert ghost; the expert's recent limb path and the arrows go last with the depth
test off so the body never hides them, the longest difference arrow labelled with its length;
then the HUD (laid out first, so the bodies are fitted clear of it: the cue banner or the
directive over the learner view, the own-time indicator in the expert view, each view's title
and colour legend, the view buttons), the timeline with its repetitions, and the control
panel.  Each primitive type (spheres, capsule bodies, arrow shafts, arrow heads, HUD quads) is
one instanced draw call per view.  Every unit mesh is wound counter-clockwise seen from
outside (the open cylinders' ends sit in a joint sphere or under an arrow head), so back faces
are culled: a software rasteriser pays for every triangle it sets up and shades, the
translucent ghost blends one surface instead of two, and an arrow drawn without the depth test
shows its outside instead of whichever face came last.  :meth:`Renderer.describe` says what
the last frame drew (the ``--scene`` JSON), from the same projection the frame used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import moderngl
import numpy as np

from ..engine.directive import pretty_name
from .angles import ANGLES
from .camera import OrbitCamera, Viewport, pick_sphere, pixel_ray, project
from .controls import (CAPTURE_LABEL, DRIVER_BUTTONS, EXPERT_TIME_CAPTION, EXPERT_TIME_LABELS, PANEL_H,
                       SENSITIVITY_LABEL, VIEW_BUTTONS, Panel, viewports)
from .framing import PanelFit, ViewChooser
from .geometry import cone_mesh, cylinder_mesh, grid_lines, sphere_mesh
from .hud import HELP_LINES, GlyphAtlas, HudInfo, QuadBatch, centred, status_lines
from .owntime import ON_TIME_S
from .scene import (EXPERT_ARROW_RGBA, FAST_RGB, GHOST_RGBA, LEARNER_ARROW_RGBA, SLOW_RGB, Arrow3D, Body, Scene,
                    ViewState)

#: One background for both views, cleared once for the whole window (Mesa clears a whole
#: framebuffer with its fast path but a scissored part of it by drawing a quad), and a line between them.
BACKGROUND = (0.115, 0.13, 0.155)
#: The state every mesh is drawn with (see the module): depth-tested, back faces culled.
MESH_STATE = moderngl.DEPTH_TEST | moderngl.CULL_FACE
DIVIDER_RGBA = (0.32, 0.34, 0.38, 1.0)
DIVIDER_PX = 2.0
#: The expert's path is drawn with at most this many tube segments (its points a subset of the path's).
PATH_SEGMENTS = 24
GRID_RGBA = (0.35, 0.37, 0.40, 1.0)
SHAFT_RADIUS = 0.03
HEAD_RADIUS = 0.07
HEAD_LENGTH = 0.11
#: The expert's recent limb path: a thin violet tube, a dot at its newest end.
PATH_RADIUS = 0.012
PATH_RGBA = np.array([0.85, 0.65, 1.00, 0.95])
#: A held implement (``implement.py``): a thin light-cyan shaft.
SHAFT_RADIUS_IMPLEMENT = 0.014
IMPLEMENT_RGBA = np.array([0.35, 0.90, 1.00, 1.0])
#: The longest difference arrow's length label: larger text on a dark backing.
LABEL_SCALE = 1.4
LABEL_BACK_RGBA = (0.0, 0.0, 0.0, 0.55)
#: At most this fraction of a view's height is kept clear for its HUD at the top, and at the bottom.
MAX_BAND = 0.35
#: The column the bodies take across a view (``Renderer.free_region``): their width at the free
#: height, with this much to spare (the box of a repetition is a union of frames) and this many
#: pixels each side; the free height is searched among this many candidates at once, twice,
#: the second time between the best and the next (under 1 px on a 720 px view).
COLUMN_SLACK = 1.15
COLUMN_PAD = 12.0
COLUMN_CANDIDATES = 33
COLUMN_PASSES = 2
BUTTON_ON_RGBA = (0.25, 0.55, 0.85, 1.0)
BUTTON_OFF_RGBA = (0.28, 0.29, 0.33, 1.0)
#: The live expert capture button: dark teal, beside the amber driver buttons.
CAPTURE_BUTTON_RGBA = (0.10, 0.38, 0.40, 1.0)
#: Repetitions on a recording's timeline: a band from start to end, a tick at the start.
REP_MARK_RGBA = (0.35, 0.75, 0.95, 0.55)
REP_TICK_RGBA = (0.55, 0.90, 1.00, 1.0)
#: View titles and the legend (a square swatch per colour, then its meaning).
TITLE_RGBA = (0.75, 0.78, 0.82, 1.0)
LEGEND_TEXT_RGBA = (0.80, 0.82, 0.85, 1.0)
SWATCH = 12.0
LEGEND_SCALE = 0.85
#: The joint-angle plot beside its readout: its size (px), backing, and the expert's colour.
PLOT_W, PLOT_H = 140.0, 40.0
PLOT_BACK_RGBA = (0.0, 0.0, 0.0, 0.45)
GHOST_PLOT_RGBA = (*GHOST_RGBA[:3], 1.0)
WHITE = (0.95, 0.95, 0.95, 1.0)
DIRECTIVE_RGBA = (1.0, 0.95, 0.55, 1.0)
#: The between-repetitions cue: large light-cyan text on a dark band across the learner view.
CUE_RGBA = (0.55, 0.95, 1.0, 1.0)
CUE_BAND_RGBA = (0.0, 0.0, 0.0, 0.7)
CUE_SCALE = 2.0
#: The own-time indicator: blue-ish when the learner is behind (slow), red-ish ahead (fast).
BEHIND_RGBA = (0.50, 0.65, 1.0, 1.0)
AHEAD_RGBA = (1.0, 0.50, 0.45, 1.0)
INDICATOR_SCALE = 1.3
NOTICE_RGBA = (0.6, 0.9, 1.0, 1.0)
#: The driver command buttons (heading reset, recalibration; live only): dark amber, actions not toggles.
DRIVER_BUTTON_RGBA = (0.45, 0.33, 0.12, 1.0)
#: Freeze frames (recorded): a strip across the views just above the learner view's legend, at
#: most this fraction of its height and this many pixels; each moment a cell of at most
#: KEY_CELL_W px, its name over two thumbnails (expert left, learner right) on a dark ground.
KEY_STRIP_FRACTION = 0.22
KEY_STRIP_MAX_H = 130.0
KEY_CELL_W = 220.0
KEY_BACK_RGB = (0.05, 0.06, 0.08)
KEY_LABEL_RGBA = (0.80, 0.90, 1.00, 1.0)
#: A thumbnail's body fills it up to this margin (fraction of its half size).
KEY_MARGIN = 1.12

_MESH_VS = """
#version 330
uniform mat4 u_vp;
in vec3 in_pos; in vec3 in_norm;
in vec3 in_a; in vec3 in_b; in float in_radius; in vec4 in_color;
out vec3 v_norm; out vec4 v_color;
void main() {
    vec3 axis = in_b - in_a;
    float len = length(axis);
    vec3 z = len > 1e-9 ? axis / len : vec3(0.0, 1.0, 0.0);
    vec3 helper = abs(z.y) < 0.99 ? vec3(0.0, 1.0, 0.0) : vec3(1.0, 0.0, 0.0);
    vec3 x = normalize(cross(helper, z));
    vec3 y = cross(z, x);
    vec3 world = in_a + (x * in_pos.x + y * in_pos.y) * in_radius + z * in_pos.z * len;
    v_norm = normalize(x * in_norm.x / in_radius + y * in_norm.y / in_radius
                       + z * in_norm.z / max(len, 1e-6));
    v_color = in_color;
    gl_Position = u_vp * vec4(world, 1.0);
}
"""
_MESH_FS = """
#version 330
uniform vec3 u_light; uniform float u_ambient;
in vec3 v_norm; in vec4 v_color;
out vec4 f_color;
void main() {
    vec3 n = normalize(v_norm);
    float diffuse = max(dot(n, u_light), 0.0) + 0.25 * max(dot(n, -u_light), 0.0);
    f_color = vec4(v_color.rgb * (u_ambient + (1.0 - u_ambient) * min(diffuse, 1.0)), v_color.a);
}
"""
_LINE_VS = """
#version 330
uniform mat4 u_vp;
in vec3 in_pos;
void main() { gl_Position = u_vp * vec4(in_pos, 1.0); }
"""
_LINE_FS = """
#version 330
uniform vec4 u_color;
out vec4 f_color;
void main() { f_color = u_color; }
"""
_QUAD_VS = """
#version 330
uniform vec2 u_size;
in vec2 in_corner;
in vec4 in_rect; in vec4 in_uv; in vec4 in_color;
out vec2 v_uv; out vec4 v_color;
void main() {
    vec2 p = in_rect.xy + in_corner * in_rect.zw;
    v_uv = mix(in_uv.xy, in_uv.zw, in_corner);
    v_color = in_color;
    gl_Position = vec4(2.0 * p.x / u_size.x - 1.0, 1.0 - 2.0 * p.y / u_size.y, 0.0, 1.0);
}
"""
_QUAD_FS = """
#version 330
uniform sampler2D u_atlas;
in vec2 v_uv; in vec4 v_color;
out vec4 f_color;
void main() { f_color = vec4(v_color.rgb, v_color.a * texture(u_atlas, v_uv).r); }
"""

_BLIT_FS = """
#version 330
uniform sampler2D u_tex;
in vec2 v_uv; in vec4 v_color;
out vec4 f_color;
void main() { f_color = vec4(texture(u_tex, v_uv).rgb * v_color.rgb, 1.0); }
"""


@dataclass
class ViewInfo:
    """What one view showed in the last frame: enough to project points and pick joints."""

    name: str
    viewport: Viewport
    view: np.ndarray
    proj: np.ndarray
    body: Body | None

    def project(self, points: np.ndarray) -> np.ndarray:
        return project(points, self.view, self.proj, self.viewport)


def _instances(a: np.ndarray, b: np.ndarray, radius: np.ndarray, rgba: np.ndarray) -> np.ndarray:
    n = len(a)
    if n == 0:
        return np.zeros((0, 11), dtype=np.float32)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64).reshape(-1, 1), (n, 1))
    c = np.broadcast_to(np.asarray(rgba, dtype=np.float64).reshape(-1, 4), (n, 4))
    out = np.hstack([a, b, r, c]).astype(np.float32)
    return out[np.isfinite(out).all(axis=1)]


def sphere_instances(body: Body) -> np.ndarray:
    tip = body.centres + np.column_stack([np.zeros((len(body.radii), 2)), body.radii])
    return _instances(body.centres, tip, body.radii, body.colours)


def bone_instances(body: Body) -> np.ndarray:
    return _instances(body.bone_a, body.bone_b, body.bone_radii, body.bone_colours)


def arrow_instances(arrows: list[Arrow3D], rgba: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(shafts, heads) instance rows: the head takes the last HEAD_LENGTH of the arrow (half of a
    short one), and a short arrow gets a proportionally slimmer head and shaft so that it stays
    an arrow instead of a blob over the joint."""
    if not arrows:
        empty = np.zeros((0, 11), dtype=np.float32)
        return empty, empty
    o = np.array([a.origin for a in arrows], dtype=np.float64)
    v = np.array([a.vector for a in arrows], dtype=np.float64)
    length = np.linalg.norm(v, axis=1, keepdims=True)
    head = np.minimum(HEAD_LENGTH, 0.5 * length)
    head_r = np.minimum(HEAD_RADIUS, 0.7 * head)
    shaft_r = np.minimum(SHAFT_RADIUS, 0.45 * head_r)
    neck = o + v * (1.0 - head / np.maximum(length, 1e-9))
    shafts = _instances(o, neck, shaft_r, np.tile(rgba, (len(o), 1)))
    heads = _instances(neck, o + v, head_r, np.tile(rgba, (len(o), 1)))
    return shafts, heads


class _InstancedMesh:
    """One unit mesh plus a growable per-instance buffer: one draw call for all instances."""

    def __init__(self, ctx: moderngl.Context, prog: moderngl.Program, mesh: tuple[np.ndarray, np.ndarray]):
        verts, idx = mesh
        self.vbo = ctx.buffer(verts.tobytes())
        self.ibo = ctx.buffer(idx.tobytes())
        self.inst = ctx.buffer(reserve=11 * 4 * 64, dynamic=True)
        self.vao = ctx.vertex_array(prog, [(self.vbo, "3f 3f", "in_pos", "in_norm"),
                                           (self.inst, "3f 3f 1f 4f/i", "in_a", "in_b", "in_radius", "in_color")],
                                    index_buffer=self.ibo)

    def draw(self, rows: np.ndarray) -> None:
        if len(rows) == 0:
            return
        data = np.ascontiguousarray(rows, dtype=np.float32).tobytes()
        if len(data) > self.inst.size:
            self.inst.orphan(max(len(data), 2 * self.inst.size))
        self.inst.write(data)
        self.vao.render(moderngl.TRIANGLES, instances=len(rows))


class Renderer:
    """Draws a :class:`Scene` (or an empty stage with a reason) into the bound framebuffer."""

    def __init__(self, ctx: moderngl.Context, atlas: GlyphAtlas | None = None):
        self.ctx = ctx
        self.atlas = atlas or GlyphAtlas.build()
        self.mesh_prog = ctx.program(vertex_shader=_MESH_VS, fragment_shader=_MESH_FS)
        self.line_prog = ctx.program(vertex_shader=_LINE_VS, fragment_shader=_LINE_FS)
        self.quad_prog = ctx.program(vertex_shader=_QUAD_VS, fragment_shader=_QUAD_FS)
        self.spheres = _InstancedMesh(ctx, self.mesh_prog, sphere_mesh())
        self.cylinders = _InstancedMesh(ctx, self.mesh_prog, cylinder_mesh())
        self.cones = _InstancedMesh(ctx, self.mesh_prog, cone_mesh())
        self.grid_vbo = ctx.buffer(grid_lines().tobytes())
        self.grid_vao = ctx.vertex_array(self.line_prog, [(self.grid_vbo, "3f", "in_pos")])
        h, w = self.atlas.image.shape
        self.atlas_tex = ctx.texture((w, h), 1, self.atlas.image.tobytes())
        self.atlas_tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        corners = np.array([0, 0, 1, 0, 0, 1, 0, 1, 1, 0, 1, 1], dtype=np.float32)
        self.quad_vbo = ctx.buffer(corners.tobytes())
        self.quad_inst = ctx.buffer(reserve=12 * 4 * 512, dynamic=True)
        self.quad_vao = ctx.vertex_array(self.quad_prog, [(self.quad_vbo, "2f", "in_corner"),
                                                          (self.quad_inst, "4f 4f 4f/i", "in_rect", "in_uv", "in_color")])
        self.views: dict[str, ViewInfo] = {}
        self.drawn_cells: list[dict] = []  # this frame's freeze-frame cells (the views fit clear of them)
        # the freeze frames, drawn once into a texture and copied to the window each frame
        self.blit_prog = ctx.program(vertex_shader=_QUAD_VS, fragment_shader=_BLIT_FS)
        self.blit_inst = ctx.buffer(reserve=12 * 4 * 16, dynamic=True)
        self.blit_vao = ctx.vertex_array(self.blit_prog, [(self.quad_vbo, "2f", "in_corner"),
                                                          (self.blit_inst, "4f 4f 4f/i", "in_rect", "in_uv", "in_color")])
        self._strip: tuple | None = None  # (what it shows, framebuffer, its window rect, thumbnail rects, boxes)
        self.fits = {"expert": PanelFit(), "learner": PanelFit()}
        self.chooser = ViewChooser()
        self.drawn: dict = {}

    # -- layout -------------------------------------------------------------------------
    @staticmethod
    def viewports(size: tuple[int, int], state: ViewState) -> dict[str, Viewport]:
        """Expert above learner (or left of it), both above the control panel."""
        return viewports(size, state.layout)

    def pick(self, x: float, y: float) -> tuple[str, str] | None:
        """(view name, joint) under window pixel (x, y) in the last frame, or None."""
        for info in self.views.values():
            vx, vy, vw, vh = info.viewport
            if info.body is None or not (vx <= x < vx + vw and vy <= y < vy + vh):
                continue
            origin, direction = pixel_ray(x, y, info.view, info.proj, info.viewport)
            hit = pick_sphere(origin, direction, info.body.centres, radius=max(0.06, float(info.body.radii.max())))
            if hit is not None:
                return info.name, info.body.joints[hit]
        return None

    @staticmethod
    def free_region(vp: Viewport, items: list[tuple[float, float, float, float]],
                    box_aspect: float | None = None) -> tuple[float, float, float, float]:
        """The part of view ``vp`` the bodies are fitted into, in normalised device coordinates
        (x0, x1, y0, y1): below every HUD item in its upper half and above every one in its lower
        half (each band at most :data:`MAX_BAND` of the height).  With ``box_aspect`` (the width
        over the height of what is fitted, in metres across the view) only the items over the
        column the bodies take count: the bodies are centred across the view, and a body fitted to
        a free height h is at most ``box_aspect`` × h wide, so a wide panel's corner text (the
        score at the left, the buttons at the right) no longer squeezes them.  The free height
        is the largest h whose column's items leave h free."""
        x, y, w, h = vp
        rects = np.asarray(items, dtype=np.float64).reshape(-1, 4)
        rects = rects[(rects[:, 1] < y + h) & (rects[:, 1] + rects[:, 3] > y)]
        upper = rects[:, 1] + rects[:, 3] / 2 < y + h / 2
        need_top = np.where(upper, rects[:, 1] + rects[:, 3] - y + 4, 0.0)
        need_bottom = np.where(upper, 0.0, y + h - rects[:, 1] + 4)

        def bands(x0: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """(top, bottom) band heights for each column [x0, x1) of the arrays given."""
            over = (rects[:, 0] < x1[:, None]) & (rects[:, 0] + rects[:, 2] > x0[:, None])
            top = np.max(np.where(over, need_top, 0.0), axis=1, initial=0.0)
            bottom = np.max(np.where(over, need_bottom, 0.0), axis=1, initial=0.0)
            return np.minimum(top, MAX_BAND * h), np.minimum(bottom, MAX_BAND * h)

        t, b = bands(np.array([x]), np.array([x + w]))
        top, bottom = float(t[0]), float(b[0])
        if box_aspect is not None and math.isfinite(box_aspect) and box_aspect > 0:
            lo, hi = h - top - bottom, float(h)  # lo is always free (every item counted); search up to hi
            for _ in range(COLUMN_PASSES):      # the largest candidate height whose column leaves it free
                cand = np.linspace(lo, hi, COLUMN_CANDIDATES)
                half = COLUMN_SLACK * box_aspect * cand / 2 + COLUMN_PAD
                t, b = bands(x + w / 2 - half, x + w / 2 + half)
                k = int(np.flatnonzero(h - t - b >= cand - 1e-9).max(initial=0))
                lo, hi = float(cand[k]), float(cand[min(k + 1, len(cand) - 1)])
                top = float(t[k])
            bottom = h - top - lo
        return -1.0, 1.0, -1.0 + 2.0 * bottom / h, 1.0 - 2.0 * top / h

    # -- drawing ------------------------------------------------------------------------
    def render(self, size: tuple[int, int], scene: Scene | None, state: ViewState, camera: OrbitCamera,
               info: HudInfo) -> None:
        """Draw one frame; :attr:`drawn` then describes it (see :meth:`describe`)."""
        ctx = self.ctx
        w, h = size
        ctx.enable_only(moderngl.NOTHING)
        ctx.scissor = None
        ctx.viewport = (0, 0, w, h)
        quads = QuadBatch()
        ctx.clear(*BACKGROUND, 1.0, depth=1.0)  # the whole window at once: the views share it
        self.views = {}
        drawn: dict = {"size": [w, h], "panels": [], "bodies": [], "arrows": [], "legend": [], "implements": [],
                       "camera": {"view": camera.view, "follow": camera.follow}, "angle": None}
        if scene is not None and camera.view != "free":
            chosen = self.chooser.angles(camera.view, scene.expert.joints, scene.expert_motion,
                                         scene.expert.centres, scene.motion_key)
            if chosen is not None:
                drawn["camera"]["resolved"], camera.yaw, camera.pitch = chosen
        self._hud(size, state, info, quads, scene, camera, drawn)
        drawn["key_frames"] = self._key_frame_cells(size, state, scene, quads)
        vps = self.viewports(size, state)
        for name, vp in vps.items():
            body = None if scene is None else (scene.expert if name == "expert" else scene.learner)
            self._render_view(name, vp, size, scene, body, state, camera, quads, drawn)
        lx, ly, lw, lh = vps["learner"]  # the line between the views: left of the learner's, or above it
        line = (lx - DIVIDER_PX / 2, ly, DIVIDER_PX, lh) if lx > 0 else (lx, ly - DIVIDER_PX / 2, lw, DIVIDER_PX)
        quads.rect(self.atlas, *line, DIVIDER_RGBA, kind="panel")
        if drawn["key_frames"]:
            self._key_frames(size, scene, camera, drawn["key_frames"])
        self._length_label(quads, drawn)
        drawn["hud"] = [t for t, _, k in quads.texts if k in ("hud", "overlay")]
        drawn["hud_text"] = [{"text": t, "rect": list(r), "kind": k} for t, r, k in quads.texts if k != "panel"]
        drawn["hud_boxes"] = [{"rect": list(r), "kind": k} for r, k in quads.boxes if k != "panel"]
        drawn["camera"].update(yaw_deg=math.degrees(camera.yaw), pitch_deg=math.degrees(camera.pitch),
                               fov_y_deg=math.degrees(camera.fov_y))
        self.drawn = drawn
        ctx.scissor = None
        ctx.viewport = (0, 0, w, h)
        ctx.disable(MESH_STATE)
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        rows = quads.array()
        if len(rows):
            data = rows.tobytes()
            if len(data) > self.quad_inst.size:
                self.quad_inst.orphan(max(len(data), 2 * self.quad_inst.size))
            self.quad_inst.write(data)
            self.atlas_tex.use(0)
            self.quad_prog["u_atlas"].value = 0
            self.quad_prog["u_size"].value = (float(w), float(h))
            self.quad_vao.render(moderngl.TRIANGLES, instances=len(rows))
        ctx.disable(moderngl.BLEND)

    def describe(self) -> dict:
        """What the last frame drew, in window pixels (origin top left) and metres: ``panels``
        (name, rect [x, y, w, h]), ``bodies`` (panel, role expert|learner|ghost, bbox [x0, y0, x1,
        y1]), ``arrows`` (panel, joint, role difference|expert_motion, start, end, length_m, and
        the largest difference arrow's ``label`` and ``label_rect``), ``hud`` (the lines of text
        shown; ``hud_text`` adds their rects and kinds, ``hud_boxes`` the flat rectangles: buttons,
        bands, the timeline), ``legend`` (swatches), ``key_frames`` (recorded: each freeze frame's
        moment, expert and learner frame, learner time, cell ``rect``, its two thumbnails'
        ``expert_rect`` / ``learner_rect`` and the bodies' boxes in them), ``camera`` (the
        view, its angles, and per panel eye, target and distance in metres), ``implements``
        (recorded: per panel a held implement's ``name``, ``grip`` and ``tip`` pixels, the same
        in metres as ``grip_m`` / ``tip_m``, and ``length_m``)."""
        return self.drawn

    def _view_bodies(self, name: str, scene: Scene, body: Body, state: ViewState) -> list[tuple[str, Body]]:
        if name == "expert":
            return [("expert", body)]
        return [("learner", body)] + ([("ghost", scene.ghost)] if state.show_ghost else [])

    def _camera_for(self, name: str, vp: Viewport, scene: Scene | None, bodies: list[tuple[str, Body]],
                    arrows: list[Arrow3D], camera: OrbitCamera, quads: QuadBatch) -> tuple[np.ndarray, np.ndarray, dict]:
        """(view, projection, camera description) of one view: fitted to its bodies, arrows and
        path when ``camera.follow`` is on, else the camera's own target and distance."""
        aspect = vp[2] / max(vp[3], 1)
        centre = bodies[0][1].centroid() if bodies else None
        if not camera.follow or scene is None or centre is None:
            view, proj = camera.matrices(aspect)
            return view, proj, {"target": camera.target.tolist(), "distance": camera.distance}
        pts = [b.centres for _, b in bodies] + [np.vstack([b.bone_a, b.bone_b]) for _, b in bodies]
        rad = [b.radii for _, b in bodies] + [np.concatenate([b.bone_radii, b.bone_radii]) for _, b in bodies]
        for a in arrows:
            pts.append(np.array([a.origin, a.origin + a.vector]))
            rad.append(np.full(2, HEAD_RADIUS))
        path = scene.path_in(name)
        if path is not None:
            pts.append(path)
            rad.append(np.full(len(path), PATH_RADIUS))
        if name in scene.implements:
            pts.append(scene.implements[name][1])
            rad.append(np.full(2, SHAFT_RADIUS_IMPLEMENT))
        right, up, _ = camera.basis()
        allp, allr = np.vstack(pts), np.concatenate(rad)
        ok = np.isfinite(allp).all(axis=1)
        across, along = allp[ok] @ right, allp[ok] @ up
        tall = float((along + allr[ok]).max() - (along - allr[ok]).min()) if ok.any() else 0.0
        wide = float((across + allr[ok]).max() - (across - allr[ok]).min()) if ok.any() else 0.0
        region = self.free_region(vp, quads.items() + [tuple(c["rect"]) for c in self.drawn_cells],
                                  wide / tall if tall > 0 else None)
        target, distance = self.fits[name].update(allp, allr, centre, camera, region,
                                                  aspect, scene.rep_id, scene.time_s)
        distance *= camera.zoom_scale
        view, proj = camera.matrices(aspect, target, distance)
        return view, proj, {"target": target.tolist(), "distance": distance}

    def _render_view(self, name: str, vp: Viewport, size: tuple[int, int], scene: Scene | None,
                     body: Body | None, state: ViewState, camera: OrbitCamera, quads: QuadBatch, drawn: dict) -> None:
        ctx = self.ctx
        x, y, vw, vh = vp
        gl_vp = (x, size[1] - y - vh, vw, vh)
        ctx.viewport = gl_vp
        ctx.scissor = gl_vp
        drawn["panels"].append({"name": name, "rect": [x, y, vw, vh]})
        bodies = self._view_bodies(name, scene, body, state) if (scene is not None and body is not None) else []
        arrows, rgba, role = (([], LEARNER_ARROW_RGBA, "difference") if scene is None else
                              (scene.expert_arrows, EXPERT_ARROW_RGBA, "expert_motion") if name == "expert"
                              else (scene.learner_arrows, LEARNER_ARROW_RGBA, "difference"))
        view, proj, cam = self._camera_for(name, vp, scene, bodies, arrows, camera, quads)
        info = self.views[name] = ViewInfo(name, vp, view, proj, body)
        eye = -view[:3, :3].T @ view[:3, 3]
        drawn["camera"][name] = {"eye": eye.tolist(), **cam}
        ctx.enable(MESH_STATE)
        self.line_prog["u_vp"].write((proj @ view).T.astype("f4").tobytes())  # column-major for GLSL
        self.line_prog["u_color"].value = GRID_RGBA
        self.grid_vao.render(moderngl.LINES)
        self._mesh_camera(view, proj)
        if not bodies:
            return
        for role_name, b in bodies:
            translucent = role_name == "ghost"
            if translucent:
                ctx.enable(moderngl.BLEND)
                ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
                ctx.depth_mask = False
            self.cylinders.draw(bone_instances(b))
            self.spheres.draw(sphere_instances(b))
            if translucent:
                ctx.depth_mask = True
                ctx.disable(moderngl.BLEND)
            box = body_bbox(info, b)
            if box is not None:
                drawn["bodies"].append({"panel": name, "role": role_name, "bbox": box})
        if name in scene.implements:  # a solid object in the hands: depth-tested like the body
            what, ends = scene.implements[name]
            self._shaft(ends)
            px = info.project(ends)
            drawn["implements"].append({"panel": name, "name": what, "grip": px[0].tolist(), "tip": px[1].tolist(),
                                        "grip_m": ends[0].tolist(), "tip_m": ends[1].tolist(),
                                        "length_m": float(np.linalg.norm(ends[1] - ends[0]))})
        ctx.disable(moderngl.DEPTH_TEST)  # paths and arrows are never hidden behind the body (still culled)
        self.mesh_prog["u_ambient"].value = 0.6
        p = scene.path_in(name)
        if p is not None:
            p = p[np.unique(np.linspace(0, len(p) - 1, min(len(p), PATH_SEGMENTS + 1)).round().astype(int))]
            self.cylinders.draw(_instances(p[:-1], p[1:], np.full(len(p) - 1, PATH_RADIUS),
                                           np.tile(PATH_RGBA, (len(p) - 1, 1))))
            self.spheres.draw(_instances(p[-1:], p[-1:] + [0, 0, PATH_RADIUS * 2], np.array([PATH_RADIUS * 2]),
                                         PATH_RGBA.reshape(1, 4)))
        shafts, heads = arrow_instances(arrows, rgba)
        self.cylinders.draw(shafts)
        self.cones.draw(heads)
        if arrows:  # one projection for all: starts, then ends
            origins = np.array([a.origin for a in arrows], dtype=np.float64)
            vectors = np.array([a.vector for a in arrows], dtype=np.float64)
            ends = info.project(np.vstack([origins, origins + vectors])).tolist()
            for a, start, end, length in zip(arrows, ends[:len(arrows)], ends[len(arrows):],
                                             np.linalg.norm(vectors, axis=1).tolist()):
                drawn["arrows"].append({"panel": name, "joint": a.name, "role": role, "start": start,
                                        "end": end, "length_m": length})

    def _mesh_camera(self, view: np.ndarray, proj: np.ndarray) -> None:
        """Set the mesh shader's camera: its matrix and a headlight-ish key light fixed to it."""
        self.mesh_prog["u_vp"].write((proj @ view).T.astype("f4").tobytes())
        light = np.array([0.4, 0.8, 0.45]) @ view[:3, :3]
        self.mesh_prog["u_light"].value = tuple(light / np.linalg.norm(light))
        self.mesh_prog["u_ambient"].value = 0.45

    def _shaft(self, ends: np.ndarray) -> None:
        """A held implement: one thin cylinder from its hands end to its tip."""
        self.cylinders.draw(_instances(ends[:1], ends[1:], np.array([SHAFT_RADIUS_IMPLEMENT]),
                                       IMPLEMENT_RGBA.reshape(1, 4)))

    def _key_frame_cells(self, size: tuple[int, int], state: ViewState, scene: Scene | None,
                         quads: QuadBatch) -> list[dict]:
        """Lay out the freeze frames (their ``key_frames`` entries in the scene description) and
        add their names to the HUD: one cell per moment, centred across the views, in a strip
        just above the learner view's lowest HUD line (its legend)."""
        self.drawn_cells = []
        if scene is None or not scene.key_frames:
            return self.drawn_cells
        a = self.atlas
        vps = self.viewports(size, state)
        lx, ly, lw, lh = vps["learner"]
        x0, x1 = min(v[0] for v in vps.values()), max(v[0] + v[2] for v in vps.values())
        low = [r[1] for _, r, k in quads.texts
               if k == "hud" and r[1] > ly + lh / 2 and r[0] < lx + lw and r[0] + r[2] > lx]
        h = min(KEY_STRIP_FRACTION * lh, KEY_STRIP_MAX_H)
        top = min(low + [ly + lh]) - 6 - h
        n = len(scene.key_frames)
        cw = min(KEY_CELL_W, (x1 - x0 - 20) / n)
        left = x0 + (x1 - x0 - n * cw) / 2
        label_h = a.cell_h + 4
        tw, th = (cw - 12) / 2, h - label_h
        for k, ff in enumerate(scene.key_frames):
            cx = left + k * cw
            quads.text(a, cx + 4, top, f"{ff.moment}  {ff.time_s:.2f} s", KEY_LABEL_RGBA)
            self.drawn_cells.append({"moment": ff.moment, "expert_frame": ff.expert_frame,
                                     "learner_frame": ff.learner_frame, "time_s": ff.time_s,
                                     "rect": [cx + 2, top, cw - 4, h],
                                     "expert_rect": [cx + 4, top + label_h, tw, th],
                                     "learner_rect": [cx + 8 + tw, top + label_h, tw, th]})
        return self.drawn_cells

    def _key_frames(self, size: tuple[int, int], scene: Scene, camera: OrbitCamera, cells: list[dict]) -> None:
        """Show the freeze frames: each moment's two mannequins, each fitted into its own
        thumbnail from the views' camera direction, drawn into a texture only when what they show
        changes and copied into their thumbnails every frame; adds the bodies' ``expert_bbox`` /
        ``learner_bbox`` to the cells."""
        thumbs = [(i, role, tuple(int(round(v)) for v in cell[f"{role}_rect"]))
                  for i, cell in enumerate(cells) for role in ("expert", "learner")]
        thumbs = [t for t in thumbs if t[2][2] >= 4 and t[2][3] >= 4]
        if not thumbs:
            return
        key = (id(scene.key_frames), tuple(thumbs), round(camera.yaw, 6), round(camera.pitch, 6),
               tuple((c["moment"], c["expert_frame"], c["learner_frame"]) for c in cells))
        if self._strip is None or self._strip[0] != key:
            self._draw_strip(key, thumbs, scene, camera)
        _, fbo, (x0, y1, w, h), _, boxes = self._strip
        for (i, role), box in boxes.items():
            cells[i][f"{role}_bbox"] = box
        ctx = self.ctx
        ctx.viewport, ctx.scissor = (0, 0, *size), None
        ctx.disable(MESH_STATE | moderngl.BLEND)
        rows = [(x, y, tw, th, (x - x0) / w, (y1 - y) / h, (x + tw - x0) / w, (y1 - y - th) / h, 1.0, 1.0, 1.0, 1.0)
                for _, _, (x, y, tw, th) in thumbs]
        data = np.asarray(rows, dtype=np.float32).tobytes()
        if len(data) > self.blit_inst.size:
            self.blit_inst.orphan(len(data))
        self.blit_inst.write(data)
        fbo.color_attachments[0].use(1)
        self.blit_prog["u_tex"].value = 1
        self.blit_prog["u_size"].value = (float(size[0]), float(size[1]))
        self.blit_vao.render(moderngl.TRIANGLES, instances=len(rows))

    def _draw_strip(self, key: tuple, thumbs: list, scene: Scene, camera: OrbitCamera) -> None:
        """Draw every thumbnail into the strip's texture (made or remade at the strip's size)."""
        ctx = self.ctx
        target = ctx.fbo
        x0, y0 = min(t[2][0] for t in thumbs), min(t[2][1] for t in thumbs)
        x1, y1 = max(t[2][0] + t[2][2] for t in thumbs), max(t[2][1] + t[2][3] for t in thumbs)
        w, h = x1 - x0, y1 - y0
        fbo = self._strip[1] if self._strip is not None and self._strip[1].size == (w, h) else None
        if fbo is None:
            if self._strip is not None:  # the framebuffer, its texture and its depth buffer
                old = self._strip[1]
                for part in (old, *old.color_attachments, old.depth_attachment):
                    part.release()
            fbo = ctx.framebuffer(color_attachments=[ctx.texture((w, h), 3)],
                                  depth_attachment=ctx.depth_renderbuffer((w, h)))
        fbo.use()
        boxes = {}
        for i, role, (x, y, tw, th) in thumbs:
            ff = scene.key_frames[i]
            body = ff.expert if role == "expert" else ff.learner
            ctx.viewport = ctx.scissor = (x - x0, y1 - y - th, tw, th)
            ctx.clear(*KEY_BACK_RGB, 1.0, depth=1.0)
            held = ff.implements.get(role)
            extra = held[1] if held is not None else np.zeros((0, 3))
            view, proj = thumbnail_camera(body, camera, tw / th, extra)
            ctx.enable(MESH_STATE)
            self._mesh_camera(view, proj)
            self.cylinders.draw(bone_instances(body))
            self.spheres.draw(sphere_instances(body))
            if held is not None:
                self._shaft(extra)
            boxes[(i, role)] = body_bbox(ViewInfo(role, (x, y, tw, th), view, proj, body), body)
        ctx.scissor = None
        ctx.disable(MESH_STATE)
        self._strip = (key, fbo, (x0, y1, w, h), thumbs, boxes)
        target.use()

    def _length_label(self, quads: QuadBatch, drawn: dict) -> None:
        """The longest difference arrow's length in whole cm, just beyond its tip (inside the
        learner view), in the arrows' green."""
        diffs = [a for a in drawn["arrows"] if a["role"] == "difference"]
        if not diffs:
            return
        a = max(diffs, key=lambda d: d["length_m"])
        text = f"{a['length_m'] * 100:.0f} cm"
        start, end = np.array(a["start"]), np.array(a["end"])
        d = end - start
        n = float(np.linalg.norm(d))
        d = d / n if n > 1e-6 else np.array([1.0, 0.0])
        tw, th = len(text) * self.atlas.cell_w * LABEL_SCALE, self.atlas.cell_h * LABEL_SCALE
        cx, cy = end + d * (10.0 + 0.5 * max(abs(d[0]) * tw, abs(d[1]) * th))
        vx, vy, vw, vh = self.views["learner"].viewport
        lx = float(np.clip(cx - tw / 2, vx + 2, vx + vw - tw - 2))
        ly = float(np.clip(cy - th / 2, vy + 2, vy + vh - th - 2))
        quads.rect(self.atlas, lx - 3, ly - 1, tw + 6, th + 2, LABEL_BACK_RGBA, kind="label")
        quads.text(self.atlas, lx, ly, text, tuple(LEARNER_ARROW_RGBA), LABEL_SCALE, kind="label")
        a["label"], a["label_rect"] = text, [lx, ly, tw, th]

    def cue_banner(self, size: tuple[int, int], state: ViewState, cue: str) -> tuple[tuple[float, ...], float, float]:
        """Where the cue goes: the band (x, y, w, h) across the top of the learner view, the
        text's left x (its top is 8 px into the band) and its scale."""
        x, y, vw, _ = self.viewports(size, state)["learner"]
        tx, scale = centred(self.atlas, cue, x, vw, CUE_SCALE)
        return (float(x), float(y + 4), float(vw), self.atlas.cell_h * scale + 16), tx, scale

    def indicator_at(self, size: tuple[int, int], state: ViewState, text: str) -> tuple[float, float]:
        """Top-left of the own-time indicator: right-aligned in the expert view, below the
        status lines and the notice."""
        x, y, vw, _ = self.viewports(size, state)["expert"]
        tw = len(text) * self.atlas.cell_w * INDICATOR_SCALE
        return max(x + 10.0, x + vw - tw - 10.0), y + 8.0 + 2 * (self.atlas.cell_h + 2) + 4

    def notice_at(self, size: tuple[int, int], info: HudInfo, lines: list[str]) -> tuple[float, float, float]:
        """(left x, top y, scale) of the notice: right-aligned beside the first status line, or
        below the status lines where it would overlap that one; shrunk to fit the width."""
        a, w = self.atlas, size[0]
        width = len(info.notice) * a.cell_w
        scale = min(1.0, (w - 20) / max(width, 1))
        beside = 10 + len(lines[0]) * a.cell_w + 20 + width * scale + 10 <= w
        return w - width * scale - 10, 8 + (0 if beside else len(lines) * (a.cell_h + 2)), scale

    def _hud(self, size: tuple[int, int], state: ViewState, info: HudInfo, quads: QuadBatch, scene: Scene | None,
             camera: OrbitCamera, drawn: dict) -> None:
        a = self.atlas
        w, h = size
        lh = a.cell_h + 2
        cue = scene.cue if scene is not None else ""
        lines = status_lines(info)
        for k, line in enumerate(lines):
            quads.text(a, 10, 8 + k * lh, line, WHITE)
        lvp = self.viewports(size, state)["learner"]
        if cue:  # between repetitions the cue replaces the per-joint directive
            band, tx, scale = self.cue_banner(size, state, cue)
            quads.rect(a, *band, CUE_BAND_RGBA)
            quads.text(a, tx, band[1] + 8, cue, CUE_RGBA, scale)
        elif info.directive:
            x, scale = centred(a, info.directive, lvp[0], lvp[2], 1.4)
            quads.text(a, x, lvp[1] + 10, info.directive, DIRECTIVE_RGBA, scale)
        if scene is not None and scene.angle_series is not None:
            below = max([r[1] + r[3] for t, r, k in quads.texts if k == "hud" and r[1] < lvp[1] + lvp[3] / 2
                         and r[0] < lvp[0] + lvp[2] and r[0] + r[2] > lvp[0]] + [lvp[1] + 4.0])
            if below + 6 + PLOT_H + 4 <= lvp[1] + MAX_BAND * lvp[3]:  # only where the bodies keep clear of it
                self._angle(quads, scene, lvp, below + 6, drawn)
        if info.expert_time:
            lag = info.expert_lag_s
            rgba = (WHITE if not math.isfinite(lag) or abs(lag) < ON_TIME_S
                    else BEHIND_RGBA if lag > 0 else AHEAD_RGBA)
            quads.text(a, *self.indicator_at(size, state, info.expert_time), info.expert_time, rgba, INDICATOR_SCALE)
        if info.connection:
            msg = info.connection
            scale = min(1.5, (w - 20) / max(len(msg) * a.cell_w, 1))
            tw = len(msg) * a.cell_w * scale
            by = (h - PANEL_H) / 2 - a.cell_h
            quads.rect(a, 0, by - 8, w, a.cell_h * scale + 16, (0.0, 0.0, 0.0, 0.65), kind="overlay")
            quads.text(a, max(10, (w - tw) / 2), by, msg, (1.0, 0.75, 0.3, 1.0), scale, kind="overlay")
        if info.notice:
            nx, ny, scale = self.notice_at(size, info, lines)
            quads.text(a, nx, ny, info.notice, NOTICE_RGBA, scale)
        panel = Panel(*size, layout=state.layout)
        self._panel(size, state, quads)
        if info.mode == "live":  # only a live view has an engine to ask
            buttons = [(label, panel.driver_buttons()[op], DRIVER_BUTTON_RGBA) for op, label in DRIVER_BUTTONS.items()]
            buttons.append((CAPTURE_LABEL, panel.capture_button(), CAPTURE_BUTTON_RGBA))
            for label, rect, rgba in buttons:
                self._button(quads, rect, label, rgba)
        for view, rect in panel.view_buttons().items():
            self._button(quads, rect, VIEW_BUTTONS[view], BUTTON_ON_RGBA if view == camera.view else BUTTON_OFF_RGBA)
        if info.mode != "live" and math.isfinite(info.duration_s) and info.duration_s > 0:
            self._timeline(panel, info, quads)
        self._labels(size, state, info, quads, scene, drawn)
        if state.show_help:
            bw = max(len(s) for s in HELP_LINES) * a.cell_w + 24
            bh = len(HELP_LINES) * lh + 16
            bx, by = (w - bw) / 2, max(4, (h - PANEL_H - bh) / 2)
            quads.rect(a, bx, by, bw, bh, (0.0, 0.0, 0.0, 0.8), kind="overlay")
            for k, line in enumerate(HELP_LINES):
                quads.text(a, bx + 12, by + 8 + k * lh, line, WHITE, kind="overlay")

    def _angle(self, quads: QuadBatch, scene: Scene, vp: Viewport, top: float, drawn: dict) -> None:
        """The joint-angle readout at ``top`` of the learner view: ``right knee 95°  expert 88°``
        and, beside it, the two angles over the repetition so far (white learner, amber expert)."""
        a = self.atlas
        series = scene.angle_series
        now = np.degrees(series[-1, 1:])
        if not np.isfinite(now).all():
            return
        label = ANGLES[scene.angle][0]
        text = f"{label} {now[0]:.0f}\u00b0  expert {now[1]:.0f}\u00b0"
        x = vp[0] + 10.0
        width = quads.text(a, x, top + (PLOT_H - a.cell_h) / 2, text, WHITE)
        px, pw = x + width + 12, min(PLOT_W, vp[0] + vp[2] - 10 - (x + width + 12))
        entry = {"joint": scene.angle, "label": label, "learner_deg": float(now[0]), "expert_deg": float(now[1])}
        if pw >= 40 and len(series) >= 2:
            quads.rect(a, px, top, pw, PLOT_H, PLOT_BACK_RGBA)
            t = series[:, 0] - series[0, 0]
            deg = np.degrees(series[:, 1:])
            lo, hi = np.nanmin(deg), np.nanmax(deg)
            lo, hi = (lo - 5, hi + 5) if hi - lo < 10 else (lo, hi)
            span = max(float(t[-1]), 1e-6)
            step = max(1, len(t) // int(pw / 2))  # about one sample per 2 px
            ts, shown = t[::step], deg[::step]
            for col, rgba in ((0, WHITE), (1, GHOST_PLOT_RGBA)):
                ok = np.isfinite(shown[:, col])
                quads.dots(a, px + 2 + (pw - 6) * ts[ok] / span,
                           top + 2 + (PLOT_H - 6) * (hi - shown[ok, col]) / (hi - lo), 2.0, rgba)
            entry["plot_rect"] = [px, top, pw, PLOT_H]
            entry["samples"] = len(t)
        drawn["angle"] = entry

    def _timeline(self, panel: Panel, info: HudInfo, quads: QuadBatch) -> None:
        """The scrub bar of a recording with its repetitions marked (a band from start to end,
        a tick at the start) and the play head."""
        a = self.atlas
        tx, ty, tw, th = panel.timeline_track()
        quads.rect(a, tx, ty, tw, th, (0.40, 0.42, 0.46, 0.9))
        frac = min(max(info.time_s / info.duration_s, 0.0), 1.0)
        quads.rect(a, tx, ty, tw * frac, th, (0.85, 0.85, 0.90, 0.9))
        for start, end, _score in info.rep_marks:
            f0 = min(max(start / info.duration_s, 0.0), 1.0)
            f1 = min(max(end / info.duration_s, 0.0), 1.0)
            quads.rect(a, tx + tw * f0, ty - 2, max(2.0, tw * (f1 - f0)), th + 4, REP_MARK_RGBA)
            quads.rect(a, tx + tw * f0 - 1, ty - 5, 2, th + 10, REP_TICK_RGBA)
        quads.rect(a, tx + tw * frac - 3, ty - 4, 6, th + 8, (1.0, 1.0, 1.0, 1.0))

    def _labels(self, size: tuple[int, int], state: ViewState, info: HudInfo, quads: QuadBatch,
                scene: Scene | None, drawn: dict) -> None:
        """Each view's title and its colour legend along its bottom edge (wrapping upwards where
        the view is narrow; above the live buttons in the learner view)."""
        a = self.atlas
        vps = self.viewports(size, state)
        panel = Panel(*size, layout=state.layout)
        view_left = min(r[0] for r in panel.view_buttons().values())
        live_top = min([r[1] for r in panel.driver_buttons().values()] + [panel.capture_button()[1]])
        for name, (x, y, vw, vh) in vps.items():
            row = y + vh - a.cell_h - 20
            if info.mode == "live" and name == "learner":  # above the live buttons
                row = min(row, live_top - a.cell_h - 6)
            right = (view_left - 10) if name == "expert" else x + vw - 10
            if name == "learner":
                # the green arrows' meaning in words: a green swatch would be one more green thing
                title, items = "LEARNER", [(None, "green: move this way"), (GHOST_RGBA, "expert ghost"),
                                           (np.append(FAST_RGB, 1.0), "too fast"), (np.append(SLOW_RGB, 1.0), "too slow")]
            else:
                title = "EXPERT, own time" if state.expert_time == "own" else "EXPERT"
                items = [(EXPERT_ARROW_RGBA, "its motion")]
                if scene is not None and scene.expert_path is not None:
                    items.append((PATH_RGBA, f"path: {pretty_name(scene.path_name)}"))
            rows = self._flow(title, items, x + 10, right, x + vw - 10)
            for k, entries in enumerate(rows):             # the first row on the view's bottom line, the rest above
                ry = row - k * (a.cell_h + 6)
                for cx, rgba, text in entries:
                    if text == title:
                        quads.text(a, cx, ry, text, TITLE_RGBA)
                        continue
                    ty = ry + a.cell_h * (1 - LEGEND_SCALE) / 2
                    if rgba is None:
                        quads.text(a, cx, ty, text, LEGEND_TEXT_RGBA, LEGEND_SCALE)
                        continue
                    sy = ry + (a.cell_h - SWATCH) / 2
                    quads.rect(a, cx, sy, SWATCH, SWATCH, tuple(np.clip(np.append(rgba[:3], 1.0), 0, 1)))
                    quads.text(a, cx + SWATCH + 6, ty, text, LEGEND_TEXT_RGBA, LEGEND_SCALE)
                    drawn["legend"].append({"panel": name, "label": text, "rgba": [float(c) for c in rgba[:3]],
                                            "rect": [cx, sy, SWATCH, SWATCH]})

    def _flow(self, title: str, items: list, left: float, first_right: float, right: float) -> list[list[tuple]]:
        """The title and legend items laid out in rows from ``left``, the first row up to
        ``first_right`` (it shares its line with the view buttons), the others up to ``right``:
        each row a list of (x, rgba or None, text)."""
        cw = self.atlas.cell_w
        rows: list[list[tuple]] = [[(left, None, title)]]
        cx, limit = left + len(title) * cw + 16, first_right
        for rgba, text in items:
            need = (0.0 if rgba is None else SWATCH + 6) + len(text) * cw * LEGEND_SCALE
            if cx + need > limit and cx > left:
                rows.append([])
                cx, limit = left, right
            rows[-1].append((cx, rgba, text))
            cx += need + 14
        return rows

    def _button(self, quads: QuadBatch, rect: tuple[float, float, float, float], label: str,
                rgba: tuple[float, ...], kind: str = "hud") -> None:
        """A flat button with its label centred."""
        a = self.atlas
        x, y, bw, bh = rect
        quads.rect(a, x, y, bw, bh, rgba, kind=kind)
        quads.text(a, x + (bw - len(label) * a.cell_w) / 2, y + (bh - a.cell_h) / 2, label, WHITE, kind=kind)

    def _panel(self, size: tuple[int, int], state: ViewState, quads: QuadBatch) -> None:
        a = self.atlas
        panel = Panel(*size, layout=state.layout)
        quads.rect(a, *panel.area, (0.16, 0.17, 0.20, 1.0), kind="panel")
        for level, rect in panel.level_buttons().items():
            self._button(quads, rect, level, BUTTON_ON_RGBA if level == state.level else BUTTON_OFF_RGBA, "panel")
        tx, ty, tw, th = panel.slider_track()
        quads.text(a, tx - len(SENSITIVITY_LABEL) * a.cell_w - 10, ty + th / 2 - a.cell_h / 2, SENSITIVITY_LABEL,
                   (0.8, 0.8, 0.8, 1.0), kind="panel")
        quads.rect(a, tx, ty, tw, th, (0.40, 0.42, 0.46, 1.0), kind="panel")
        kx = panel.knob_x(state.sensitivity)
        quads.rect(a, tx, ty, kx - tx, th, (0.10, 0.90, 0.25, 1.0), kind="panel")
        quads.rect(a, kx - 5, ty - 8, 10, th + 16, (0.92, 0.92, 0.92, 1.0), kind="panel")
        value = f"{state.sensitivity * 100:.0f} cm" if math.isfinite(state.sensitivity) else "-"
        value_end = tx + tw + 14 + quads.text(a, tx + tw + 14, ty + th / 2 - a.cell_h / 2, f"{value}  (? help)", WHITE,
                                              kind="panel")
        bx, by, bw, bh = panel.expert_time_button()
        self._button(quads, (bx, by, bw, bh), EXPERT_TIME_LABELS[state.expert_time],
                     BUTTON_ON_RGBA if state.expert_time == "own" else BUTTON_OFF_RGBA, "panel")
        caption_x = bx - 8 - len(EXPERT_TIME_CAPTION) * a.cell_w
        if caption_x > value_end + 8:  # a narrow window keeps the button, drops its caption
            quads.text(a, caption_x, by + (bh - a.cell_h) / 2, EXPERT_TIME_CAPTION, (0.8, 0.8, 0.8, 1.0), kind="panel")


def body_bbox(info: ViewInfo, body: Body) -> list[float] | None:
    """[x0, y0, x1, y1] window pixels around a body as drawn by ``info``'s camera: every joint
    sphere and bone end, each widened by its radius along the camera's right and up axes.  Those
    axes keep a point's depth, so a radius r at clip w spans r * proj[0, 0] / w (across) and
    r * proj[1, 1] / w (up) of the view's half size: one projection of the centres, exact."""
    centres = np.vstack([body.centres, body.bone_a, body.bone_b])
    radii = np.concatenate([body.radii, body.bone_radii, body.bone_radii])
    m = info.proj @ info.view
    hom = centres @ m[:, :3].T + m[:, 3]
    w = hom[:, 3]
    seen = np.isfinite(hom).all(axis=1) & (w > 1e-9)  # known, and in front of the camera
    if not seen.any():
        return None
    hom, w, r = hom[seen], w[seen], radii[seen]
    x0, y0, vw, vh = info.viewport
    px, py = x0 + (hom[:, 0] / w + 1.0) * 0.5 * vw, y0 + (1.0 - hom[:, 1] / w) * 0.5 * vh
    dx, dy = r * info.proj[0, 0] * 0.5 * vw / w, r * info.proj[1, 1] * 0.5 * vh / w
    return [float((px - dx).min()), float((py - dy).min()), float((px + dx).max()), float((py + dy).max())]


def thumbnail_camera(body: Body, camera: OrbitCamera, aspect: float,
                     extra: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(view, projection) that shows the whole of ``body`` (and the ``extra`` points, a held
    implement's ends) from ``camera``'s direction in a viewport of ``aspect``: centred on its box
    across the view, from where its nearest point still fits (with the :data:`KEY_MARGIN`)."""
    right, up, toward = camera.basis()
    more = np.zeros((0, 3)) if extra is None else np.asarray(extra, dtype=np.float64).reshape(-1, 3)
    pts = np.vstack([body.centres, body.bone_a, body.bone_b, more])
    rad = np.concatenate([body.radii, body.bone_radii, body.bone_radii, np.full(len(more), SHAFT_RADIUS_IMPLEMENT)])
    ok = np.isfinite(pts).all(axis=1)
    pts, rad = pts[ok], rad[ok]
    if not len(pts):
        return camera.matrices(aspect)
    cr, cu, cf = pts @ right, pts @ up, pts @ toward
    r0, r1, u0, u1 = (cr - rad).min(), (cr + rad).max(), (cu - rad).min(), (cu + rad).max()
    centre = pts.mean(axis=0)
    centre = centre + ((r0 + r1) / 2 - centre @ right) * right + ((u0 + u1) / 2 - centre @ up) * up
    near = float((cf + rad).max() - centre @ toward)
    tan_h = math.tan(camera.fov_y / 2.0)
    dist = KEY_MARGIN * max((u1 - u0) / 2 / tan_h, (r1 - r0) / 2 / (tan_h * aspect)) + near
    return camera.matrices(aspect, centre, max(dist, 0.3))
