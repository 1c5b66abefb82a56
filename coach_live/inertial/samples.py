"""The check every IMU sample passes where it enters coach_live (the drivers' decode paths).

A device quaternion is a unit quaternion by definition; one that is not says the message was
damaged on the way or the device is confused, and fed to the body model it scales and shears
every segment it touches (``quat_to_matrix`` normalises, so a zero or NaN quaternion would turn
into NaN joint centres).  :func:`check_sample` therefore renormalises a quaternion whose norm is
within :data:`QUAT_NORM_TOLERANCE` of 1 (float32 and fixed-point rounding, a few parts per
million on a real MTi) and refuses the sample otherwise, as it refuses non-finite signals or
sample times; the drivers count what it refuses as decode errors and drop it.  A sample must
also carry what the orientation filter needs: a quaternion, or both accelerometer and gyroscope
(an Xbus message that holds neither, e.g. only counters, would otherwise stop the driver with a
ValueError from the filter).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import DecodeError
from ..model import ImuSample

#: How far the norm of a device quaternion may be from 1 and still be renormalised (1 %).
QUAT_NORM_TOLERANCE = 0.01


def check_sample(sample: ImuSample) -> ImuSample:
    """``sample`` with its quaternion renormalised; :class:`DecodeError` when its time, a signal
    or its quaternion is not finite, a signal is not a 3-vector, the quaternion is not unit
    within :data:`QUAT_NORM_TOLERANCE`, or it has neither a quaternion nor acc and gyr."""
    where = f"IMU sample from '{sample.sensor_id}'"
    if not math.isfinite(sample.time_s):
        raise DecodeError(f"{where} has sample time {sample.time_s!r}; dropped")
    if sample.quat is None and (sample.acc is None or sample.gyr is None):
        raise DecodeError(f"{where} has neither a quaternion nor accelerometer and gyroscope readings "
                          "(check the device's output configuration); dropped")
    for name in ("acc", "gyr", "mag"):
        value = getattr(sample, name)
        if value is None:
            continue
        vec = np.asarray(value, dtype=np.float64)
        if vec.shape != (3,) or not np.isfinite(vec).all():
            raise DecodeError(f"{where} has {name} {vec.tolist()!r}; expected three finite numbers; dropped")
    if sample.quat is not None:
        q = np.asarray(sample.quat, dtype=np.float64)
        norm = float(np.sqrt(q @ q)) if q.shape == (4,) else math.nan
        if not abs(norm - 1.0) <= QUAT_NORM_TOLERANCE:  # also catches NaN and inf
            raise DecodeError(f"{where} has a quaternion of norm {norm:.6g} (not unit within "
                              f"{QUAT_NORM_TOLERANCE:g}); dropped")
        sample.quat = q / norm
    return sample
