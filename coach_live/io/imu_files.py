"""Real multi-sensor IMU recordings, read into one structure: a folder of Xsens MT Manager text
exports, a folder of Xsens DOT CSVs, or an OpenSim orientation ``.sto``.

Each sensor becomes a :class:`SensorTrack`: its orientations as unit quaternions (w, x, y, z) that
rotate sensor-frame vectors into the Xsens world frame (the L frame: Z up, ENU-like), its
accelerations where the file has them, its packet counters, and times in seconds on the
recording's common clock (0 = the earliest first sample of all sensors).  Times come from the
packet counters for MT Manager exports (their time columns are empty in practice; Awinda sensors
share one counter) and from ``SampleTimeFine`` (µs, shared by synchronised DOTs) for DOT files.
PacketCounter wraps at 16 bits and SampleTimeFine at 32; both are unwrapped.  :func:`align_tracks`
puts the mapped sensors on one time grid, bridging short runs of lost packets by slerp.

Conventions, checked on the real files rather than assumed:

* MT Manager's ``Mat[r][c]`` names the element in row r, column c (the export lists the matrix
  column by column); that matrix rotates sensor to world: while the OpenSense subject stands
  still, ``R · Acc`` is (0, 0, +9.81) m/s² for all eight sensors (the transpose misses by more
  than 1 m/s²).  OpenSense's XsensDataReader reads the columns in the same order.
* An OpenSense ``.sto`` orientation file is what XsensDataReader writes from those matrices: the
  Xsens sensor orientations unchanged, still in the Xsens world frame (OpenSense's IMUPlacer
  rotates them to OpenSim's Y-up world later), so its quaternions are taken as they are.
* DOT ``Quat_*`` is the sensor's orientation in the same kind of world frame and ``FreeAcc`` the
  world-frame acceleration with gravity removed.

Which sensor sits on which segment comes from an OpenSense mapping XML (given, or the only one in
the recording's folder or its parent), else from sensor names (DOT files are named after the
segment: ``Pelvis_20210820_202113_836.csv``), else it stays None.  Every problem with a file is a
one-line :class:`~coach_live.errors.FormatError` naming the file and the fix.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FormatError
from ..inertial.body import SEGMENTS
from ..inertial.rotations import matrix_to_quat
from .files import open_regular, read_bytes, read_text
from .rate import check_rate, check_timing, rate_from_times

#: OpenSim body names (Rajagopal / gait models; an OpenSense IMU is named ``<body>_imu``) →
#: coach_live segment names (:data:`coach_live.inertial.body.SEGMENTS`).
OPENSIM_SEGMENTS: dict[str, str] = {
    "torso": "trunk", "pelvis": "pelvis", "head": "head",
    "femur_r": "r_thigh", "femur_l": "l_thigh", "tibia_r": "r_shank", "tibia_l": "l_shank",
    "calcn_r": "r_foot", "calcn_l": "l_foot",
    "humerus_r": "r_upper_arm", "humerus_l": "l_upper_arm",
    "radius_r": "r_forearm", "radius_l": "l_forearm", "ulna_r": "r_forearm", "ulna_l": "l_forearm",
    "hand_r": "r_hand", "hand_l": "l_hand",
}

#: Sensor names (lower case) that say their segment, as Xsens DOT users name their files.
SENSOR_NAME_SEGMENTS: dict[str, str] = {
    "pelvis": "pelvis", "sternum": "trunk", "chest": "trunk", "trunk": "trunk", "torso": "trunk",
    "head": "head",
}
for _side in ("l", "r"):
    SENSOR_NAME_SEGMENTS.update({
        f"{_side}femur": f"{_side}_thigh", f"{_side}thigh": f"{_side}_thigh",
        f"{_side}tibia": f"{_side}_shank", f"{_side}shank": f"{_side}_shank",
        f"{_side}foot": f"{_side}_foot", f"{_side}upperarm": f"{_side}_upper_arm",
        f"{_side}forearm": f"{_side}_forearm", f"{_side}lowerarm": f"{_side}_forearm",
        f"{_side}hand": f"{_side}_hand",
    })

#: Largest mapping XML read (bytes); real ones are a few kB.
MAX_MAPPING_BYTES = 1 << 20
#: Bytes read to tell a file's format.
_SNIFF_BYTES = 16384
#: A quaternion norm or a matrix's orthonormality may be off by this much (then it is renormalised).
_UNIT_TOL = 0.01
_COUNTER_MOD = 1 << 16   # MT Manager and DOT PacketCounter wrap at 16 bits
_STF_MOD = 1 << 32       # DOT SampleTimeFine (µs) wraps at 32 bits
_QUAT_COLUMNS = (("Quat_w", "Quat_x", "Quat_y", "Quat_z"), ("Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3"))
_MAT_COLUMNS = tuple(f"Mat[{r}][{c}]" for r in (1, 2, 3) for c in (1, 2, 3))  # row-major
_DOT_SUFFIX = re.compile(r"_\d{8}_\d{6}(?:_\d+)?$")   # _20210820_202113_836
_DEVICE_ID = re.compile(r"_([0-9A-Fa-f]{8})$")         # _00B42268


@dataclass
class SensorTrack:
    """One sensor's samples (float64, SI units, seconds).

    ``quats`` (N, 4) w, x, y, z: unit, sensor → world (Xsens L frame, Z up), sign-continuous
    (``dot(q_k, q_k-1) >= 0``).  ``acc`` (N, 3): sensor-frame specific force (MT Manager
    ``Acc``); ``free_acc`` (N, 3): world-frame acceleration without gravity (DOT ``FreeAcc``);
    ``counters`` (N,): packet counters, unwrapped.  Each is None where the file lacks it.
    """

    sensor_id: str
    segment: str | None
    times: np.ndarray
    quats: np.ndarray
    acc: np.ndarray | None
    free_acc: np.ndarray | None
    counters: np.ndarray | None
    meta: dict


@dataclass
class ImuRecordingSet:
    """The sensors of one recording; ``format`` is ``"mtmanager"``, ``"xsens-dot"`` or ``"opensim-sto"``."""

    tracks: list[SensorTrack]
    rate_hz: float
    format: str
    source: str
    meta: dict


@dataclass
class AlignedImu:
    """Mapped sensors on one grid: ``times`` (T,) at ``rate_hz`` where all of them record,
    ``quats[segment]`` (T, 4) with NaN rows where a sensor has no sample, ``sensors[segment]``
    its sensor id, ``gaps[sensor_id]`` the counts ``missing``, ``gaps``, ``bridged``, ``left``."""

    times: np.ndarray
    quats: dict[str, np.ndarray]
    gaps: dict[str, dict[str, int]]
    rate_hz: float
    sensors: dict[str, str]


@dataclass
class _Raw:
    """A sensor file as read, before the recording's common clock: ``clock`` holds unwrapped
    ticks (packet counters or µs) of which ``ticks_per_s`` make a second, wrapping at ``modulus``."""

    sensor_id: str
    quats: np.ndarray
    acc: np.ndarray | None
    free_acc: np.ndarray | None
    counters: np.ndarray
    clock: np.ndarray
    ticks_per_s: float
    modulus: int
    rate_hz: float
    meta: dict


@dataclass
class _Mapping:
    """An OpenSense sensor mapping: sensor name (its leading ``_`` dropped) → (segment, name in model)."""

    path: Path
    sensors: dict[str, tuple[str, str]]
    trial_prefix: str | None

    def entry(self, sensor_id: str) -> tuple[str, str] | None:
        """(segment, name in model) of a sensor, its id matched in any case."""
        return next((v for k, v in self.sensors.items() if k.lower() == sensor_id.lower()), None)


# --- public entry points -------------------------------------------------------------------------

def is_imu_recording(path: str | Path) -> bool:
    """Whether ``path`` looks like a recording :func:`read_imu_recording` reads: a folder holding an
    MT Manager ``.txt`` export or an Xsens DOT ``.csv``, one such file, or an orientation ``.sto``.
    Reads at most a few kB per file and never raises."""
    p = Path(path)
    try:
        if p.is_dir():
            return any(_sniff(f) in ("mtmanager", "xsens-dot") for f in sorted(p.iterdir()))
        return _sniff(p) is not None
    except OSError:
        return False


def read_imu_recording(path: str | Path, mapping: str | Path | None = None) -> ImuRecordingSet:
    """Every sensor of the recording at ``path`` (a folder of MT Manager ``.txt`` or DOT ``.csv``
    files, one such file, or an OpenSim ``.sto``), with segments from ``mapping`` (an OpenSense
    mapping XML), else the only mapping XML in the folder or its parent, else sensor names.
    ``meta['mapping']`` names the XML used and ``meta['segments_from']`` how segments were found.
    A single sensor file is one sensor of a trial: no mapping is searched for, and a given one may
    name other sensors too."""
    p = Path(path)
    if p.is_dir():
        kind, files = _folder_files(p)
        return _read_sensor_files(p, files, kind, _choose_mapping(p, mapping), whole_trial=True)
    if not p.exists():
        raise FormatError(f"cannot read '{p}': no such file or folder; check the path")
    kind = _sniff(p)
    if kind == "opensim-sto":
        return _read_sto(p, mapping)
    if kind is None:
        raise FormatError(f"cannot read '{p}': not an IMU recording; give a folder of MT Manager .txt "
                          "exports or Xsens DOT .csv files, one such file, or an OpenSim orientation .sto")
    found = _read_mapping(Path(mapping)) if mapping is not None else None
    return _read_sensor_files(p, [p], kind, found, whole_trial=False)


def align_tracks(rec: ImuRecordingSet, max_gap_s: float = 0.1) -> AlignedImu:
    """The mapped sensors resampled onto one grid at ``rec.rate_hz`` spanning the time they all
    record.  A run of lost packets is bridged by slerp between the samples around it when it is at
    most ``round(max_gap_s * rate)`` packets long (the rule :func:`coach_live.io.gaps.fill_gaps`
    applies to markers); longer runs stay NaN.  Samples that fall between two consecutive packets
    (DOT clocks are not on the grid to the µs) are slerped too, but are not counted as bridged."""
    check_rate(rec.rate_hz, rec.source)
    mapped = _mapped_tracks(rec)
    grid = _overlap_grid(rec, mapped)
    max_missing = int(round(max_gap_s * rec.rate_hz)) if max_gap_s > 0 else 0
    quats: dict[str, np.ndarray] = {}
    gaps: dict[str, dict[str, int]] = {}
    for track in mapped:
        quats[track.segment], gaps[track.sensor_id] = _resample(track, grid, rec.rate_hz, max_missing)
    return AlignedImu(grid, quats, gaps, float(rec.rate_hz), {t.segment: t.sensor_id for t in mapped})


# --- telling formats apart ----------------------------------------------------------------------

def _sniff(p: Path) -> str | None:
    """``"mtmanager"``, ``"xsens-dot"``, ``"opensim-sto"`` or None, from the first few kB of ``p``."""
    suffix = p.suffix.lower()
    if suffix not in (".txt", ".csv", ".sto"):
        return None
    try:
        with open_regular(p) as fh:
            lines = fh.read(_SNIFF_BYTES).decode("utf-8-sig", errors="replace").splitlines()
    except FormatError:
        return None
    if suffix == ".sto":
        return "opensim-sto" if _looks_like_sto(lines) else None
    if suffix == ".csv":
        return "xsens-dot" if _dot_header_index(lines) is not None else None
    return "mtmanager" if _mt_header_index(lines) is not None else None


def _mt_header_index(lines: list[str]) -> int | None:
    """Index of an MT Manager export's column header (the first line after the ``//`` comments
    that names a packet counter), or None."""
    for i, line in enumerate(lines):
        if line.startswith("//") or not line.strip():
            continue
        cells = {c.strip().lower() for c in line.split("\t")}
        return i if cells & {"packetcounter", "counter"} else None
    return None


def _dot_header_index(lines: list[str]) -> int | None:
    """Index of a DOT CSV's ``PacketCounter,SampleTimeFine,...`` header line, or None."""
    for i, line in enumerate(lines[:64]):
        cells = [c.strip().lower() for c in line.split(",")]
        if cells[0] == "packetcounter" and "sampletimefine" in cells:
            return i
    return None


def _looks_like_sto(lines: list[str]) -> bool:
    """An ``endheader`` line, a column line, and a first row whose second cell is ``w,x,y,z``."""
    ends = [i for i, line in enumerate(lines) if line.strip().lower() == "endheader"]
    if not ends or len(lines) < ends[0] + 3:
        return False
    cells = lines[ends[0] + 2].split("\t")
    return len(cells) > 1 and cells[1].count(",") == 3


def _folder_files(folder: Path) -> tuple[str, list[Path]]:
    """The folder's sensor files and their format; FormatError if it has none or mixes formats."""
    kinds: dict[str, list[Path]] = {}
    for f in sorted(folder.iterdir()):
        kind = _sniff(f)
        if kind in ("mtmanager", "xsens-dot"):
            kinds.setdefault(kind, []).append(f)
    if not kinds:
        raise FormatError(f"cannot read '{folder}': no MT Manager .txt export or Xsens DOT .csv in the "
                          "folder; point at the folder that holds the sensor files")
    if len(kinds) > 1:
        raise FormatError(f"cannot read '{folder}': it mixes MT Manager .txt exports and Xsens DOT .csv "
                          "files; keep one recording per folder")
    (kind, files), = kinds.items()
    return kind, files


# --- folders of sensor files ----------------------------------------------------------------------

def _read_sensor_files(source: Path, files: list[Path], kind: str, found: _Mapping | None,
                       whole_trial: bool) -> ImuRecordingSet:
    """Read the sensor files of the recording ``source`` and put them on its common clock;
    ``whole_trial``: every sensor the mapping names must have a file."""
    if found is not None and found.trial_prefix:
        files = _trial_files(source, files, found)
    reader = _read_mtmanager if kind == "mtmanager" else _read_dot
    raws = [reader(f, _sensor_id(f, kind, found.trial_prefix if found else None)) for f in files]
    _check_unique_ids(raws, source)
    rate = _common_rate(raws, source)
    segments, how = _assign_segments([r.sensor_id for r in raws], found, source, whole_trial)
    tracks = [_track(r, times, segments[r.sensor_id], found) for r, times in zip(raws, _common_times(raws))]
    _check_unique_segments(tracks, source)
    meta = {"mapping": str(found.path) if found else None, "segments_from": how,
            "trial_prefix": found.trial_prefix if found else None, "files": [f.name for f in files],
            "unmapped": [t.sensor_id for t in tracks if t.segment is None]}
    return ImuRecordingSet(tracks, rate, kind, str(source), meta)


def _trial_files(folder: Path, files: list[Path], found: _Mapping) -> list[Path]:
    """The files of the mapping's trial (their names start with its ``trial_prefix``)."""
    chosen = [f for f in files if f.stem.startswith(found.trial_prefix)]
    if not chosen:
        raise FormatError(f"cannot read '{folder}': no sensor file starts with trial_prefix "
                          f"'{found.trial_prefix}' of '{found.path}'; fix trial_prefix or pass mapping=")
    return chosen


def _sensor_id(f: Path, kind: str, trial_prefix: str | None) -> str:
    """The sensor's id from its file name: what follows the trial prefix, else the MT device id
    (``..._00B42268``), else the DOT name before the date (``Pelvis_20210820_...``), else the stem."""
    stem = f.stem
    if trial_prefix and stem.startswith(trial_prefix) and stem[len(trial_prefix):].strip("_"):
        return stem[len(trial_prefix):].strip("_")
    if kind == "xsens-dot":
        return _DOT_SUFFIX.sub("", stem) or stem
    found = _DEVICE_ID.search(stem)
    return found.group(1) if found else stem


def _check_unique_ids(raws: list[_Raw], folder: Path) -> None:
    seen: dict[str, str] = {}
    for r in raws:
        key = r.sensor_id.lower()
        if key in seen:
            raise FormatError(f"cannot read '{folder}': {seen[key]} and {Path(r.meta['file']).name} are both sensor "
                              f"'{r.sensor_id}'; keep one trial per folder or give a mapping with trial_prefix")
        seen[key] = Path(r.meta["file"]).name


def _common_rate(raws: list[_Raw], folder: Path) -> float:
    first = raws[0]
    odd = next((r for r in raws if abs(r.rate_hz - first.rate_hz) > 1e-6 * first.rate_hz), None)
    if odd is not None:
        raise FormatError(f"cannot read '{folder}': {Path(odd.meta['file']).name} runs at {odd.rate_hz:g} Hz but "
                          f"{Path(first.meta['file']).name} at {first.rate_hz:g} Hz; record all sensors at one rate")
    return first.rate_hz


def _common_times(raws: list[_Raw]) -> list[np.ndarray]:
    """Each sensor's times (s) on one clock, 0 at the earliest first sample.  Start offsets are
    taken modulo the clock's wrap (a sensor may start just after the counter wrapped)."""
    ref = raws[0].clock[0]
    half = raws[0].modulus // 2
    offsets = [((int(r.clock[0]) - int(ref) + half) % r.modulus) - half for r in raws]
    zero = min(offsets)
    return [(off - zero + (r.clock - r.clock[0])) / r.ticks_per_s for r, off in zip(raws, offsets)]


def _track(raw: _Raw, times: np.ndarray, segment: str | None, found: _Mapping | None) -> SensorTrack:
    meta = dict(raw.meta)
    meta.update(_loss(np.diff(raw.counters)), first_counter=int(raw.counters[0]),
                last_counter=int(raw.counters[-1]))
    entry = found.entry(raw.sensor_id) if found is not None else None
    if entry is not None:
        meta["name_in_model"] = entry[1]
    return SensorTrack(raw.sensor_id, segment, times.astype(np.float64), raw.quats, raw.acc, raw.free_acc,
                       raw.counters, meta)


def _loss(steps: np.ndarray) -> dict[str, int]:
    """Packets missing and gaps (runs of missing packets) from the steps between packets."""
    return {"missing": int(np.sum(steps - 1)), "gaps": int(np.sum(steps > 1))}


# --- sensor-to-segment maps ---------------------------------------------------------------------

def _choose_mapping(folder: Path, mapping: str | Path | None) -> _Mapping | None:
    """The given mapping, else the only mapping XML in ``folder``, else the only one in its parent."""
    if mapping is not None:
        return _read_mapping(Path(mapping))
    for where in (folder, folder.parent):
        candidates = [f for f in sorted(where.glob("*.xml")) if _looks_like_mapping(f)]
        if len(candidates) > 1:
            raise FormatError(f"cannot read '{folder}': several sensor mappings in '{where}' "
                              f"({', '.join(f.name for f in candidates)}); pass mapping=PATH")
        if candidates:
            return _read_mapping(candidates[0])
    return None


def _looks_like_mapping(f: Path) -> bool:
    """A small XML file that mentions ``ExperimentalSensor`` (placer and IK setups do not)."""
    try:
        return b"<ExperimentalSensor" in read_bytes(f, MAX_MAPPING_BYTES)
    except FormatError:
        return False


def _read_mapping(p: Path) -> _Mapping:
    """An OpenSense ``XsensDataReaderSettings`` file: ``ExperimentalSensor name="_<id>"`` →
    ``name_in_model`` (``femur_r_imu``) → coach_live segment.  Documents that declare a DTD or
    entities are refused before parsing (a mapping never needs them; entity expansion is a
    denial-of-service vector), and so are files over :data:`MAX_MAPPING_BYTES`."""
    data = read_bytes(p, MAX_MAPPING_BYTES)
    encoding = "utf-16" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else "utf-8"
    text = data.decode(encoding, errors="replace")      # the guard sees the characters, in any encoding
    if "<!DOCTYPE" in text or "<!ENTITY" in text:
        raise FormatError(f"cannot read mapping '{p}': it declares a DTD or entities, which a sensor "
                          "mapping never needs; remove the <!DOCTYPE> part")
    try:
        root = ET.fromstring(data)
    except (ET.ParseError, ValueError, LookupError) as exc:  # LookupError: an unknown declared encoding
        raise FormatError(f"cannot read mapping '{p}': not well-formed XML ({str(exc)[:120]}); "
                          "fix the file") from None
    elements = root.findall(".//ExperimentalSensors/ExperimentalSensor")
    if not elements:
        raise FormatError(f"cannot read mapping '{p}': no <ExperimentalSensor> entries; give an OpenSense "
                          "XsensDataReaderSettings file")
    prefix = (root.findtext(".//trial_prefix") or "").strip() or None
    return _Mapping(p, _mapping_entries(p, elements), prefix)


def _mapping_entries(p: Path, elements: list[ET.Element]) -> dict[str, tuple[str, str]]:
    """Sensor name → (segment, name in model); FormatError for a blank, unknown or repeated entry."""
    sensors: dict[str, tuple[str, str]] = {}
    owner: dict[str, str] = {}
    for el in elements:
        name = (el.get("name") or "").strip()
        model = (el.findtext("name_in_model") or "").strip()
        if not name.strip("_") or not model:
            raise FormatError(f"cannot read mapping '{p}': an <ExperimentalSensor> lacks a name or a "
                              "<name_in_model>; fill both in")
        segment = _model_segment(model)
        if segment is None:
            raise FormatError(f"cannot read mapping '{p}': sensor '{name}' is on '{model}', which is not a "
                              f"known body; use one of {', '.join(n + '_imu' for n in OPENSIM_SEGMENTS)}")
        key = name.lstrip("_")
        if any(k.lower() == key.lower() for k in sensors):
            raise FormatError(f"cannot read mapping '{p}': sensor '{name}' is listed twice; keep one entry")
        if segment in owner:
            raise FormatError(f"cannot read mapping '{p}': sensors '{owner[segment]}' and '{name}' are both "
                              f"on segment {segment}; keep one sensor per segment")
        sensors[key], owner[segment] = (segment, model), name
    return sensors


def _model_segment(model: str) -> str | None:
    """Segment of an OpenSim IMU name (``femur_r_imu``) or of a coach_live one (``r_thigh_imu``)."""
    body = model.lower()
    body = body[:-4] if body.endswith("_imu") else body
    return OPENSIM_SEGMENTS.get(body) or (body if body in SEGMENTS else None)


def _assign_segments(ids: list[str], found: _Mapping | None, where: Path,
                     whole_trial: bool) -> tuple[dict[str, str | None], str | None]:
    """Sensor id → segment or None, and how they were found (``"mapping"``, ``"sensor names"``
    or None).  FormatError when ``whole_trial`` and the mapping names a sensor with no file."""
    if found is not None:
        present = {i.lower() for i in ids}
        absent = [k for k in found.sensors if k.lower() not in present]
        if absent and whole_trial:
            raise FormatError(f"cannot read '{where}': mapping '{found.path}' names sensors with no file here: "
                              f"{', '.join('_' + k for k in absent)}; remove them from the mapping or add their files")
        return {i: (found.entry(i) or (None,))[0] for i in ids}, "mapping"
    named = {i: SENSOR_NAME_SEGMENTS.get(i.lower()) for i in ids}
    return named, "sensor names" if any(named.values()) else None


def _check_unique_segments(tracks: list[SensorTrack], where: str | Path) -> None:
    owner: dict[str, str] = {}
    for t in tracks:
        if t.segment is None:
            continue
        if t.segment in owner:
            raise FormatError(f"cannot read '{where}': sensors '{owner[t.segment]}' and '{t.sensor_id}' are both "
                              f"on segment {t.segment}; rename one file or give a mapping")
        owner[t.segment] = t.sensor_id


# --- cells and columns --------------------------------------------------------------------------

def _header(line: str, sep: str) -> list[str]:
    return [c.strip() for c in line.split(sep)]


def _rows(lines: list[str], start: int, sep: str) -> list[tuple[int, list[str]]]:
    """(line number, cells) of every non-blank line from index ``start`` on."""
    return [(i + 1, line.split(sep)) for i, line in enumerate(lines[start:], start=start) if line.strip()]


def _columns(header: list[str], names: tuple[str, ...]) -> list[int] | None:
    """Indices of all of ``names`` (any case, first occurrence) in ``header``, or None unless all are there."""
    lower = {h.lower(): i for i, h in reversed(list(enumerate(header)))}
    idx = [lower.get(n.lower()) for n in names]
    return idx if all(i is not None for i in idx) else None


def _group(p: Path, header: list[str], names: tuple[str, ...]) -> list[int] | None:
    """Indices of a column group (``Acc_X``, ``Acc_Y``, ``Acc_Z``); None when absent, FormatError when
    only some are there."""
    idx = _columns(header, names)
    present = {h.lower() for h in header}
    if idx is None and any(n.lower() in present for n in names):
        lacking = [n for n in names if n.lower() not in present]
        raise FormatError(f"cannot read '{p}': the header has {os.path.commonprefix(names)}* columns but not "
                          f"{', '.join(lacking)}; re-export with all of them")
    return idx


def _numbers(p: Path, rows: list[tuple[int, list[str]]], idx: list[int], header: list[str]) -> np.ndarray:
    """The cells ``idx`` of every row as finite float64, (N, len(idx)); FormatError naming the
    first short row or bad cell."""
    width = max(idx) + 1
    short = next((n for n, cells in rows if len(cells) < width), None)
    if short is not None:
        raise FormatError(f"cannot read '{p}': line {short} has fewer cells than the header names; the file "
                          "is truncated or corrupt (remove the line)")
    try:
        values = np.array([[cells[i] for i in idx] for _, cells in rows], dtype=np.float64)
    except ValueError:  # numpy's parser does not say which cell; convert one by one to find it
        values = np.array([[_cell(p, n, cells[i], header[i]) for i in idx] for n, cells in rows], dtype=np.float64)
    r, c = np.nonzero(~np.isfinite(values))
    if r.size:
        n, cells = rows[r[0]]
        raise _bad_cell(p, n, header[idx[c[0]]], cells[idx[c[0]]])
    return values


def _cell(p: Path, lineno: int, text: str, column: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise _bad_cell(p, lineno, column, text) from None


def _bad_cell(p: Path, lineno: int, column: str, text: str) -> FormatError:
    return FormatError(f"cannot read '{p}': line {lineno}, column {column}: '{text.strip()[:40]}' is not a "
                       "finite number; fix or remove the line")


def _unwrap(p: Path, values: np.ndarray, modulus: int, rows: list[tuple[int, list[str]]], name: str) -> np.ndarray:
    """A wrapping counter (``modulus``) as increasing int64, its first value kept; FormatError when
    it is not a whole number or repeats or goes back (a step of more than half the range)."""
    odd = np.flatnonzero((values != np.floor(values)) | (values < 0) | (values >= 2.0 ** 53))
    if odd.size:
        k = int(odd[0])
        raise FormatError(f"cannot read '{p}': line {rows[k][0]}: {name} {values[k]:g} is not a whole "
                          "number; fix the line")
    v = values.astype(np.int64)
    steps = np.diff(v) % modulus
    back = np.flatnonzero((steps == 0) | (steps >= modulus // 2))
    if back.size:
        k = int(back[0])
        raise FormatError(f"cannot read '{p}': line {rows[k + 1][0]}: {name} goes from {v[k]} to {v[k + 1]}; "
                          "rows are repeated or out of order, sort them or remove the duplicates")
    return v[0] + np.concatenate([[0], np.cumsum(steps)])


def _rate(p: Path, text: str | None, what: str) -> float:
    """The number before ``Hz`` in ``text`` (``100.0Hz``, ``60Hz``); FormatError if there is none."""
    found = re.search(r"([0-9]+(?:\.[0-9]*)?)\s*hz", text or "", re.IGNORECASE)
    if found is None:
        raise FormatError(f"cannot read '{p}': no sample rate ({what}); re-export with the header")
    rate = float(found.group(1))
    check_rate(rate, str(p))
    return rate


# --- orientations -------------------------------------------------------------------------------

def _unit_quats(p: Path, q: np.ndarray, rows: list[tuple[int, list[str]]]) -> np.ndarray:
    """Quaternions renormalised when within 1 % of unit length; FormatError naming the first that is not."""
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > _UNIT_TOL)
    if bad.size:
        k = int(bad[0])
        raise FormatError(f"cannot read '{p}': line {rows[k][0]}: the quaternion has norm {norm[k]:.4f}, more than "
                          "1 % from 1; the orientation columns are corrupt")
    return _continuous(q / norm[:, None])


def _matrix_quats(p: Path, m: np.ndarray, rows: list[tuple[int, list[str]]]) -> np.ndarray:
    """Row-major 3×3 matrices (N, 9), sensor → world, as quaternions; FormatError naming the first
    row that is not a rotation (orthonormal within 1 %, determinant +1)."""
    r = m.reshape(-1, 3, 3)
    off = np.abs(np.einsum("nki,nkj->nij", r, r) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(r)
    bad = np.flatnonzero((off > _UNIT_TOL) | (np.abs(det - 1.0) > _UNIT_TOL))
    if bad.size:
        k = int(bad[0])
        raise FormatError(f"cannot read '{p}': line {rows[k][0]}: the orientation matrix is not a rotation "
                          f"(determinant {det[k]:.4f}); the Mat columns are corrupt")
    return _continuous(matrix_to_quat(r))


def _continuous(q: np.ndarray) -> np.ndarray:
    """``q`` with signs flipped so that consecutive quaternions have a non-negative dot product
    (q and -q are one rotation; interpolation and filtering need the continuous choice)."""
    if len(q) < 2:
        return q
    flips = np.where(np.sum(q[1:] * q[:-1], axis=1) < 0, -1.0, 1.0)
    return q * np.concatenate([[1.0], np.cumprod(flips)])[:, None]


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation (N, 4) from ``q0`` (u = 0) to ``q1`` (u = 1) along the shorter arc."""
    d = np.sum(q0 * q1, axis=1)
    q1 = np.where(d[:, None] < 0, -q1, q1)
    theta = np.arccos(np.clip(np.abs(d), 0.0, 1.0))
    s = np.sin(theta)
    small = s < 1e-9
    safe = np.where(small, 1.0, s)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# --- Xsens MT Manager text export ---------------------------------------------------------------

def _read_mtmanager(p: Path, sensor_id: str) -> _Raw:
    """One MT Manager export: ``//`` comments (``Update Rate`` or ``Sample rate``), a tab-separated
    header naming ``PacketCounter`` (or ``Counter``), orientation as ``Quat_*`` or ``Mat[r][c]``,
    optional ``Acc_*`` and ``FreeAcc_*``.  A row whose data cells are all empty is a lost packet."""
    lines = read_text(p, errors="replace").splitlines()
    head = _mt_header_index(lines)
    if head is None:
        raise FormatError(f"cannot read '{p}': no column header naming PacketCounter; export it from MT Manager "
                          "with the packet counter")
    rate = _rate(p, next((line for line in lines[:head] if re.search(r"rate\s*:", line, re.I)), None),
                 "a '// Update Rate: 100.0Hz' line")
    header = _header(lines[head], "\t")
    counter = _columns(header, ("PacketCounter",)) or _columns(header, ("Counter",))  # one is, by _mt_header_index
    quat = _group(p, header, _QUAT_COLUMNS[0]) or _group(p, header, _QUAT_COLUMNS[1])
    mat = _group(p, header, _MAT_COLUMNS)
    if quat is None and mat is None:
        raise FormatError(f"cannot read '{p}': no orientation columns (Quat_w..Quat_z or Mat[1][1]..Mat[3][3]); "
                          "export orientation as quaternion or rotation matrix")
    acc = _group(p, header, ("Acc_X", "Acc_Y", "Acc_Z"))
    free = _group(p, header, ("FreeAcc_X", "FreeAcc_Y", "FreeAcc_Z"))
    orient = quat or mat
    data_idx = orient + (acc or []) + (free or [])
    rows = _rows(lines, head + 1, "\t")
    kept = [r for r in rows if not _lost_packet(r[1], data_idx)]
    if not kept:
        raise FormatError(f"cannot read '{p}': no data rows after the header; the export is empty or truncated")
    values = _numbers(p, kept, counter + data_idx, header)
    counters = _unwrap(p, values[:, 0], _COUNTER_MOD, kept, header[counter[0]])
    o, acc_v, free_v = _blocks(values[:, 1:], [orient, acc, free])
    quats = _unit_quats(p, o, kept) if quat else _matrix_quats(p, o, kept)
    meta = {"file": str(p), "rows": len(kept), "empty_rows": len(rows) - len(kept),
            "orientation_from": "quat" if quat else "matrix"}
    return _Raw(sensor_id, quats, acc_v, free_v, counters, counters, rate, _COUNTER_MOD, rate, meta)


def _blocks(values: np.ndarray, groups: list[list[int] | None]) -> list[np.ndarray | None]:
    """``values``' columns cut into one block per column group, in order (None for an absent group)."""
    out, at = [], 0
    for group in groups:
        out.append(values[:, at:at + len(group)] if group else None)
        at += len(group) if group else 0
    return out


def _lost_packet(cells: list[str], data_idx: list[int]) -> bool:
    """A full-width row with every data cell empty: MT Manager's placeholder for a lost packet
    (a row cut short is a truncated file instead, and :func:`_numbers` says so)."""
    return len(cells) > max(data_idx) and all(not cells[i].strip() for i in data_idx)


# --- Xsens DOT CSV ------------------------------------------------------------------------------

def _read_dot(p: Path, sensor_id: str) -> _Raw:
    """One DOT CSV: ``sep=,``, ``Key:,value`` lines (``DeviceTag``, ``OutputRate:,60Hz``...), then
    ``PacketCounter,SampleTimeFine,Quat_W..Z[,FreeAcc_X..Z][,Acc_X..Z],...`` rows."""
    lines = read_text(p, errors="replace").splitlines()
    head = _dot_header_index(lines)
    if head is None:
        raise FormatError(f"cannot read '{p}': no 'PacketCounter,SampleTimeFine,...' header line; export it "
                          "from the Xsens DOT app")
    info = _dot_info(lines[:head])
    rate = _rate(p, info.get("outputrate"), "an 'OutputRate:,60Hz' line")
    header = _header(lines[head], ",")
    quat = _group(p, header, ("Quat_W", "Quat_X", "Quat_Y", "Quat_Z"))
    if quat is None:
        raise FormatError(f"cannot read '{p}': no Quat_W..Quat_Z columns; record in a quaternion mode")
    free = _group(p, header, ("FreeAcc_X", "FreeAcc_Y", "FreeAcc_Z"))
    acc = _group(p, header, ("Acc_X", "Acc_Y", "Acc_Z"))
    clock_idx = _columns(header, ("PacketCounter", "SampleTimeFine"))
    rows = _rows(lines, head + 1, ",")
    if not rows:
        raise FormatError(f"cannot read '{p}': no data rows after the header; the file is empty or truncated")
    values = _numbers(p, rows, clock_idx + quat + (free or []) + (acc or []), header)
    counters = _unwrap(p, values[:, 0], _COUNTER_MOD, rows, "PacketCounter")
    clock = _unwrap(p, values[:, 1], _STF_MOD, rows, "SampleTimeFine")
    q, free_v, acc_v = _blocks(values[:, 2:], [quat, free, acc])
    quats = _unit_quats(p, q, rows)
    meta = {"file": str(p), "rows": len(rows), "device_tag": info.get("devicetag"),
            "sync_status": info.get("syncstatus"), "start_time": info.get("starttime"),
            "first_sample_time_fine": int(clock[0])}
    return _Raw(sensor_id, quats, acc_v, free_v, counters, clock, 1e6, _STF_MOD, rate, meta)


def _dot_info(lines: list[str]) -> dict[str, str]:
    """The ``Key:,value`` metadata lines, keys lower-cased without spaces or the colon."""
    info = {}
    for line in lines:
        key, sep, value = line.partition(",")
        if sep and key.strip().endswith(":"):
            info[key.strip().rstrip(":").replace(" ", "").lower()] = value.strip()
    return info


# --- OpenSim orientation .sto -------------------------------------------------------------------

def _read_sto(p: Path, mapping: str | Path | None) -> ImuRecordingSet:
    """An OpenSense orientation table: header lines up to ``endheader`` (``DataRate=100.000000``),
    ``time`` and ``<body>_imu`` columns, each cell ``w,x,y,z``, taken unchanged as Xsens sensor
    orientations (XsensDataReader writes them so; only IMUPlacer turns them to Y up).  Times start
    at 0 (the file's first time is ``meta['time_offset_s']``).  Segments come from the column
    names; a given ``mapping`` turns them back into sensor ids (``name_in_model`` → sensor)."""
    lines = read_text(p, errors="replace").splitlines()
    end = next((i for i, line in enumerate(lines) if line.strip().lower() == "endheader"), None)
    if end is None or end + 1 >= len(lines):
        raise FormatError(f"cannot read '{p}': no 'endheader' line followed by column names; not an OpenSim .sto")
    labels = _header(lines[end + 1], "\t")
    if labels[0].lower() != "time" or len(labels) < 2:
        raise FormatError(f"cannot read '{p}': line {end + 2} must name 'time' and orientation columns")
    rows = _rows(lines, end + 2, "\t")
    if not rows:
        raise FormatError(f"cannot read '{p}': no data rows after the column names; the file is truncated")
    times, quats = _sto_cells(p, rows, labels)
    header = {k.strip(): v.strip() for k, sep, v in (line.partition("=") for line in lines[:end]) if sep}
    rate = float(header["DataRate"]) if _is_number(header.get("DataRate")) else rate_from_times(times)
    check_timing(times, rate, str(p))
    ids = _sto_sensor_ids(labels[1:], mapping)
    tracks = [_sto_track(label, ids[label], times - times[0], quats[:, j], rate, p)
              for j, label in enumerate(labels[1:])]
    _check_unique_segments(tracks, p)
    meta = {"mapping": str(mapping) if mapping is not None else None, "segments_from": "column names",
            "time_offset_s": float(times[0]), "files": [p.name],
            "unmapped": [t.sensor_id for t in tracks if t.segment is None]}
    return ImuRecordingSet(tracks, rate, "opensim-sto", str(p), meta)


def _is_number(text: str | None) -> bool:
    try:
        return text is not None and np.isfinite(float(text))
    except ValueError:
        return False


def _sto_cells(p: Path, rows: list[tuple[int, list[str]]], labels: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Times (N,) and quaternions (N, columns, 4), every cell checked (four numbers, unit within 1 %)."""
    flat: list[list[str]] = []
    for n, cells in rows:
        if len(cells) < len(labels):
            raise FormatError(f"cannot read '{p}': line {n} has {len(cells)} cells but {len(labels)} columns; "
                              "the file is truncated or corrupt (remove the line)")
        parts = [cells[0]]
        for j, cell in enumerate(cells[1:len(labels)], start=1):
            q = cell.split(",")
            if len(q) != 4:
                raise FormatError(f"cannot read '{p}': line {n}, column {labels[j]}: '{cell.strip()[:60]}' is not "
                                  "four comma-separated numbers (w,x,y,z); fix the cell")
            parts.extend(q)
        flat.append(parts)
    # each row as one cell per number, so _numbers can name a bad one by its line
    width = 1 + 4 * (len(labels) - 1)
    names = [labels[0]] + [f"{lab}[{k}]" for lab in labels[1:] for k in "wxyz"]
    values = _numbers(p, [(n, cells) for (n, _), cells in zip(rows, flat)], list(range(width)), names)
    q = values[:, 1:].reshape(len(rows), len(labels) - 1, 4)
    unit = np.stack([_unit_quats(p, q[:, j], rows) for j in range(q.shape[1])], axis=1)
    return values[:, 0], unit


def _sto_sensor_ids(labels: list[str], mapping: str | Path | None) -> dict[str, str]:
    """Column label → sensor id: the mapping's sensor for that ``name_in_model``, else the label."""
    if mapping is None:
        return {label: label for label in labels}
    found = _read_mapping(Path(mapping))
    by_model = {model.lower(): key for key, (_, model) in found.sensors.items()}
    return {label: by_model.get(label.lower(), label) for label in labels}


def _sto_track(label: str, sensor_id: str, times: np.ndarray, quats: np.ndarray, rate_hz: float,
               p: Path) -> SensorTrack:
    steps = np.round(np.diff(times) * rate_hz).astype(np.int64)
    meta = {"file": str(p), "rows": len(times), "column": label, **_loss(steps)}
    return SensorTrack(sensor_id, _model_segment(label), times, quats, None, None, None, meta)


# --- alignment ----------------------------------------------------------------------------------

def _mapped_tracks(rec: ImuRecordingSet) -> list[SensorTrack]:
    """The tracks with a segment; FormatError when there are none, one is empty, or two share a segment."""
    mapped = [t for t in rec.tracks if t.segment is not None]
    if not mapped:
        raise FormatError(f"cannot align '{rec.source}': no sensor is on a known segment; give a sensor "
                          "mapping (--mapping XML, an OpenSense XsensDataReaderSettings file)")
    empty = next((t.sensor_id for t in mapped if len(t.times) == 0), None)
    if empty is not None:
        raise FormatError(f"cannot align '{rec.source}': sensor '{empty}' has no samples; remove it")
    _check_unique_segments(mapped, rec.source)
    return mapped


def _overlap_grid(rec: ImuRecordingSet, mapped: list[SensorTrack]) -> np.ndarray:
    """Grid times at the recording rate from the latest first sample to the earliest last one."""
    start = max(float(t.times[0]) for t in mapped)
    end = min(float(t.times[-1]) for t in mapped)
    if end < start:
        raise FormatError(f"cannot align '{rec.source}': the mapped sensors never record at the same time "
                          f"(one starts at {start:.3f} s, another ends at {end:.3f} s); use files of one trial")
    n = int(np.floor((end - start) * rec.rate_hz + 0.01)) + 1
    longest = max(len(t.times) for t in mapped)
    if n > 20 * longest + 20:
        raise FormatError(f"cannot align '{rec.source}': the sensors span {end - start:.0f} s but hold at most "
                          f"{longest} samples each; their counters or times are corrupt")
    return start + np.arange(n) / rec.rate_hz


def _packet_steps(track: SensorTrack, rate_hz: float) -> np.ndarray:
    """Packets from each sample to the next: by counter, else by time."""
    if track.counters is not None:
        return np.diff(track.counters)
    return np.round(np.diff(track.times) * rate_hz).astype(np.int64)


def _resample(track: SensorTrack, grid: np.ndarray, rate_hz: float,
              max_missing: int) -> tuple[np.ndarray, dict[str, int]]:
    """The track's quaternions at ``grid`` (a sample within 1 % of a period of a grid time is
    taken as is; between two samples, slerp when at most ``max_missing`` packets were lost
    there) and the loss counts."""
    t, tol = track.times, 0.01 / rate_hz
    k = np.searchsorted(t, grid + tol, side="right") - 1
    known = k >= 0
    k = np.clip(k, 0, len(t) - 1)
    k1 = np.minimum(k + 1, len(t) - 1)
    exact = known & (np.abs(grid - t[k]) <= tol)
    steps = _packet_steps(track, rate_hz)
    step_at = np.append(steps, 1)[k]
    between = known & ~exact & (k < len(t) - 1)
    fill = between & (step_at - 1 <= max_missing)
    out = np.full((len(grid), 4), np.nan)
    out[exact] = track.quats[k[exact]]
    u = (grid[fill] - t[k[fill]]) / (t[k1[fill]] - t[k[fill]])
    out[fill] = _slerp(track.quats[k[fill]], track.quats[k1[fill]], u)
    counts = {**_loss(steps), "bridged": int(np.sum(fill & (step_at > 1))), "left": int(np.sum(~exact & ~fill))}
    return out, counts
