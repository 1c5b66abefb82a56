"""IMU recordings the Xbus simulator can stream: BROAD HDF5, Xsens text exports, real suit
recordings (a folder of MT Manager exports or Xsens DOT CSVs, an OpenSim orientation ``.sto``:
:mod:`coach_live.io.imu_files`), or optical files.

Optical recordings (anything ``coach_live.io.load_motion`` reads) are turned into one synthetic
sensor per segment by :mod:`simulators.imu_synth`.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from coach_live.errors import ConfigError, FormatError
from coach_live.inertial.body import SEGMENTS
from simulators.imu_synth import LOWER_BODY_8, NoiseModel, ImuRecording, synthesize


def load_broad(path: Path) -> ImuRecording:
    """A BROAD trial: acc, gyro, mag at ``sampling_rate`` (no device orientation)."""
    try:
        import h5py
    except ImportError:
        raise FormatError(f"reading '{path}' needs h5py; install it with 'pip install h5py'") from None
    with h5py.File(path, "r") as f:
        missing = [k for k in ("imu_acc", "imu_gyr", "imu_mag") if k not in f]
        if missing or "sampling_rate" not in f.attrs:
            raise FormatError(f"'{path}' is not a BROAD trial (missing {', '.join(missing) or 'sampling_rate'})")
        acc, gyr, mag = (np.asarray(f[k], dtype=np.float64) for k in ("imu_acc", "imu_gyr", "imu_mag"))
        rate = float(f.attrs["sampling_rate"])
    return ImuRecording(path.stem, np.arange(len(acc)) / rate, acc, gyr, mag, None, meta={"source": "broad"})


def load_xsens_text(path: Path) -> ImuRecording:
    """An Xsens MT Manager text export with Acc/Gyr(/Mag/Quat) columns and a 'Sample rate' header."""
    lines = path.read_text(errors="replace").splitlines()
    rate = None
    header = None
    rows = []
    for line in lines:
        if line.startswith("//"):
            m = re.search(r"Sample rate:\s*([0-9.]+)", line)
            if m:
                rate = float(m.group(1))
            continue
        cells = line.rstrip("\t").split("\t")
        if header is None:
            header = cells
            continue
        if line.strip():
            rows.append([float(c) if c.strip() else np.nan for c in cells])
    if header is None or rate is None or not rows:
        raise FormatError(f"'{path}' is not an Xsens text export (needs a '// Sample rate' line and a header)")
    data = np.array(rows)
    col = {name: i for i, name in enumerate(header)}

    def grab(prefix: str, axes: str = "XYZ") -> np.ndarray | None:
        names = [f"{prefix}_{a}" for a in axes]
        return data[:, [col[n] for n in names]] if all(n in col for n in names) else None

    acc, gyr = grab("Acc"), grab("Gyr")
    if acc is None or gyr is None:
        raise FormatError(f"'{path}' has no Acc_X/Y/Z and Gyr_X/Y/Z columns; the simulator needs both")
    quat = None
    if all(f"Quat_{a}" in col for a in "wxyz"):
        quat = data[:, [col[f"Quat_{a}"] for a in "wxyz"]]
    return ImuRecording(path.stem, np.arange(len(data)) / rate, acc, gyr, grab("Mag"), quat,
                        meta={"source": "xsens-text"})


def load_recordings(path: str | Path, *, segments: tuple[str, ...] = LOWER_BODY_8,
                    noise: NoiseModel | None = None, quaternion: bool = True) -> list[ImuRecording]:
    """The sensor recordings in ``path`` (one for an IMU file, one per segment for optical data)."""
    p = Path(path)
    if not p.exists():
        raise FormatError(f"recording '{p}' does not exist; check the path")
    suffix = p.suffix.lower()
    if suffix in (".hdf5", ".h5"):
        return [load_broad(p)]
    if suffix == ".txt":
        return [load_xsens_text(p)]
    from coach_live.io.imu_files import is_imu_recording
    if p.is_dir() or suffix == ".sto" or (suffix == ".csv" and is_imu_recording(p)):
        return load_suit_recording(p)
    from coach_live.io import load_motion

    unknown = [s for s in segments if s not in SEGMENTS]
    if unknown:
        raise ConfigError(f"unknown segment(s) {', '.join(unknown)}; use some of {', '.join(SEGMENTS)}")
    motion = load_motion(p)
    try:
        syn = synthesize(motion, segments, noise=noise, quaternion=quaternion)
    except ValueError as exc:  # the motion has no joints for a segment asked for
        raise ConfigError(f"'{p}': {exc}; choose other segments with --segments") from None
    return list(syn.recordings.values())


def load_suit_recording(path: str | Path, mapping: str | Path | None = None) -> list[ImuRecording]:
    """A real multi-sensor recording as one :class:`ImuRecording` per mapped segment, on the
    recording's common grid (:func:`coach_live.io.imu_files.align_tracks`).

    The orientations are the file's, unchanged (short packet losses bridged by slerp); a sample
    still missing after that is an all-NaN row, which the virtual MTi does not send (the loss
    is replayed; a partly non-finite quaternion is sent, as a broken device would).  Signals the
    file lacks are derived so the device can stream a full MTData2 message: the angular rate
    (sensor frame) from successive orientations, the specific force from ``FreeAcc`` (DOT:
    world-frame, gravity removed) or as recorded (MT Manager ``Acc``), gravity's reaction alone
    where neither exists (a ``.sto``: the sensor as if it did not accelerate).  ``meta`` keeps
    the recording's gap counts.
    """
    from coach_live.io.imu_files import align_tracks, read_imu_recording

    rec = read_imu_recording(path, mapping)
    aligned = align_tracks(rec)
    tracks = {t.sensor_id: t for t in rec.tracks}
    out = []
    for segment, quats in aligned.quats.items():
        track = tracks[aligned.sensors[segment]]
        missing = ~np.isfinite(quats).all(axis=1)
        acc = _specific_force(track, aligned.times, quats)
        acc[missing] = np.nan
        out.append(ImuRecording(segment, aligned.times - aligned.times[0], acc,
                                _angular_rate(quats, aligned.rate_hz), None, quats,
                                meta={"source": rec.format, "sensor": track.sensor_id,
                                      "gaps": aligned.gaps[track.sensor_id]}))
    return out


def _angular_rate(quats: np.ndarray, rate_hz: float) -> np.ndarray:
    """(T, 3) sensor-frame angular rate (rad/s) from the rotation between successive samples
    (the last sample repeats the one before; NaN next to a missing sample)."""
    from coach_live.inertial.rotations import matrix_log, quat_to_matrix

    bad = ~np.isfinite(quats).all(axis=1)
    r = quat_to_matrix(np.where(bad[:, None], [1.0, 0.0, 0.0, 0.0], quats))
    step = matrix_log(np.transpose(r[:-1], (0, 2, 1)) @ r[1:]) * rate_hz
    gyr = np.vstack([step, step[-1:]]) if len(step) else np.zeros((len(quats), 3))
    gyr[bad | np.append(bad[1:], False)] = np.nan
    return gyr


def _specific_force(track, times: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """(T, 3) sensor-frame specific force at ``times``: the track's ``acc`` interpolated, else
    ``R^T (free_acc + g ẑ)`` from the world-frame free acceleration, else gravity's reaction alone."""
    from coach_live.inertial.rotations import quat_to_matrix
    from simulators.imu_synth import GRAVITY

    def at(values: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(times, track.times, values[:, i]) for i in range(3)], axis=1)

    if track.acc is not None:
        return at(track.acc)
    world = at(track.free_acc) if track.free_acc is not None else np.zeros((len(times), 3))
    world[:, 2] += GRAVITY
    r = quat_to_matrix(np.where(np.isfinite(quats).all(axis=1)[:, None], quats, [1.0, 0.0, 0.0, 0.0]))
    return np.einsum("tji,tj->ti", r, world)
