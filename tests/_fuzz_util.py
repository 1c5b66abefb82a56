"""File-reader fuzzing shared by ``tests/test_c3d_fuzz.py`` and ``benchmarks/fuzz.py``.

A :class:`Target` makes mutated inputs from real files and feeds one to its reader; the outcome
is "ok", "refused" (the reader's own error type, message in ``error``) or "uncaught" (anything
else, the traceback's last line in ``error``).  :data:`TARGETS` maps names to targets; another
input (wire, natnet, xbus, joycon, dualsense, engine messages) is one more entry there.
Seeds make every run reproducible.
"""

from __future__ import annotations

import os
import random
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

from coach_live.errors import FormatError, MarkerSetError
from coach_live.paths import bundled_data_dir


#: The shared real-data folder, found as tests/conftest.py finds it.
SHARED_DATA = Path(os.environ.get("COACH_LIVE_SHARED_DATA")
                   or Path(__file__).resolve().parents[1].parent / "shared" / "data")


def corpus(suffix: str) -> list[Path]:
    """Every ``suffix`` file of the shared corpus (if present), plus the bundled C3D."""
    root = SHARED_DATA
    files = sorted(root.rglob(f"*{suffix}")) if root.is_dir() else []
    if suffix == ".c3d":
        files.append(bundled_data_dir() / "cmu_02_05.c3d")
    return files


def _c3d_fields(buf: bytes) -> list[int]:
    """Byte offsets worth inflating: header counts, parameter-section bytes, record dims/offsets."""
    fields = [2, 4, 6, 8, 12, 16, 18, 20]
    if len(buf) >= 512 and buf[0] >= 2:
        pstart = (buf[0] - 1) * 512
        fields += [pstart + 2, pstart + 3]
        pos, end = pstart + 4, min(len(buf), pstart + buf[pstart + 2] * 512) if pstart + 3 < len(buf) else 0
        while pos + 4 < end:
            nlen = abs(struct.unpack("b", buf[pos:pos + 1])[0])
            name_end = pos + 2 + nlen
            if nlen == 0 or name_end + 4 > end:
                break
            fields += [pos, name_end, name_end + 2, name_end + 3, name_end + 4]  # nlen, offset, type, ndim, dim0
            offset = struct.unpack("<h", buf[name_end:name_end + 2])[0]
            if offset <= 0:
                break
            pos = name_end + offset
    return fields


def mutate_binary(buf: bytes, rng: random.Random) -> tuple[str, bytes]:
    """One mutation of a C3D: a byte or bit flip in the header or parameters, a truncation, or an
    inflated count / dimension / offset."""
    b = bytearray(buf)
    pstart = (b[0] - 1) * 512
    pend = min(len(b), pstart + 512 * b[pstart + 2])  # header and parameter section
    kind = rng.choice(("byte", "bit", "truncate", "inflate", "inflate", "splice"))
    if kind == "byte":
        at = rng.randrange(pend)
        b[at] = rng.choice((0, 1, 0x7F, 0x80, 0xFF, b[at] ^ 0xFF, rng.randrange(256)))
    elif kind == "bit":
        at = rng.randrange(pend)
        b[at] ^= 1 << rng.randrange(8)
    elif kind == "truncate":
        at = rng.choice((rng.randrange(len(b)), rng.randrange(pend), len(b) - rng.randrange(1, 64)))
        del b[max(at, 0):]
    elif kind == "inflate":
        at = rng.choice(_c3d_fields(buf))
        value = rng.choice((0, 1, 0x7F, 0xFF, 0x7FFF, 0x8000, 0xFFFF, rng.randrange(65536)))
        b[at:at + 2] = struct.pack("<H", value)[: len(b[at:at + 2])]
    else:
        at = rng.randrange(pend)
        b[at:at + 16] = bytes(rng.randrange(256) for _ in range(len(b[at:at + 16])))
    return f"{kind}@{at}", bytes(b)


def mutate_text(text: str, rng: random.Random) -> tuple[str, str]:
    """One mutation of a text recording: truncation, a dropped/duplicated/swapped line, a cell
    replaced by an odd value, random characters, a BOM or CRLF line ends."""
    lines = text.splitlines()
    kind = rng.choice(("truncate", "drop", "dup", "swap", "cell", "cell", "chars", "bom"))
    n = max(len(lines), 1)
    i, j = rng.randrange(n), rng.randrange(n)
    if kind == "truncate":
        return f"truncate@{i}", text[: rng.randrange(len(text) + 1)]
    if kind == "drop":
        del lines[i:i + 1]
    elif kind == "dup":
        lines.insert(i, lines[i] if lines else "")
    elif kind == "swap" and lines:
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == "cell" and lines:
        sep = "\t" if "\t" in lines[i] else ","
        cells = lines[i].split(sep)
        k = rng.randrange(len(cells))
        cells[k] = rng.choice(("", "nan", "inf", "-inf", "0", "-1", "1e308", "x", "\x00", "1,2", " ", "-0"))
        lines[i] = sep.join(cells)
    elif kind == "chars":
        s = lines[i] if lines else ""
        at = rng.randrange(len(s) + 1)
        lines[i:i + 1] = [s[:at] + "".join(chr(rng.choice((0, 9, 10, 13, 44, 0xFEFF, 0xFFFD, rng.randrange(32, 127))))
                                            for _ in range(rng.randrange(1, 4))) + s[at:]]
    else:
        return "bom", "\ufeff" + text
    return f"{kind}@{i}", ("\r\n" if rng.random() < 0.1 else "\n").join(lines)


def _run(reader: Callable[[Path], object], data: bytes, suffix: str,
         allowed: tuple[type[BaseException], ...]) -> tuple[str, str]:
    """Feed ``data`` (as a file with ``suffix``) to ``reader``, then to ``load_motion``."""
    import traceback

    from coach_live.io import load_motion
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"fuzz{suffix}"
        path.write_bytes(data)
        try:
            reader(path)
        except FormatError as exc:
            return "refused", str(exc)
        except Exception:  # noqa: BLE001 - what the fuzzer hunts for
            return "uncaught", traceback.format_exc().strip().splitlines()[-1]
        try:
            load_motion(path)
        except allowed:
            return "refused", ""
        except Exception:  # noqa: BLE001
            return "uncaught", traceback.format_exc().strip().splitlines()[-1]
    return "ok", ""


@dataclass(frozen=True)
class Target:
    """One fuzz target: ``inputs(count, seed)`` yields (label, bytes) deterministically without
    running anything (so a batch can resume after a crash); ``run(bytes)`` feeds one input."""

    inputs: Callable[[int, int], Iterator[tuple[str, bytes]]]
    run: Callable[[bytes], tuple[str, str]]


def _binary_inputs(suffix: str) -> Callable[[int, int], Iterator[tuple[str, bytes]]]:
    def inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
        rng = random.Random(seed)
        sources = [(p.name, p.read_bytes()) for p in corpus(suffix)]
        for k in range(count):
            src, buf = sources[k % len(sources)]
            how, data = mutate_binary(buf, rng)
            yield f"{src}:{how}", data
    return inputs


def _text_inputs(sources: Callable[[], list[tuple[str, str]]]) -> Callable[[int, int], Iterator[tuple[str, bytes]]]:
    def inputs(count: int, seed: int) -> Iterator[tuple[str, bytes]]:
        rng = random.Random(seed)
        texts = sources()
        for k in range(count):
            src, text = texts[k % len(texts)]
            how, out = mutate_text(text, rng)
            yield f"{src}:{how}", out.encode("utf-8", "surrogatepass")
    return inputs


def _trc_sources() -> list[tuple[str, str]]:
    files = corpus(".trc")
    return [(p.name, p.read_text(encoding="utf-8")) for p in files] or [("synthetic.trc", _synthetic_trc())]


def _csv_sources() -> list[tuple[str, str]]:
    from coach_live.io import load_motion
    from coach_live.io.joints_csv import write_csv
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "cmu.csv"
        m = load_motion(bundled_data_dir() / "cmu_02_05.c3d")
        write_csv(m.slice_time(0.0, 1.0), out)
        return [("cmu_02_05.csv", out.read_text(encoding="utf-8"))]


def _synthetic_trc() -> str:
    """A small valid TRC (three markers, ten frames) for when the shared corpus is absent."""
    head = ["PathFileType\t4\t(X/Y/Z)\tx.trc", "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits",
            "100\t100\t10\t3\tm", "Frame#\tTime\ta\t\t\tb\t\t\tc", "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\tX3\tY3\tZ3"]
    rows = [f"{k + 1}\t{k / 100}\t" + "\t".join(str(0.1 * k + c) for c in range(9)) for k in range(10)]
    return "\n".join(head + rows) + "\n"


def _targets() -> dict[str, Target]:
    import _natnet_sessions as natnet_sessions
    from coach_live.io.c3d import read_c3d
    from coach_live.io.joints_csv import read_csv
    from coach_live.io.trc import read_trc

    def reader_run(reader: Callable[[Path], object], suffix: str) -> Callable[[bytes], tuple[str, str]]:
        return lambda data: _run(reader, data, suffix, (FormatError, MarkerSetError))
    return {"c3d": Target(_binary_inputs(".c3d"), reader_run(read_c3d, ".c3d")),
            "trc": Target(_text_inputs(_trc_sources), reader_run(read_trc, ".trc")),
            "csv": Target(_text_inputs(_csv_sources), reader_run(read_csv, ".csv")),
            "natnet_driver": Target(natnet_sessions.inputs, natnet_sessions.run)}


TARGETS: dict[str, Target] = _targets()
