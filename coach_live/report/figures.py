"""The report's pictures: per-joint error and the timing strip (matplotlib), key frames (the viewer).

The timing strip colours each joint over time exactly as the viewer colours the learner's
mannequin (:func:`coach_live.viewer.scene.timing_colours`: body colour blended toward red when
too fast, blue when too slow, stronger the further the tempo is off; never blue for a joint
the viewer sees waiting, still after the expert has finished: the rows' ``not_slow``).  Key frames are drawn by
the headless viewer (:class:`~coach_live.viewer.headless.OffscreenViewer`) from the recorded
feedback, at the engine's level and sensitivity in force: the expert's view and the learner's
with the expert's ghost and the green arrows, as the viewer lays them out.  Figures use matplotlib's object API (no pyplot state).
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from ..model import Feedback
from ..viewer.headless import OffscreenViewer
from ..viewer.hud import HudInfo
from ..viewer.scene import timing_colours
from .measures import RepMeasures, rep_label
from .session_data import FeedbackRows

#: Plots: size (inches) and resolution; modest, so a long session's report stays small.
PLOT_SIZE_IN = (10.0, 5.2)
PLOT_DPI = 80
#: Key frames: the viewer's framebuffer size (pixels) and multisampling.
KEY_FRAME_SIZE = (800, 450)
KEY_FRAME_SAMPLES = 4
WORST_LINE = "#202020"
#: Colours of the pictures' PNG palette.
PALETTE_COLOURS = 256
#: The per-joint error plot: every joint thin and grey, the ones with the largest peaks in colour.
HIGHLIGHTED = 3
OTHER_JOINTS = "#b8bcc4"
HIGHLIGHT_COLOURS = ("#d62728", "#1f77b4", "#2ca02c")


def rep_series(rows: FeedbackRows, idx: np.ndarray) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray]:
    """(joints, times (T,), distance in cm (T, J), timing strip RGB (J, T, 3)) of the rows ``idx``
    that carry the first row's joints (a repetition's frames share one expert)."""
    if not len(idx):
        return (), np.zeros(0), np.zeros((0, 0)), np.zeros((0, 0, 3))
    joints = rows.joints[idx[0]]
    keep = [i for i in idx if rows.joints[i] == joints]
    t = np.array([rows.time_s[i] for i in keep])
    dist = np.array([rows.distance[i] for i in keep]) * 100.0
    strip = np.stack([timing_colours(rows.timing[i], rows.tempo[i], rows.not_slow[i]) for i in keep], axis=1)
    return joints, t, dist, strip


def draw_errors(ax, t: np.ndarray, dist_cm: np.ndarray, joints: tuple[str, ...]) -> None:
    """Each joint's distance to the expert (cm) over time on ``ax``: the :data:`HIGHLIGHTED`
    joints with the largest peaks in colour and named, the others grey (21 coloured lines and a
    21-entry legend cannot be read)."""
    with np.errstate(invalid="ignore"):
        peaks = np.nan_to_num(np.nanmax(np.where(np.isfinite(dist_cm), dist_cm, np.nan), axis=0), nan=-1.0)
    top = [int(j) for j in np.argsort(-peaks, kind="stable")[:HIGHLIGHTED]]
    for j in range(len(joints)):
        if j not in top:
            ax.plot(t, dist_cm[:, j], lw=0.7, color=OTHER_JOINTS)
    for j, colour in zip(top, HIGHLIGHT_COLOURS):
        ax.plot(t, dist_cm[:, j], lw=1.6, color=colour, label=joints[j])
    ax.set_ylabel("distance to expert (cm)")
    ax.legend(fontsize=7, loc="upper right", title="largest peaks", title_fontsize=7)


def draw_timing_strip(ax, t: np.ndarray, strip: np.ndarray, joints: tuple[str, ...]) -> None:
    """The per-joint timing colours over time on ``ax`` (rows: joints; red fast, blue slow)."""
    end = t[-1] if len(t) > 1 and t[-1] > t[0] else t[0] + 1.0
    ax.imshow(np.clip(strip, 0.0, 1.0), aspect="auto", interpolation="nearest",
              extent=(t[0], end, len(joints) - 0.5, -0.5))
    ax.set_yticks(range(len(joints)), joints, fontsize=6)
    ax.set_xlabel("learner time (s)")
    ax.set_title("timing as the viewer colours it: red = too fast, blue = too slow", fontsize=9)


def rep_figure(rows: FeedbackRows, m: RepMeasures, segmented: bool = False) -> Figure | None:
    """Per-joint error (top) and timing strip (bottom) of repetition ``m`` as one figure, the
    worst moment dashed (``segmented``: its title names the stream segment); None when the
    repetition has no feedback frames."""
    joints, t, dist, strip = rep_series(rows, m.rows)
    if not len(t):
        return None
    fig = Figure(figsize=PLOT_SIZE_IN)
    ax_err = fig.add_axes((0.08, 0.47, 0.9, 0.47))       # fixed margins: a tight layout costs a draw
    ax_strip = fig.add_axes((0.08, 0.09, 0.9, 0.3), sharex=ax_err)
    draw_errors(ax_err, t, dist, joints)
    ax_err.set_title(f"{m.pid} {rep_label(m, segmented)}: per-joint distance to the expert", fontsize=10)
    draw_timing_strip(ax_strip, t, strip, joints)
    if m.worst_row >= 0:
        for ax in (ax_err, ax_strip):
            ax.axvline(rows.time_s[m.worst_row], color=WORST_LINE, lw=1.0, ls="--")
    return fig


def figure_png(fig: Figure, dpi: int = PLOT_DPI) -> bytes:
    """``fig`` drawn by matplotlib's Agg canvas at ``dpi``, as :func:`pixels_png` bytes."""
    fig.set_dpi(dpi)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return pixels_png(np.asarray(canvas.buffer_rgba())[..., :3])


def pixels_png(pixels: np.ndarray) -> bytes:
    """(H, W, 3) uint8 pixels as a PNG with a :data:`PALETTE_COLOURS` palette: a third of the
    bytes of full colour for these pictures (flat plot colours, shaded bodies), so that a long
    session's report can still be mailed."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels)).quantize(PALETTE_COLOURS, method=Image.Quantize.FASTOCTREE).save(
        buf, format="PNG")
    return buf.getvalue()


class KeyFrames:
    """Draws recorded feedback frames with one offscreen viewer (made on first use)."""

    def __init__(self, size: tuple[int, int] = KEY_FRAME_SIZE) -> None:
        self.size = size
        self._viewer: OffscreenViewer | None = None

    def draw(self, fb: Feedback, duration_s: float) -> np.ndarray:
        """(H, W, 3) pixels of ``fb`` at its own level and sensitivity, with the HUD the viewer
        showed then (directive, repetition, running score) and its time within ``duration_s``."""
        if self._viewer is None:
            self._viewer = OffscreenViewer(self.size, samples=KEY_FRAME_SAMPLES)
        v = self._viewer
        v.state.level, v.state.sensitivity = fb.level, float(fb.sensitivity)
        info = HudInfo(directive=fb.directive, rep_id=fb.rep_id, score=fb.score, mode="recorded",
                       time_s=fb.time_s, duration_s=duration_s)
        return v.draw(fb, info)

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.release()
            self._viewer = None
