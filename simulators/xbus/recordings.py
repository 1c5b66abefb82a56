"""IMU recordings the Xbus simulator can stream: BROAD HDF5, Xsens text exports, or optical files.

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
