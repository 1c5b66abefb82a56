"""HUD text: a Pillow-rendered glyph atlas and the lines the viewer shows.

Text is drawn as instanced textured quads from one atlas texture (printable ASCII plus a solid
cell used for flat rectangles such as the slider), so the whole HUD costs one draw call.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw, ImageFont

FIRST, LAST = 32, 126
#: Characters beyond printable ASCII the HUD uses (the en dash of a score not yet known, degrees).
EXTRA = "\u2013\u00b0"
SOLID = LAST + 1 + len(EXTRA)  # atlas cell filled white, for rectangles (a code no text uses)
#: A score is shown once its repetition has covered this much of the expert (Feedback.progress).
MIN_SCORE_PROGRESS = 0.1
#: How many finished repetitions' scores the HUD lists.
LAST_SCORES = 5

_FONT_CANDIDATES = ("DejaVuSansMono.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSansMono.ttf",
                    "LiberationMono-Regular.ttf", "Courier New.ttf")


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    for name in _FONT_CANDIDATES:
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    return ImageFont.load_default(size)


#: The HUD font's size in pixels.
FONT_PX = 15


@functools.cache
def cell_width(size: int = FONT_PX) -> int:
    """Pixel width of one character of the HUD's monospaced font at ``size``: what every piece of
    text is laid out with (the controls size their buttons by it, the atlas cuts its cells by it)."""
    return max(1, int(math.ceil(_font(size).getlength("M"))))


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
    def build(cls, size: int = FONT_PX) -> "GlyphAtlas":
        font = _font(size)
        box = font.getbbox("M")
        cell_w = cell_width(size)
        cell_h = max(1, int(box[3] + size * 0.35))
        n = SOLID - FIRST + 1
        cols = 16
        rows = (n + cols - 1) // cols
        pw, ph = cell_w + cls.PAD, cell_h + cls.PAD
        img = Image.new("L", (cols * pw, rows * ph), 0)
        draw = ImageDraw.Draw(img)
        for k, ch in enumerate([chr(c) for c in range(FIRST, LAST + 1)] + list(EXTRA)):
            draw.text(((k % cols) * pw, (k // cols) * ph), ch, fill=255, font=font)
        k = SOLID - FIRST
        draw.rectangle([(k % cols) * pw, (k // cols) * ph,
                        (k % cols) * pw + cell_w - 1, (k // cols) * ph + cell_h - 1], fill=255)
        return cls(np.asarray(img, dtype=np.uint8), cell_w, cell_h, cols)

    def __post_init__(self) -> None:
        # every cell's uv once: the HUD looks up hundreds of characters per frame
        self._uv = {code: self._cell_uv(code) for code in [*range(FIRST, SOLID + 1), *map(ord, EXTRA)]}

    def uv(self, code: int) -> tuple[float, float, float, float]:
        """(u0, v0, u1, v1) of a character cell, v measured from the image top."""
        found = self._uv.get(code)
        return found if found is not None else self._cell_uv(code)

    def _cell_uv(self, code: int) -> tuple[float, float, float, float]:
        if FIRST <= code <= LAST or code == SOLID:
            k = code - FIRST
        else:
            k = LAST + 1 - FIRST + EXTRA.index(chr(code)) if chr(code) in EXTRA else ord("?") - FIRST
        h, w = self.image.shape
        pw, ph = self.cell_w + self.PAD, self.cell_h + self.PAD
        u0, v0 = (k % self.cols) * pw / w, (k // self.cols) * ph / h
        return u0, v0, u0 + self.cell_w / w, v0 + self.cell_h / h


#: What an overlay item is, for the layout: ``hud`` text and boxes the bodies keep clear of,
#: ``overlay`` (the help box, the no-data banner: drawn over everything on purpose), ``panel``
#: (the control panel below the views) and ``label`` (an arrow's length, at its tip).
KINDS = ("hud", "overlay", "panel", "label")


@dataclass
class QuadBatch:
    """Overlay quads in window pixels: rect (x, y, w, h), atlas uv rect, RGBA.  ``texts`` and
    ``boxes`` keep every line of text and every flat rectangle added, (text, rect, kind) and
    (rect, kind), for the layout and the scene description."""

    rows: list[tuple[float, ...]] = field(default_factory=list)
    texts: list[tuple[str, tuple[float, float, float, float], str]] = field(default_factory=list)
    boxes: list[tuple[tuple[float, float, float, float], str]] = field(default_factory=list)

    def rect(self, atlas: GlyphAtlas, x: float, y: float, w: float, h: float, rgba: tuple[float, ...],
             kind: str = "hud") -> None:
        u0, v0, u1, v1 = atlas.uv(SOLID)
        du, dv = (u1 - u0) * 0.25, (v1 - v0) * 0.25  # sample the cell's interior only
        self.rows.append((x, y, w, h, u0 + du, v0 + dv, u1 - du, v1 - dv, *rgba))
        self.boxes.append(((float(x), float(y), float(w), float(h)), kind))

    def text(self, atlas: GlyphAtlas, x: float, y: float, text: str, rgba: tuple[float, ...], scale: float = 1.0,
             kind: str = "hud") -> float:
        """Add a line of text with its top-left at (x, y); returns its width in pixels."""
        cw, ch = atlas.cell_w * scale, atlas.cell_h * scale
        uv = atlas.uv
        self.rows.extend((x + k * cw, y, cw, ch, *uv(ord(c)), *rgba) for k, c in enumerate(text) if c != " ")
        self.texts.append((text, (float(x), float(y), len(text) * cw, ch), kind))
        return len(text) * cw

    def dots(self, atlas: GlyphAtlas, x: np.ndarray, y: np.ndarray, size: float, rgba: tuple[float, ...]) -> None:
        """Add small squares with their top-left corners at (``x``, ``y``) (arrays of pixels), as
        the points of a plot: drawn, but not layout items (the plot's own box is one)."""
        u0, v0, u1, v1 = atlas.uv(SOLID)
        du, dv = (u1 - u0) * 0.25, (v1 - v0) * 0.25
        fixed = (size, size, u0 + du, v0 + dv, u1 - du, v1 - dv, *rgba)
        self.rows.extend((float(px), float(py), *fixed) for px, py in zip(x, y))

    def items(self, kinds: tuple[str, ...] = ("hud",)) -> list[tuple[float, float, float, float]]:
        """The rects of every text and box of ``kinds``."""
        return [r for _, r, k in self.texts if k in kinds] + [r for r, k in self.boxes if k in kinds]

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
    rep_scores: list[tuple[int, float]] = field(default_factory=list)  # finished repetitions, oldest first
    progress: float = float("nan")  # how much of the expert the shown repetition has covered (0..1)
    #: Recorded sources: (start, end, score) of each repetition, seconds from the recording's start.
    rep_marks: list[tuple[float, float, float]] = field(default_factory=list)
    expert_time: str = ""          # the own-time indicator, e.g. "own time: learner 0.3 s behind"; "" when aligned
    expert_lag_s: float = float("nan")  # the learner's lag behind the expert's own clock (s, < 0: ahead)


def _fmt(x: float, spec: str, none: str = "-") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else none


DASH = "\u2013"


def score_text(info: HudInfo) -> str:
    """The running score as a whole number, or an en dash while no repetition is under way or it
    has covered less than :data:`MIN_SCORE_PROGRESS` of the expert (too few frames to mean much)."""
    early = math.isfinite(info.progress) and info.progress < MIN_SCORE_PROGRESS
    return DASH if info.rep_id < 0 or early else _fmt(info.score, ".0f", DASH)


def last_scores(info: HudInfo) -> list[tuple[int, float]]:
    """The finished repetitions to list (at most :data:`LAST_SCORES`, oldest first)."""
    done = list(info.rep_scores) or ([info.last_rep] if info.last_rep else [])
    return done[-LAST_SCORES:]


def status_lines(info: HudInfo) -> list[str]:
    """The top-left status block, one string per line: repetition, score and the last
    repetitions' scores; then, only live (a recording has none of its own), fps (once measured),
    latency and drops on a line of their own, so the block fits a side-by-side view."""
    rep = f"rep {info.rep_id}" if info.rep_id >= 0 else f"rep {DASH}"
    done = last_scores(info)
    last = ("   last " + " ".join(f"{_fmt(s, '.0f', DASH)}" for _, s in done)) if done else ""
    lines = [f"{rep}   score {score_text(info)}{last}"]
    if info.mode == "live":
        fps = f"fps {info.fps:.0f}   " if math.isfinite(info.fps) else ""
        lines.append(f"{fps}latency {_fmt(info.latency_ms, '.1f', DASH)} ms   dropped {info.dropped}"
                     + (f"   skipped {info.skipped}" if info.skipped else ""))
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
    "  F           fit to panel   V        side by side / stacked",
    "  0 1 2 3     view: auto (plane of motion) / front / side / top",
    "  G           ghost on/off   S        screenshot",
    "  E           expert in its own time / aligned",
    "  K           key moments as freeze frames (recorded)",
    "  A           joint angle read out: knee, hip, elbow, trunk / the arrows'",
    "  H           reset heading  C        recalibrate (live, inertial)",
    "  X           capture the last repetition as an expert (live)",
    "  , / .       step back / forward (recorded)",
    "  - / =       slower / faster (recorded)",
    "  ?           this help      Esc      quit",
)


def centred(atlas: GlyphAtlas, text: str, x0: float, width: float, max_scale: float) -> tuple[float, float]:
    """(left x, scale) of one line of ``text`` centred in ``width`` pixels from ``x0``: as large
    as ``max_scale`` allows while it still fits with a 10 px margin each side."""
    scale = min(max_scale, (width - 20) / max(len(text) * atlas.cell_w, 1))
    return x0 + max(10.0, (width - len(text) * atlas.cell_w * scale) / 2), scale
