"""HUD text: a Pillow-rendered glyph atlas and the lines the viewer shows.

Text is drawn as instanced textured quads from one atlas texture (printable ASCII plus a solid
cell used for flat rectangles such as the slider), so the whole HUD costs one draw call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw, ImageFont

FIRST, LAST = 32, 126
SOLID = LAST + 1  # atlas cell filled white, for rectangles

_FONT_CANDIDATES = ("DejaVuSansMono.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSansMono.ttf",
                    "LiberationMono-Regular.ttf", "Courier New.ttf")


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    for name in _FONT_CANDIDATES:
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    return ImageFont.load_default(size)


@dataclass
class GlyphAtlas:
    """A (rows x 16) grid of equal cells; ``image`` is an 8-bit coverage map.  Cells sit
    ``PAD`` pixels apart so that linear filtering of scaled text never bleeds in a neighbour."""

    image: np.ndarray
    cell_w: int
    cell_h: int
    cols: int = 16
    PAD = 2

    @classmethod
    def build(cls, size: int = 15) -> "GlyphAtlas":
        font = _font(size)
        box = font.getbbox("M")
        cell_w = max(1, int(math.ceil(font.getlength("M"))))
        cell_h = max(1, int(box[3] + size * 0.35))
        n = SOLID - FIRST + 1
        cols = 16
        rows = (n + cols - 1) // cols
        pw, ph = cell_w + cls.PAD, cell_h + cls.PAD
        img = Image.new("L", (cols * pw, rows * ph), 0)
        draw = ImageDraw.Draw(img)
        for code in range(FIRST, LAST + 1):
            k = code - FIRST
            draw.text(((k % cols) * pw, (k // cols) * ph), chr(code), fill=255, font=font)
        k = SOLID - FIRST
        draw.rectangle([(k % cols) * pw, (k // cols) * ph,
                        (k % cols) * pw + cell_w - 1, (k // cols) * ph + cell_h - 1], fill=255)
        return cls(np.asarray(img, dtype=np.uint8), cell_w, cell_h, cols)

    def uv(self, code: int) -> tuple[float, float, float, float]:
        """(u0, v0, u1, v1) of a character cell, v measured from the image top."""
        k = (code if FIRST <= code <= SOLID else ord("?")) - FIRST
        h, w = self.image.shape
        pw, ph = self.cell_w + self.PAD, self.cell_h + self.PAD
        u0, v0 = (k % self.cols) * pw / w, (k // self.cols) * ph / h
        return u0, v0, u0 + self.cell_w / w, v0 + self.cell_h / h


@dataclass
class QuadBatch:
    """Overlay quads in window pixels: rect (x, y, w, h), atlas uv rect, RGBA."""

    rows: list[tuple[float, ...]] = field(default_factory=list)

    def rect(self, atlas: GlyphAtlas, x: float, y: float, w: float, h: float, rgba: tuple[float, ...]) -> None:
        u0, v0, u1, v1 = atlas.uv(SOLID)
        du, dv = (u1 - u0) * 0.25, (v1 - v0) * 0.25  # sample the cell's interior only
        self.rows.append((x, y, w, h, u0 + du, v0 + dv, u1 - du, v1 - dv, *rgba))

    def text(self, atlas: GlyphAtlas, x: float, y: float, text: str, rgba: tuple[float, ...], scale: float = 1.0) -> float:
        """Add a line of text with its top-left at (x, y); returns its width in pixels."""
        cw, ch = atlas.cell_w * scale, atlas.cell_h * scale
        for k, c in enumerate(text):
            if c != " ":
                self.rows.append((x + k * cw, y, cw, ch, *atlas.uv(ord(c)), *rgba))
        return len(text) * cw

    def array(self) -> np.ndarray:
        return np.asarray(self.rows, dtype=np.float32).reshape(-1, 12)


@dataclass
class HudInfo:
    """Numbers and states the HUD shows (filled by the source and the window loop)."""

    connection: str = ""           # e.g. "waiting for data", "engine not running"; "" when live and fine
    directive: str = ""
    rep_id: int = -1
    score: float = float("nan")
    fps: float = float("nan")
    latency_ms: float = float("nan")
    dropped: int = 0               # frames lost or dropped upstream (engine status: lost + dropped; dropped includes late)
    skipped: int = 0               # feedback frames never shown because a newer one arrived (CONFLATE)
    time_s: float = float("nan")
    duration_s: float = float("nan")
    paused: bool = False
    speed: float = 1.0
    mode: str = "live"
    notice: str = ""
    last_rep: tuple[int, float] | None = None  # (rep id, score) of the last finished repetition
    expert_time: str = ""          # the own-time indicator, e.g. "own time: learner 0.3 s behind"; "" when aligned
    expert_lag_s: float = float("nan")  # the learner's lag behind the expert's own clock (s, < 0: ahead)


def _fmt(x: float, spec: str, none: str = "-") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else none


def status_lines(info: HudInfo) -> list[str]:
    """The top-left status block, one string per line."""
    rep = f"rep {info.rep_id}" if info.rep_id >= 0 else "rep -"
    last = f"   last rep {info.last_rep[0]}: {_fmt(info.last_rep[1], '.1f')}" if info.last_rep else ""
    lines = [f"{rep}   score {_fmt(info.score, '.2f')}{last}   fps {_fmt(info.fps, '.0f')}   "
             f"latency {_fmt(info.latency_ms, '.1f')} ms   dropped {info.dropped}"
             + (f"   skipped {info.skipped}" if info.skipped else "")]
    if info.mode != "live":
        t = f"{_fmt(info.time_s, '.2f')} / {_fmt(info.duration_s, '.2f')} s"
        lines.append(f"{info.mode}  {t}  x{info.speed:g}{'  PAUSED' if info.paused else ''}")
    elif info.paused:
        lines.append("PAUSED (live data keeps arriving)")
    return lines


HELP_LINES = (
    "keys",
    "  left drag   orbit          wheel    zoom",
    "  click joint toggle its arrow",
    "  L           aggregation level (joint / segment / limb)",
    "  [ / ]       sensitivity down / up (or drag the slider)",
    "  space       pause          R        reset view",
    "  F           follow on/off  V        stacked / side by side",
    "  G           ghost on/off   S        screenshot",
    "  E           expert in its own time / aligned",
    "  H           reset heading  C        recalibrate (live, inertial)",
    "  , / .       step back / forward (recorded)",
    "  - / =       slower / faster (recorded)",
    "  ?           this help      Esc      quit",
)


def centred(atlas: GlyphAtlas, text: str, x0: float, width: float, max_scale: float) -> tuple[float, float]:
    """(left x, scale) of one line of ``text`` centred in ``width`` pixels from ``x0``: as large
    as ``max_scale`` allows while it still fits with a 10 px margin each side."""
    scale = min(max_scale, (width - 20) / max(len(text) * atlas.cell_w, 1))
    return x0 + max(10.0, (width - len(text) * atlas.cell_w * scale) / 2), scale
