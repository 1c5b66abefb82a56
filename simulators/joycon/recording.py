"""Real IMU recordings as the signal source of the simulated HID controllers.

Reads the accelerometer and gyroscope of one sensor from the recordings in ``shared/data/imu``:
x-io Fusion CSV (``Time (s)``, gyro in deg/s, acc in g), Xsens text exports (tab-separated,
``// Sample rate: …Hz`` header, ``Acc_*`` m/s², ``Gyr_*`` rad/s) and BROAD HDF5 (``imu_acc``,
``imu_gyr``, ``sampling_rate``).  Everything is converted to SI (m/s², rad/s) and can be
sampled at any time by linear interpolation, which is how a device running at 200 Hz or 250 Hz
replays a 50–285 Hz recording.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coach_live.errors import FormatError

G = 9.80665


@dataclass
class ImuRecording:
    """Accelerometer (m/s²) and gyroscope (rad/s) of one sensor, (N, 3) each, at ``times`` (s)."""

    times: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    source: str = ""

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def at(self, t: np.ndarray, loop: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Signals at times ``t`` (s from the start), interpolated; beyond the end they hold or loop."""
        t = np.asarray(t, float)
        if loop and self.duration > 0:
            t = np.mod(t, self.duration)
        tt = self.times - self.times[0]
        acc = np.stack([np.interp(t, tt, self.acc[:, i]) for i in range(3)], axis=-1)
        gyr = np.stack([np.interp(t, tt, self.gyr[:, i]) for i in range(3)], axis=-1)
        return acc, gyr


def load_imu_recording(path: str | Path) -> ImuRecording:
    """Load one sensor's acc/gyr from a supported recording (see module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"cannot read IMU recording '{path}': no such file; pass a recording from "
                          "shared/data/imu (e.g. xio-fusion/sensor_data.csv)")
    if path.suffix.lower() in (".h5", ".hdf5"):
        rec = _load_broad(path)
    else:
        with open(path, newline="", errors="replace") as fh:
            head = fh.read(4096)
        if head.startswith("//") or "\tAcc_X" in head:
            rec = _load_xsens_text(path)
        elif "Time (s)" in head and "Gyroscope X" in head:
            rec = _load_xio_csv(path)
        else:
            raise FormatError(f"cannot read IMU recording '{path}': unknown layout; use an x-io Fusion "
                              "CSV, an Xsens text export or a BROAD .hdf5 file")
    finite = np.isfinite(rec.acc).all(axis=1) & np.isfinite(rec.gyr).all(axis=1) & np.isfinite(rec.times)
    if finite.sum() < 2:
        raise FormatError(f"IMU recording '{path}' holds fewer than 2 complete acc/gyro samples")
    return ImuRecording(rec.times[finite], rec.acc[finite], rec.gyr[finite], str(path))


def _load_xio_csv(path: Path) -> ImuRecording:
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader)]
        rows = np.array([[float(v) for v in row] for row in reader if row], dtype=float)
    col = {h: i for i, h in enumerate(header)}
    try:
        gyr = rows[:, [col[f"Gyroscope {a} (deg/s)"] for a in "XYZ"]] * (math.pi / 180.0)
        acc = rows[:, [col[f"Accelerometer {a} (g)"] for a in "XYZ"]] * G
        times = rows[:, col["Time (s)"]]
    except KeyError as exc:
        raise FormatError(f"x-io CSV '{path}' lacks column {exc}; expected Time (s), "
                          "Gyroscope X (deg/s)…, Accelerometer X (g)…") from exc
    return ImuRecording(times, acc, gyr)


def _load_xsens_text(path: Path) -> ImuRecording:
    rate = None
    header: list[str] | None = None
    rows = []
    with open(path, errors="replace") as fh:
        for line in fh:
            if line.startswith("//"):
                m = re.search(r"Sample rate:\s*([0-9.]+)", line)
                rate = float(m.group(1)) if m else rate
            elif header is None:
                header = line.split()
            elif line.strip():
                rows.append([float(v) for v in line.split()])
    if header is None or not rows:
        raise FormatError(f"Xsens text '{path}' has no data rows")
    data = np.array(rows, dtype=float)
    col = {h: i for i, h in enumerate(header)}
    try:
        acc = data[:, [col[f"Acc_{a}"] for a in "XYZ"]]
        gyr = data[:, [col[f"Gyr_{a}"] for a in "XYZ"]]
    except KeyError as exc:
        raise FormatError(f"Xsens text '{path}' lacks column {exc}; it needs Acc_X/Y/Z and Gyr_X/Y/Z") from exc
    if rate is None:
        raise FormatError(f"Xsens text '{path}' has no '// Sample rate: …Hz' header line")
    if "Counter" in col:
        times = (data[:, col["Counter"]] - data[0, col["Counter"]]) / rate
    else:
        times = np.arange(len(data)) / rate
    return ImuRecording(times, acc, gyr)


def _load_broad(path: Path) -> ImuRecording:
    import h5py

    with h5py.File(path, "r") as f:
        rate = float(np.asarray(f.attrs["sampling_rate"]))
        acc = np.asarray(f["imu_acc"], dtype=float)
        gyr = np.asarray(f["imu_gyr"], dtype=float)
    return ImuRecording(np.arange(len(acc)) / rate, acc, gyr)
