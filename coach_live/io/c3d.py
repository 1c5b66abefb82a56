"""C3D files via ezc3d: labelled markers, or segment poses (``ROTATION`` group, Theia exports).

ezc3d can crash or silently read short on a damaged file, so the header and parameter section
are checked here first (:func:`check_c3d`): the parameter records are walked with bounds checks
and the data block's size is compared with what ``POINT:FRAMES`` announces.  The header's
last-frame field is never used, and a data block of whole frames that is shorter than
``POINT:FRAMES`` announces is read as it is (Optotrak files announce 1149 frames and hold 29);
a data block that ends inside a frame is a truncated file.

Invalid samples: a negative residual, a NaN coordinate, or a sample exactly at (0, 0, 0), which
some exporters write for a gap without flagging it (the sprinter C3D has one).  Segment poses
become one "marker" per segment at the segment's origin, labelled by segment name
(``r_thigh``...), so a marker set can map them to joints like any other marker.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..errors import FormatError
from .markers import MarkerData

_PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}


def _float(raw: bytes, proc: str) -> float:
    if proc == "mips":
        return struct.unpack(">f", raw)[0]
    if proc == "dec":  # VAX F float: swap the 16-bit words, then divide by 4
        return struct.unpack("<f", raw[2:4] + raw[0:2])[0] / 4.0
    return struct.unpack("<f", raw)[0]


def _parameters(buf: bytes, start: int, end: int, proc: str, where: str) -> dict[str, dict[str, object]]:
    """Walk the parameter records between ``start`` and ``end``; the scalars we need, by group."""
    bo = ">" if proc == "mips" else "<"
    groups: dict[int, str] = {}
    params: dict[tuple[int, str], object] = {}
    pos = start
    while pos + 2 <= end:
        nlen = abs(struct.unpack("b", buf[pos:pos + 1])[0])
        gid = struct.unpack("b", buf[pos + 1:pos + 2])[0]
        if nlen == 0:
            break
        name_end = pos + 2 + nlen
        if name_end + 2 > end:
            raise FormatError(f"cannot read '{where}': C3D parameter section is truncated; the file is corrupt")
        name = buf[pos + 2:name_end].decode("latin-1").strip().upper()
        offset = struct.unpack(bo + "h", buf[name_end:name_end + 2])[0]
        body = name_end + 2
        if gid < 0:
            groups[-gid] = name
        elif gid > 0 and body + 2 <= end:
            elen = struct.unpack("b", buf[body:body + 1])[0]
            ndim = buf[body + 1]
            dims = list(buf[body + 2:body + 2 + ndim])
            data = body + 2 + ndim
            if elen in (1, 2, 4) and ndim == 0 and data + abs(elen) <= end:
                raw = buf[data:data + abs(elen)]
                if elen == 2:
                    params[(gid, name)] = struct.unpack(bo + "h", raw)[0]
                elif elen == 4:
                    params[(gid, name)] = _float(raw, proc)
            elif elen == 2 and ndim == 1 and dims and data + 2 * dims[0] <= end:
                params[(gid, name)] = struct.unpack(bo + "h", buf[data:data + 2])[0]
        if offset == 0:
            break
        if offset < 0 or name_end + offset > end:
            raise FormatError(f"cannot read '{where}': C3D parameter record '{name}' points outside the "
                              "parameter section; the file is corrupt")
        pos = name_end + offset
    out: dict[str, dict[str, object]] = {}
    for (gid, name), value in params.items():
        out.setdefault(groups.get(gid, str(gid)), {})[name] = value
    return out


def check_c3d(path: str | Path) -> dict[str, object]:
    """Validate a C3D file's structure before ezc3d sees it; a FormatError names what is wrong.

    Returns the processor type and the announced frame count (``POINT:FRAMES``, or None).
    """
    p = Path(path)
    try:
        buf = p.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read '{p}': {exc.strerror}; check the path") from None
    where = str(p)
    if len(buf) < 512 or buf[1] != 0x50 or buf[0] < 2:
        raise FormatError(f"cannot read '{p}': not a C3D file (bad header); check that it is a C3D export")
    pstart = (buf[0] - 1) * 512
    if pstart + 4 > len(buf):
        raise FormatError(f"cannot read '{p}': C3D file is truncated before its parameter section")
    nblocks, ptype = buf[pstart + 2], buf[pstart + 3]
    proc = _PROCESSORS.get(ptype)
    if proc is None:
        raise FormatError(f"cannot read '{p}': C3D parameter section has unknown processor type {ptype}; "
                          "the file is corrupt")
    pend = pstart + nblocks * 512
    if nblocks == 0 or pend > len(buf):
        raise FormatError(f"cannot read '{p}': C3D file is truncated inside its parameter section")
    params = _parameters(buf, pstart + 4, pend, proc, where)
    bo = ">" if proc == "mips" else "<"
    n_points, analog_per_frame = struct.unpack(bo + "HH", buf[2:6])
    scale = _float(buf[12:16], proc)
    data_block = struct.unpack(bo + "H", buf[16:18])[0]
    point = params.get("POINT", {})
    data_start = int(point.get("DATA_START", data_block) or data_block)
    if data_start < 1 or (data_start - 1) * 512 > len(buf):
        raise FormatError(f"cannot read '{p}': C3D data block starts beyond the end of the file; "
                          "the file is truncated")
    frames = point.get("FRAMES")
    frames = int(frames) & 0xFFFF if isinstance(frames, int) else None
    if frames and n_points + analog_per_frame > 0:
        frame_bytes = (n_points * 4 + analog_per_frame) * (4 if scale < 0 else 2)
        have = max(len(buf) - (data_start - 1) * 512, 0)
        whole, partial = divmod(have, frame_bytes)
        if whole < frames and partial:
            raise FormatError(f"cannot read '{p}': C3D file is truncated (data block holds {have} of "
                              f"{frames * frame_bytes} bytes for {frames} frames, ending inside a frame); "
                              "re-export it")
        frames = min(frames, whole)  # a data block of whole frames shorter than announced: trust the data
    return {"processor": proc, "frames": frames, "announced_frames": point.get("FRAMES"),
            "storage": "float" if scale < 0 else "int16"}


def _load_ezc3d(path: Path):
    import ezc3d
    try:
        return ezc3d.c3d(str(path))
    except (OSError, RuntimeError, ValueError, IndexError) as exc:
        raise FormatError(f"cannot read '{path}': ezc3d rejected it ({str(exc).splitlines()[0]}); "
                          "the file is corrupt or not a C3D file") from None


def _value(params: dict, group: str, name: str, default=None):
    try:
        return params[group][name]["value"]
    except KeyError:
        return default


def read_c3d(path: str | Path) -> MarkerData:
    """Markers (or segment origins) in the file's own units and axes; hints in ``meta``."""
    p = Path(path)
    info = check_c3d(p)
    c = _load_ezc3d(p)
    params = c["parameters"]
    units = _value(params, "POINT", "UNITS", [])
    units = str(units[0]).strip() if len(units) else None
    yscreen = _value(params, "POINT", "Y_SCREEN", [])
    up_hint = str(yscreen[0]).strip().upper() if len(yscreen) else None
    meta = {"format": "c3d", "source": str(p), "file_units": units or None,
            "up_hint": up_hint if up_hint in ("+X", "+Y", "+Z", "-X", "-Y", "-Z") else None,
            "processor": info["processor"], "storage": info["storage"],
            "announced_frames": info["announced_frames"],
            "header_first_frame": int(c["header"]["points"]["first_frame"])}
    manufacturer = _value(params, "MANUFACTURER", "COMPANY", [])
    if len(manufacturer):
        meta["manufacturer"] = str(manufacturer[0]).strip()
    pts = c["data"]["points"]
    rot = c["data"].get("rotations")
    if pts.shape[1] == 0 and rot is not None and np.size(rot) > 0:
        return _rotations(p, c, meta)
    rate = float(_value(params, "POINT", "RATE", [c["header"]["points"]["frame_rate"]])[0])
    labels = tuple(str(s).strip() for s in _value(params, "POINT", "LABELS", []))[: pts.shape[1]]
    if len(labels) < pts.shape[1]:
        labels = labels + tuple(f"*{i + 1}" for i in range(len(labels), pts.shape[1]))
    if info["frames"] and pts.shape[2] < info["frames"]:
        raise FormatError(f"cannot read '{p}': C3D holds {pts.shape[2]} of the {info['frames']} frames it "
                          "announces; the file is truncated")
    xyz = np.transpose(pts[:3], (2, 1, 0)).astype(np.float64)  # (T, M, 3)
    res = c["data"]["meta_points"]["residuals"][0].T  # (T, M)
    valid = np.isfinite(xyz).all(axis=2) & (res >= 0) & ~(xyz == 0).all(axis=2)
    xyz[~valid] = np.nan
    first = meta["header_first_frame"]
    times = (first + np.arange(xyz.shape[0])) / rate
    meta["first_frame"] = first
    return MarkerData(labels, times, xyz, valid, rate, meta)


def _rotations(p: Path, c, meta: dict) -> MarkerData:
    params = c["parameters"]
    rot = c["data"]["rotations"]  # (4, 4, N, T)
    rate = float(_value(params, "ROTATION", "RATE", [0])[0] or _value(params, "POINT", "RATE", [0])[0])
    labels = tuple(str(s).strip().removesuffix("_4X4") for s in _value(params, "ROTATION", "LABELS", []))
    xyz = np.transpose(rot[:3, 3], (2, 1, 0)).astype(np.float64)  # segment origins (T, N, 3)
    valid = np.isfinite(rot).all(axis=(0, 1)).T & np.isfinite(xyz).all(axis=2)
    xyz[~valid] = np.nan
    meta.update(kind="rotations", first_frame=0)
    meta["rotations"] = np.transpose(rot[:3, :3], (3, 2, 0, 1)).astype(np.float64)  # (T, N, 3, 3)
    return MarkerData(labels, np.arange(xyz.shape[0]) / rate, xyz, valid, rate, meta)
