"""Joint-centre CSV, the documented wide format users bring from other tools.

One header line ``time,<joint>_x,<joint>_y,<joint>_z,...`` (joint names from
:data:`coach_live.model.JOINTS`, any subset, any order), then one row per frame: time in
seconds, positions in metres, Y up.  An empty cell or ``nan`` is a missing sample.  Lines
starting with ``#`` are comments; ``# rate_hz=<r>`` sets the nominal rate (else it is taken
from the median time step).  Values are written with ``repr`` so a round trip is exact.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..model import JOINTS, Motion
from .axes import rotate_up
from .files import read_text
from .rate import check_timing, rate_from_times


def read_csv(path: Path, markerset: object = None, up: str | None = None) -> Motion:
    """A Motion from a wide joint-centre CSV (``markerset`` does not apply; ``up`` rotates)."""
    p = Path(path)
    text = read_text(p)
    rate = None
    meta: dict = {}
    body = []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("#"):
            key, _, value = s[1:].strip().partition("=")
            if key.strip() == "rate_hz":
                try:
                    rate = float(value)
                except ValueError:
                    raise FormatError(f"cannot read '{p}': '# rate_hz=' needs a number") from None
            elif key.strip() and value:
                meta[key.strip()] = value.strip()
        elif s:
            body.append(s)
    if not body:
        raise FormatError(f"cannot read '{p}': empty CSV; expected a header 'time,<joint>_x,<joint>_y,<joint>_z,...'")
    cols = [c.strip() for c in body[0].split(",")]
    if cols[0] != "time" or (len(cols) - 1) % 3 or len(cols) < 4:
        raise FormatError(f"cannot read '{p}': header must be 'time,<joint>_x,<joint>_y,<joint>_z,...' "
                          "(see docs/formats.md)")
    joints = []
    for k in range(1, len(cols), 3):
        name = cols[k][:-2]
        if [cols[k], cols[k + 1], cols[k + 2]] != [f"{name}_x", f"{name}_y", f"{name}_z"]:
            raise FormatError(f"cannot read '{p}': columns {cols[k:k + 3]} must be <joint>_x,<joint>_y,<joint>_z")
        if name not in JOINTS:
            raise FormatError(f"cannot read '{p}': unknown joint '{name}'; known joints: {', '.join(JOINTS)}")
        joints.append(name)
    rows = []
    for lineno, line in enumerate(body[1:], start=2):
        cells = line.split(",")
        if len(cells) != len(cols):
            raise FormatError(f"cannot read '{p}': data row {lineno} has {len(cells)} cells, header has {len(cols)}")
        try:
            rows.append([float(c) if c.strip() else np.nan for c in cells])
        except ValueError:
            raise FormatError(f"cannot read '{p}': data row {lineno} holds a non-numeric value") from None
    if not rows:
        raise FormatError(f"cannot read '{p}': no usable frames (header only)")
    data = np.asarray(rows, dtype=np.float64)
    times = data[:, 0]
    pos = rotate_up(data[:, 1:].reshape(len(rows), len(joints), 3), up)
    valid = np.isfinite(pos).all(axis=2)
    pos[~valid] = np.nan
    if rate is None:
        rate = rate_from_times(times)
    check_timing(times, rate, str(p))
    meta.update(format="csv", source=str(p), units="m", up="+Y" if up is None else up)
    order = [joints.index(j) for j in JOINTS if j in joints]
    return Motion(times=times, positions=pos[:, order], valid=valid[:, order],
                  joints=tuple(joints[i] for i in order), rate_hz=rate, meta=meta)


def write_csv(motion: Motion, path: Path) -> None:
    """Write ``motion`` in the wide format (invalid samples as empty cells, floats via ``repr``)."""
    header = ["time"] + [f"{j}_{a}" for j in motion.joints for a in "xyz"]
    lines = [f"# rate_hz={motion.rate_hz!r}", ",".join(header)]
    for k in range(motion.n_frames):
        cells = [repr(float(motion.times[k]))]
        for j in range(len(motion.joints)):
            if motion.valid[k, j]:
                cells.extend(repr(float(v)) for v in motion.positions[k, j])
            else:
                cells.extend(("", "", ""))
        lines.append(",".join(cells))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
