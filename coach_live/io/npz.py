"""coach_live's own motion file (``.npz``, versioned): exact arrays plus JSON metadata.

Arrays: ``format_version`` (int), ``times`` (T,), ``positions`` (T, J, 3), ``valid`` (T, J),
``joints`` (J,) strings, ``rate_hz`` (), ``meta_json`` (JSON of the metadata that is plain
data) and optionally ``filled`` (T, J).  Readers refuse versions newer than they know.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..model import Motion
from .axes import rotate_up
from .files import read_bytes
from .rate import check_timing

FORMAT_VERSION = 1


def _plain(meta: dict) -> dict:
    out = {}
    for k, v in meta.items():
        try:
            json.dumps(v)
        except TypeError:
            continue
        out[k] = v
    return out


def write_npz(motion: Motion, path: Path) -> None:
    """Save ``motion`` losslessly."""
    arrays = {"format_version": np.array(FORMAT_VERSION), "times": motion.times, "positions": motion.positions,
              "valid": motion.valid, "joints": np.array(motion.joints, dtype=str),
              "rate_hz": np.array(float(motion.rate_hz)), "meta_json": np.array(json.dumps(_plain(motion.meta)))}
    filled = motion.meta.get("filled")
    if isinstance(filled, np.ndarray) and filled.shape == motion.valid.shape:
        arrays["filled"] = filled.astype(bool)
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def read_npz(path: Path, markerset: object = None, up: str | None = None) -> Motion:
    """Load a motion saved by :func:`write_npz` (``up`` rotates, ``markerset`` does not apply)."""
    p = Path(path)
    raw = io.BytesIO(read_bytes(p))
    try:
        with np.load(raw, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise FormatError(f"cannot read '{p}': not a coach_live .npz motion ({exc})") from None
    missing = [k for k in ("format_version", "times", "positions", "valid", "joints", "rate_hz") if k not in d]
    if missing:
        raise FormatError(f"cannot read '{p}': not a coach_live motion file (missing {', '.join(missing)})")
    version = int(d["format_version"])
    if version > FORMAT_VERSION:
        raise FormatError(f"cannot read '{p}': motion file version {version} is newer than this coach_live "
                          f"reads ({FORMAT_VERSION}); upgrade coach_live")
    meta = json.loads(str(d["meta_json"])) if "meta_json" in d else {}
    if "filled" in d:
        meta["filled"] = d["filled"].astype(bool)
    pos = rotate_up(d["positions"].astype(np.float64), up)
    try:
        check_timing(d["times"], float(d["rate_hz"]), str(p))
        return Motion(times=d["times"], positions=pos, valid=d["valid"],
                      joints=tuple(str(j) for j in d["joints"]), rate_hz=float(d["rate_hz"]), meta=meta)
    except (ValueError, TypeError) as exc:
        raise FormatError(f"cannot read '{p}': inconsistent arrays ({exc})") from None
