"""Structural check of an untrusted C3D file, in pure Python, before ezc3d parses it.

ezc3d trusts the counts and offsets it reads: a single flipped byte in the parameter section can
make it read past a buffer (segfault), loop on a huge frame count, or throw from C++ code that
aborts the process.  :func:`check_c3d` walks the whole file with bounds checks and refuses,
with a :class:`~coach_live.errors.FormatError`, anything it cannot vouch for:

* header: parameter block pointer (>= 2, key byte 0x50), point count, analog samples per
  frame, first/last frame (last >= first), scale (finite, non-zero), data start block (after
  the parameter section, inside the file), frame rate (finite, > 0 when there are points);
* parameter section: block count and processor type (Intel, DEC, MIPS); every group and
  parameter record inside the section, with a printable name, a known element type, at most 7
  dimensions, its data and description inside the record, and a strictly forward link to the
  next record; every parameter in a declared group; no group or parameter declared twice;
* consistency: ``POINT:USED`` equals the header's point count, ``POINT:DATA_START`` its data
  start, ``POINT:SCALE`` has the header scale's sign; ``ANALOG:USED`` times the analog samples
  per frame equals the header's analog count and ``ANALOG:SCALE`` / ``OFFSET`` cover every
  channel; ``ROTATION`` data lies inside the file;
* data block: the frames the header announces are inside the file, or the data block holds
  whole frames (the Optotrak export announces 1149 frames and holds 29).

This check cannot promise that ezc3d is safe on what passes it (ezc3d reads groups and
combinations this module does not model), so :mod:`coach_live.io.c3d` also parses in a child
process; the check is what makes the common corruptions a precise message instead of a
"crashed" one, and bounds what ezc3d allocates by the file's size.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from ..errors import FormatError

PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}
_SIZES = {-1: 1, 1: 1, 2: 2, 4: 4}  # element type -> bytes (-1: character)
_MAX_DIMS = 7


@dataclass(frozen=True)
class Param:
    """One parameter's raw value: element type (-1 char, 1 byte, 2 int16, 4 float) and dims."""

    kind: int
    dims: tuple[int, ...]
    data: bytes

    @property
    def count(self) -> int:
        return math.prod(self.dims)


@dataclass(frozen=True)
class C3DLayout:
    """What the check learnt: enough for the reader to know what ezc3d will return."""

    processor: str
    points: int
    analog_per_frame: int
    first_frame: int
    float_storage: bool
    announced_frames: int | None
    frames_in_file: int
    params: dict[tuple[str, str], Param]


def _float(raw: bytes, proc: str) -> float:
    if proc == "mips":
        return struct.unpack(">f", raw)[0]
    if proc == "dec":  # VAX F float: swap the 16-bit words, then divide by 4
        return struct.unpack("<f", raw[2:4] + raw[0:2])[0] / 4.0
    return struct.unpack("<f", raw)[0]


class _Reader:
    """Helpers bound to one file: its bytes, byte order and the name used in messages."""

    def __init__(self, buf: bytes, where: str) -> None:
        self.buf, self.where, self.proc, self.bo = buf, where, "intel", "<"

    def fail(self, what: str) -> FormatError:
        return FormatError(f"cannot read '{self.where}': C3D {what}; the file is corrupt")

    def u16(self, at: int) -> int:
        return struct.unpack(self.bo + "H", self.buf[at:at + 2])[0]

    def number(self, p: Param | None, name: str) -> float | None:
        """A scalar (int or float) parameter, or None when absent; a wrong type is corrupt."""
        if p is None:
            return None
        if p.count < 1 or p.kind not in (1, 2, 4):
            raise self.fail(f"parameter {name} is not a number")
        raw = p.data[:_SIZES[p.kind]]
        if p.kind == 4:
            value = _float(raw, self.proc)
            if not math.isfinite(value):
                raise self.fail(f"parameter {name} is not finite")
            return value
        return raw[0] if p.kind == 1 else struct.unpack(self.bo + "H", raw)[0]


def _walk(r: _Reader, start: int, end: int) -> dict[tuple[str, str], Param]:
    """Every record between ``start`` and ``end``, bounds-checked; (group, name) -> Param."""
    buf = r.buf
    groups: dict[int, str] = {}
    raw: dict[tuple[int, str], Param] = {}
    pos = start
    while pos + 2 <= end:
        nlen, gid = abs(struct.unpack("b", buf[pos:pos + 1])[0]), struct.unpack("b", buf[pos + 1:pos + 2])[0]
        if nlen == 0 or gid == 0:
            break  # an empty record ends the section
        name_end = pos + 2 + nlen
        if name_end + 2 > end:
            raise r.fail("parameter section is truncated")
        name_bytes = buf[pos + 2:name_end]
        if any(b < 0x20 or b > 0x7E for b in name_bytes):
            raise r.fail(f"parameter record at byte {pos} has an unprintable name")
        name = name_bytes.decode("ascii").strip().upper()
        offset = struct.unpack(r.bo + "h", buf[name_end:name_end + 2])[0]
        nxt = name_end + offset if offset else end
        if offset and (offset < 2 or nxt > end):
            raise r.fail(f"parameter record '{name}' points outside the parameter section")
        body = name_end + 2
        if gid < 0:
            if -gid in groups or name in groups.values():
                raise r.fail(f"group '{name}' is declared twice")
            groups[-gid] = name
            used = body + 1 + (buf[body] if body < nxt else 0)
        else:
            if body + 2 > nxt:
                raise r.fail(f"parameter '{name}' is truncated")
            kind, ndim = struct.unpack("b", buf[body:body + 1])[0], buf[body + 1]
            if kind not in _SIZES or ndim > _MAX_DIMS:
                raise r.fail(f"parameter '{name}' has element type {kind} with {ndim} dimensions")
            dims = tuple(buf[body + 2:body + 2 + ndim])
            data = body + 2 + ndim
            size = math.prod(dims) * _SIZES[kind]
            if data + size + 1 > nxt:
                raise r.fail(f"parameter '{name}' ({'x'.join(map(str, dims)) or 'scalar'}) does not fit its record")
            if (gid, name) in raw:
                raise r.fail(f"parameter '{name}' is declared twice")
            raw[(gid, name)] = Param(kind, dims, bytes(buf[data:data + size]))
            used = data + size + 1 + buf[data + size]
        if used > nxt:
            raise r.fail(f"description of '{name}' does not fit its record")
        if not offset:
            break
        pos = nxt
    out: dict[tuple[str, str], Param] = {}
    for (gid, name), p in raw.items():
        if gid not in groups:
            raise r.fail(f"parameter '{name}' belongs to undeclared group {gid}")
        out[(groups[gid], name)] = p
    for group in groups.values():
        out.setdefault((group, ""), Param(-1, (0,), b""))  # marks the group as present
    return out


def _header(r: _Reader) -> tuple[int, int, int]:
    """(parameter section start, end, number of blocks) from the first bytes; sets byte order."""
    buf = r.buf
    if len(buf) < 512 or buf[1] != 0x50 or buf[0] < 2:
        raise FormatError(f"cannot read '{r.where}': not a C3D file (bad header); check that it is a C3D export")
    pstart = (buf[0] - 1) * 512
    if pstart + 512 > len(buf):
        raise FormatError(f"cannot read '{r.where}': C3D file is truncated before its parameter section")
    nblocks, ptype = buf[pstart + 2], buf[pstart + 3]
    if ptype not in PROCESSORS:
        raise r.fail(f"parameter section has unknown processor type {ptype}")
    r.proc = PROCESSORS[ptype]
    r.bo = ">" if r.proc == "mips" else "<"
    pend = pstart + nblocks * 512
    if nblocks == 0 or pend > len(buf):
        raise FormatError(f"cannot read '{r.where}': C3D file is truncated inside its parameter section")
    return pstart, pend, nblocks


def _analog(r: _Reader, params: dict[tuple[str, str], Param], analog: int, per_frame: int) -> None:
    used = r.number(params.get(("ANALOG", "USED")), "ANALOG:USED")
    if analog == 0:
        if used:
            raise r.fail(f"ANALOG:USED is {used:g} but the header has no analog samples")
        return
    if not used or per_frame < 1 or used * per_frame != analog:
        raise r.fail(f"header announces {analog} analog samples per frame, which is not ANALOG:USED "
                     f"({used}) times {per_frame} samples per channel")
    for name in ("SCALE", "OFFSET"):
        p = params.get(("ANALOG", name))
        if p is not None and p.count < used:
            raise r.fail(f"ANALOG:{name} has {p.count} entries for {used:g} channels")


def _rotations(r: _Reader, params: dict[tuple[str, str], Param], frames: int) -> None:
    used = r.number(params.get(("ROTATION", "USED")), "ROTATION:USED") or 0
    if not used:
        return
    start = r.number(params.get(("ROTATION", "DATA_START")), "ROTATION:DATA_START")
    ratio = r.number(params.get(("ROTATION", "RATIO")), "ROTATION:RATIO") or 1
    if not start or ratio < 1 or ratio != int(ratio):
        raise r.fail("ROTATION:DATA_START or ROTATION:RATIO is missing or invalid")
    need = (int(start) - 1) * 512 + frames * int(ratio) * int(used) * 17 * 4  # 4x4 matrix + reliability
    if need > len(r.buf):
        raise r.fail(f"ROTATION data ({used:g} segments, {frames} frames) runs past the end of the file")


def check_c3d(buf: bytes, where: str) -> C3DLayout:
    """Validate a whole C3D file held in ``buf``; ``where`` names it in messages."""
    r = _Reader(buf, where)
    pstart, pend, nblocks = _header(r)
    points, analog, first, last = (r.u16(a) for a in (2, 4, 6, 8))
    scale, rate = _float(buf[12:16], r.proc), _float(buf[20:24], r.proc)
    data_start, per_frame = r.u16(16), r.u16(18)
    if last < first:
        raise r.fail(f"header's last frame {last} is before its first frame {first}")
    if not math.isfinite(scale) or scale == 0:
        raise r.fail(f"header scale factor {scale} is not a finite non-zero number")
    if points and not (math.isfinite(rate) and rate > 0):
        raise r.fail(f"header frame rate {rate} is not a positive number")
    if data_start <= buf[0] or (data_start - 1) * 512 > len(buf):
        raise r.fail(f"data block {data_start} is before the parameter section or beyond the end of the file")
    # some exporters overstate the block count (walkingOptiTrack: 8 blocks, data at block 4)
    params = _walk(r, pstart + 4, min(pend, (data_start - 1) * 512))
    if ("POINT", "") not in params:
        raise r.fail("has no POINT group")
    used = r.number(params.get(("POINT", "USED")), "POINT:USED")
    if used != points:
        raise r.fail(f"POINT:USED ({used}) differs from the header's point count ({points})")
    pstart_param = r.number(params.get(("POINT", "DATA_START")), "POINT:DATA_START")
    if pstart_param and pstart_param != data_start:  # 0 means unset (walkingOptiTrack)
        raise r.fail(f"POINT:DATA_START ({pstart_param:g}) differs from the header's data block ({data_start})")
    pscale = r.number(params.get(("POINT", "SCALE")), "POINT:SCALE")
    if pscale is not None and (pscale < 0) != (scale < 0):
        raise r.fail("POINT:SCALE and the header disagree on float or integer storage")
    r.number(params.get(("POINT", "RATE")), "POINT:RATE")
    _analog(r, params, analog, per_frame)
    announced = r.number(params.get(("POINT", "FRAMES")), "POINT:FRAMES")
    if announced is not None and (announced < 0 or announced != int(announced)):
        raise r.fail(f"POINT:FRAMES ({announced}) is not a frame count")
    header_frames = last - first + 1
    frame_bytes = (points * 4 + analog) * (4 if scale < 0 else 2)
    have = len(buf) - (data_start - 1) * 512
    whole, partial = divmod(have, frame_bytes) if frame_bytes else (header_frames, 0)
    if whole < header_frames and partial:
        raise FormatError(f"cannot read '{where}': C3D file is truncated (data block holds {have} of "
                          f"{header_frames * frame_bytes} bytes for {header_frames} frames, ending inside a "
                          "frame); re-export it")
    frames = min(header_frames, whole)
    _rotations(r, params, frames)
    return C3DLayout(r.proc, points, analog, first, scale < 0,
                     None if announced is None else int(announced), frames, params)
