"""The one renderer used by the window and by headless snapshots.

It draws into whatever framebuffer is bound (the window's, or an offscreen one): two views
(expert, learner) that share one orbit camera, each with a floor grid and a shaded mannequin;
the learner view adds the translucent expert ghost; arrows go last with the depth test off so
the body never hides them; then the HUD (with the between-repetitions cue as a banner over the
learner view, and the own-time indicator in the expert view) and the control panel.  Each primitive type (spheres,
capsule bodies, arrow shafts, arrow heads, HUD quads) is one instanced draw call per view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import moderngl
import numpy as np

from .camera import OrbitCamera, Viewport, pick_sphere, pixel_ray, project
from .controls import DRIVER_BUTTONS, EXPERT_TIME_CAPTION, EXPERT_TIME_LABELS, PANEL_H, Panel
from .geometry import cone_mesh, cylinder_mesh, grid_lines, sphere_mesh
from .hud import HELP_LINES, GlyphAtlas, HudInfo, QuadBatch, centred, status_lines
from .owntime import ON_TIME_S
from .scene import EXPERT_ARROW_RGBA, LEARNER_ARROW_RGBA, Arrow3D, Body, Scene, ViewState

BACKGROUND = {"expert": (0.13, 0.14, 0.17), "learner": (0.10, 0.12, 0.14)}
GRID_RGBA = (0.35, 0.37, 0.40, 1.0)
SHAFT_RADIUS = 0.022
HEAD_RADIUS = 0.055
HEAD_LENGTH = 0.09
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

    # -- layout -------------------------------------------------------------------------
    @staticmethod
    def viewports(size: tuple[int, int], state: ViewState) -> dict[str, Viewport]:
        """Expert above learner (or left of it), both above the control panel."""
        w, h = size
        usable = max(2, h - PANEL_H)
        if state.layout == "side":
            return {"expert": (0, 0, w // 2, usable), "learner": (w // 2, 0, w - w // 2, usable)}
        return {"expert": (0, 0, w, usable // 2), "learner": (0, usable // 2, w, usable - usable // 2)}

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

    # -- drawing ------------------------------------------------------------------------
    def render(self, size: tuple[int, int], scene: Scene | None, state: ViewState, camera: OrbitCamera,
               info: HudInfo) -> None:
        ctx = self.ctx
        w, h = size
        ctx.enable_only(moderngl.NOTHING)
        ctx.scissor = None
        ctx.viewport = (0, 0, w, h)
        quads = QuadBatch()  # no full-window clear: the views and the opaque panel cover it all
        self.views = {}
        for name, vp in self.viewports(size, state).items():
            body = None if scene is None else (scene.expert if name == "expert" else scene.learner)
            self._render_view(name, vp, size, scene, body, state, camera, quads)
        self._hud(size, state, info, quads, scene.cue if scene is not None else "")
        ctx.scissor = None
        ctx.viewport = (0, 0, w, h)
        ctx.disable(moderngl.DEPTH_TEST)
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

    def _render_view(self, name: str, vp: Viewport, size: tuple[int, int], scene: Scene | None,
                     body: Body | None, state: ViewState, camera: OrbitCamera, quads: QuadBatch) -> None:
        ctx = self.ctx
        x, y, vw, vh = vp
        gl_vp = (x, size[1] - y - vh, vw, vh)
        ctx.viewport = gl_vp
        ctx.scissor = gl_vp
        ctx.clear(*BACKGROUND[name], 1.0, depth=1.0)
        target = body.centroid() if (body is not None and camera.follow) else None
        if target is not None:
            target = np.array([target[0], max(target[1], 0.8), target[2]])
        view, proj = camera.matrices(vw / max(vh, 1), target)
        self.views[name] = ViewInfo(name, vp, view, proj, body)
        vp_mat = (proj @ view).T.astype("f4").tobytes()  # column-major for GLSL
        ctx.enable(moderngl.DEPTH_TEST)
        self.line_prog["u_vp"].write(vp_mat)
        self.line_prog["u_color"].value = GRID_RGBA
        self.grid_vao.render(moderngl.LINES)
        self.mesh_prog["u_vp"].write(vp_mat)
        light = np.array([0.4, 0.8, 0.45]) @ view[:3, :3]  # a headlight-ish key light, fixed to the camera
        self.mesh_prog["u_light"].value = tuple(light / np.linalg.norm(light))
        self.mesh_prog["u_ambient"].value = 0.45
        if name == "learner":
            label = "LEARNER  (ghost: expert, green: move this way)"
        else:
            label = "EXPERT, own time  (red: its movement)" if state.expert_time == "own" else "EXPERT  (red: its movement)"
        quads.text(self.atlas, x + 10, y + vh - self.atlas.cell_h - 20, label, (0.75, 0.78, 0.82, 1.0))
        if scene is None or body is None:
            return
        self.cylinders.draw(bone_instances(body))
        self.spheres.draw(sphere_instances(body))
        if name == "learner" and state.show_ghost:
            ctx.enable(moderngl.BLEND)
            ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
            ctx.depth_mask = False
            self.cylinders.draw(bone_instances(scene.ghost))
            self.spheres.draw(sphere_instances(scene.ghost))
            ctx.depth_mask = True
            ctx.disable(moderngl.BLEND)
        arrows, rgba = ((scene.expert_arrows, EXPERT_ARROW_RGBA) if name == "expert"
                        else (scene.learner_arrows, LEARNER_ARROW_RGBA))
        ctx.disable(moderngl.DEPTH_TEST)  # arrows are never hidden behind the body
        self.mesh_prog["u_ambient"].value = 0.6
        shafts, heads = arrow_instances(arrows, rgba)
        self.cylinders.draw(shafts)
        self.cones.draw(heads)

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

    def _hud(self, size: tuple[int, int], state: ViewState, info: HudInfo, quads: QuadBatch, cue: str) -> None:
        a = self.atlas
        w, h = size
        lh = a.cell_h + 2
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
            quads.rect(a, 0, by - 8, w, a.cell_h * scale + 16, (0.0, 0.0, 0.0, 0.65))
            quads.text(a, max(10, (w - tw) / 2), by, msg, (1.0, 0.75, 0.3, 1.0), scale)
        if info.notice:
            nx, ny, scale = self.notice_at(size, info, lines)
            quads.text(a, nx, ny, info.notice, NOTICE_RGBA, scale)
        self._panel(size, state, quads)
        if info.mode == "live":  # only a live view has an engine to ask
            for op, (x, y, bw, bh) in Panel(*size).driver_buttons().items():
                quads.rect(a, x, y, bw, bh, DRIVER_BUTTON_RGBA)
                label = DRIVER_BUTTONS[op]
                quads.text(a, x + (bw - len(label) * a.cell_w) / 2, y + (bh - a.cell_h) / 2, label, WHITE)
        if info.mode != "live" and math.isfinite(info.duration_s) and info.duration_s > 0:
            tx, ty, tw, th = Panel(*size).timeline_track()
            quads.rect(a, tx, ty, tw, th, (0.40, 0.42, 0.46, 0.9))
            frac = min(max(info.time_s / info.duration_s, 0.0), 1.0)
            quads.rect(a, tx, ty, tw * frac, th, (0.85, 0.85, 0.90, 0.9))
            quads.rect(a, tx + tw * frac - 3, ty - 4, 6, th + 8, (1.0, 1.0, 1.0, 1.0))
        if state.show_help:
            bw = max(len(s) for s in HELP_LINES) * a.cell_w + 24
            bh = len(HELP_LINES) * lh + 16
            bx, by = (w - bw) / 2, max(4, (h - PANEL_H - bh) / 2)
            quads.rect(a, bx, by, bw, bh, (0.0, 0.0, 0.0, 0.8))
            for k, line in enumerate(HELP_LINES):
                quads.text(a, bx + 12, by + 8 + k * lh, line, WHITE)

    def _panel(self, size: tuple[int, int], state: ViewState, quads: QuadBatch) -> None:
        a = self.atlas
        panel = Panel(*size)
        quads.rect(a, *panel.area, (0.16, 0.17, 0.20, 1.0))
        for level, (x, y, bw, bh) in panel.level_buttons().items():
            on = level == state.level
            quads.rect(a, x, y, bw, bh, (0.25, 0.55, 0.85, 1.0) if on else (0.28, 0.29, 0.33, 1.0))
            quads.text(a, x + (bw - len(level) * a.cell_w) / 2, y + (bh - a.cell_h) / 2, level, WHITE)
        tx, ty, tw, th = panel.slider_track()
        quads.text(a, tx - 11 * a.cell_w - 10, ty + th / 2 - a.cell_h / 2, "sensitivity", (0.8, 0.8, 0.8, 1.0))
        quads.rect(a, tx, ty, tw, th, (0.40, 0.42, 0.46, 1.0))
        kx = panel.knob_x(state.sensitivity)
        quads.rect(a, tx, ty, kx - tx, th, (0.10, 0.90, 0.25, 1.0))
        quads.rect(a, kx - 5, ty - 8, 10, th + 16, (0.92, 0.92, 0.92, 1.0))
        value = f"{state.sensitivity * 100:.0f} cm" if math.isfinite(state.sensitivity) else "-"
        value_end = tx + tw + 14 + quads.text(a, tx + tw + 14, ty + th / 2 - a.cell_h / 2, f"{value}  (? help)", WHITE)
        bx, by, bw, bh = panel.expert_time_button()
        on = state.expert_time == "own"
        quads.rect(a, bx, by, bw, bh, (0.25, 0.55, 0.85, 1.0) if on else (0.28, 0.29, 0.33, 1.0))
        label = EXPERT_TIME_LABELS[state.expert_time]
        quads.text(a, bx + (bw - len(label) * a.cell_w) / 2, by + (bh - a.cell_h) / 2, label, WHITE)
        caption_x = bx - 8 - len(EXPERT_TIME_CAPTION) * a.cell_w
        if caption_x > value_end + 8:  # a narrow window keeps the button, drops its caption
            quads.text(a, caption_x, by + (bh - a.cell_h) / 2, EXPERT_TIME_CAPTION, (0.8, 0.8, 0.8, 1.0))
