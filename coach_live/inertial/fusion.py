"""Orientation of each inertial sensor: the device's own quaternion, or an AHRS filter on its signals.

``Madgwick`` (the default) is our own vectorised implementation of Madgwick's gradient-descent
MARG filter (Madgwick 2010), stepping every sensor of a suit in one set of numpy operations (a
17-sensor suit at 240 Hz has no time for 17 Python filter objects); it is tested against
``ahrs.filters.Madgwick``.  Mahony and EKF come from ``ahrs``.  Step sizes come from the data's own
timestamps, never from a nominal rate.  Every estimate is returned in ENU (Z up).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from coach_live.errors import ConfigError
from coach_live.model import ImuSample

from .rotations import NWU_TO_ENU, matrix_to_quat, quat_conj, quat_mul, quat_to_matrix

FILTERS: tuple[str, ...] = ("madgwick", "mahony", "ekf")
#: Default gains, tuned on BROAD trial 02 (see tests/test_inertial_fusion.py and the bench).
DEFAULT_GAINS: dict[str, float] = {"madgwick": 0.08, "mahony": 1.0, "ekf": 0.3}
_Q_NWU_TO_ENU = matrix_to_quat(NWU_TO_ENU)
#: q ↦ q_NWU→ENU ⊗ q as a matrix acting on row vectors (one matmul for a whole suit).
_LEFT_NWU_TO_ENU = quat_mul(_Q_NWU_TO_ENU, np.eye(4))
_MAX_DT = 0.5  # a longer gap (reconnect) restarts integration instead of one huge step


def _shows_up(acc: np.ndarray) -> bool:
    """Whether an accelerometer reading can tell which way is up (not zero, norm finite)."""
    return 0.0 < float(np.linalg.norm(acc)) < math.inf


def initial_orientation(acc: np.ndarray, mag: np.ndarray | None = None) -> np.ndarray:
    """Sensor-to-ENU quaternion from one accelerometer (and magnetometer) reading (TRIAD)."""
    acc = np.asarray(acc, dtype=np.float64)
    up = acc / np.linalg.norm(acc)
    if mag is not None and np.linalg.norm(np.cross(mag, up)) > 1e-9:
        east = np.cross(np.asarray(mag, dtype=np.float64), up)
    else:
        ref = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        east = np.cross(np.cross(up, ref), up)
    east /= np.linalg.norm(east)
    north = np.cross(up, east)
    return matrix_to_quat(np.stack([east, north, up]))  # rows: world axes in sensor coordinates


def _quadratic_forms() -> tuple[np.ndarray, np.ndarray]:
    """Symmetric 4×4 matrices M with f(q) = qᵀMq + c for the rows of Madgwick's objective.

    ``GRAV[k]`` gives the k-th component of R(q)ᵀ·(0,0,1) (the gravity rows, also the ``bz``
    part of the field rows) and ``NORTH[k]`` that of R(q)ᵀ·(1,0,0) (the ``bx`` part), written
    as Madgwick does (eq. 25, 29), so that ∂f/∂q = 2Mq is exactly his Jacobian (eq. 26, 30).
    """
    w, x, y, z = range(4)
    grav = np.zeros((3, 4, 4))
    north = np.zeros((3, 4, 4))

    def put(m, i, j, v):
        m[i, j] += v / (1 if i == j else 2)
        if i != j:
            m[j, i] += v / 2

    put(grav[0], x, z, 2), put(grav[0], w, y, -2)          # 2(xz − wy)
    put(grav[1], w, x, 2), put(grav[1], y, z, 2)           # 2(wx + yz)
    put(grav[2], x, x, -2), put(grav[2], y, y, -2)         # 1 − 2x² − 2y²
    put(north[0], y, y, -2), put(north[0], z, z, -2)       # 1 − 2y² − 2z²
    put(north[1], x, y, 2), put(north[1], w, z, -2)        # 2(xy − wz)
    put(north[2], w, y, 2), put(north[2], x, z, 2)         # 2(wy + xz)
    return grav, north


_GRAV, _NORTH = _quadratic_forms()
_GRAV_T, _NORTH_T = _GRAV.reshape(12, 4).T, _NORTH.reshape(12, 4).T  # q @ X_T → all M_k q at once
_GRAV_C = np.array([0.0, 0.0, 1.0])
_NORTH_C = np.array([1.0, 0.0, 0.0])


def madgwick_step(q: np.ndarray, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray | None,
                  dt: np.ndarray, beta: float) -> np.ndarray:
    """One Madgwick MARG step for N sensors at once: q (N,4) sensor→NWU, signals (N,3), dt (N,).

    Each objective row is a quadratic form in q, so the objective and its gradient Jᵀf come from
    a few batched products for the whole suit (Madgwick 2010, eqs. 25–34).  Rows whose
    magnetometer is all zero (or ``mag`` None) take the gravity-only (IMU) step.
    """
    an = np.sqrt(np.einsum("ij,ij->i", acc, acc))
    ok = an > 0
    a = acc / np.where(ok, an, 1.0)[:, None]
    gq = (q @ _GRAV_T).reshape(-1, 3, 4)                   # (N,3,4): M_k q
    qgq = (gq @ q[:, :, None])[:, :, 0]                     # qᵀ M_k q
    fg = qgq + _GRAV_C - a                                  # gravity rows of f
    coef_g = fg
    grad_n = None
    if mag is not None:
        mn = np.sqrt(np.einsum("ij,ij->i", mag, mag))
        mok = (mn > 0).astype(np.float64)
        m = mag / np.where(mn > 0, mn, 1.0)[:, None]
        h = np.einsum("nij,nj->ni", quat_to_matrix(q), m)  # the field in the earth frame
        bx = np.sqrt(h[:, 0] ** 2 + h[:, 1] ** 2)[:, None]
        bz = h[:, 2:3]
        nq = (q @ _NORTH_T).reshape(-1, 3, 4)
        fb = bx * ((nq @ q[:, :, None])[:, :, 0] + _NORTH_C) + bz * (qgq + _GRAV_C) - m
        fb *= mok[:, None]
        coef_g = fg + bz * fb
        grad_n = ((bx * fb)[:, None, :] @ nq)[:, 0]
    grad = (coef_g[:, None, :] @ gq)[:, 0]
    if grad_n is not None:
        grad += grad_n
    grad *= 2.0
    gn = np.sqrt(np.einsum("ij,ij->i", grad, grad))
    use = ok & (gn > 0)
    k = np.where(use, beta / np.where(use, gn, 1.0), 0.0)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    gx, gy, gz = gyr[:, 0], gyr[:, 1], gyr[:, 2]
    qdot = 0.5 * np.stack([-x * gx - y * gy - z * gz, w * gx + y * gz - z * gy,
                           w * gy - x * gz + z * gx, w * gz + x * gy - y * gx], -1) - k[:, None] * grad
    out = q + qdot * dt[:, None]
    # normalised after scaling by the largest component, so that a huge but finite rate (a
    # corrupt sample that passed as finite) cannot overflow the norm; a step that is not
    # finite even so is skipped (the orientation holds) instead of turning NaN for good
    big = np.max(np.abs(out), axis=1)
    ok_step = np.isfinite(big) & (big > 0)
    out = out / np.where(ok_step, big, 1.0)[:, None]
    out = out / np.sqrt(np.einsum("ij,ij->i", out, out))[:, None]
    return np.where(ok_step[:, None], out, q)


class SuitMadgwick:
    """Madgwick filters for N sensors stepped together; orientations as sensor→ENU quaternions."""

    def __init__(self, n: int, beta: float = DEFAULT_GAINS["madgwick"]) -> None:
        self.beta = float(beta)
        self.q_nwu = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self.started = np.zeros(n, dtype=bool)
        self.last_t = np.zeros(n)

    def update(self, t: np.ndarray, gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray | None) -> np.ndarray:
        """Advance every sensor to its sample time ``t`` (N,); returns (N,4) sensor→ENU."""
        t = np.asarray(t, dtype=np.float64)
        new = ~self.started
        if new.any():
            for i in np.flatnonzero(new):
                if not _shows_up(acc[i]):  # no gravity reading yet (an IMU that reads zeros):
                    continue               # start at the first one that shows which way is up
                q_enu = initial_orientation(acc[i], None if mag is None else mag[i])
                self.q_nwu[i] = quat_mul(quat_conj(_Q_NWU_TO_ENU), q_enu)
                self.started[i] = True
        dt = t - self.last_t
        dt = np.where(new | (dt <= 0) | (dt > _MAX_DT), 0.0, dt)
        self.last_t = t
        self.q_nwu = madgwick_step(self.q_nwu, gyr, acc, mag, dt, self.beta)
        return self.q_nwu @ _LEFT_NWU_TO_ENU


class OrientationFilter:
    """One sensor's orientation: the device quaternion when the sample has one, else a filter."""

    def __init__(self, method: str = "madgwick", gain: float | None = None) -> None:
        if method not in FILTERS:
            raise ConfigError(f"unknown orientation filter '{method}'; choose one of {', '.join(FILTERS)}")
        self.method = method
        self.gain = DEFAULT_GAINS[method] if gain is None else float(gain)
        self.q: np.ndarray | None = None  # sensor→ENU
        self._q_int: np.ndarray | None = None  # ahrs filter state (ENU)
        self._last_t: float | None = None
        self._impl = None  # the EKF is built at the first sample, when the local magnetic dip is known
        if method == "madgwick":
            self._impl = SuitMadgwick(1, self.gain)
        elif method == "mahony":
            from ahrs.filters import Mahony
            self._impl = Mahony(k_P=self.gain, k_I=0.1 * self.gain)

    def update(self, sample: ImuSample) -> np.ndarray:
        """Orientation (w, x, y, z, sensor→ENU) after ``sample``."""
        if sample.quat is not None:
            self.q = np.asarray(sample.quat, dtype=np.float64)
            self._last_t = sample.time_s
            return self.q
        if sample.acc is None or sample.gyr is None:
            raise ValueError(f"sensor '{sample.sensor_id}' sent neither a quaternion nor acc+gyro")
        acc, gyr = np.asarray(sample.acc, float), np.asarray(sample.gyr, float)
        mag = None if sample.mag is None else np.asarray(sample.mag, float)
        if self.method == "madgwick":
            q = self._impl.update(np.array([sample.time_s]), gyr[None], acc[None],
                                  None if mag is None else mag[None])[0]
            self.q = q
            return q
        dt = None if self._last_t is None else sample.time_s - self._last_t
        self._last_t = sample.time_s
        if self._q_int is None or dt is None or dt <= 0 or dt > _MAX_DT:
            if _shows_up(acc):
                self._q_int = initial_orientation(acc, mag)
                if self.method == "ekf" and self._impl is None:
                    self._impl = _make_ekf(acc, mag, self.gain)
            elif self._q_int is None:  # no gravity reading yet: level until one arrives
                self._last_t = None
                self.q = np.array([1.0, 0.0, 0.0, 0.0])
                return self.q
        else:
            f = self._impl
            if self.method == "mahony":
                self._q_int = (f.updateMARG(self._q_int, gyr, acc, mag, dt=dt) if mag is not None
                               else f.updateIMU(self._q_int, gyr, acc, dt=dt))
            else:
                f.Dt = dt
                # ahrs' EKF models the accelerometer as measuring gravity, not specific force
                self._q_int = f.update(self._q_int, gyr, -acc, mag, dt=dt)
        self.q = self._q_int
        return self.q


def _make_ekf(acc: np.ndarray, mag: np.ndarray | None, gain: float):
    """ahrs' EKF in ENU, with the magnetic reference (dip angle) taken from the first reading."""
    from ahrs.filters import EKF
    kwargs = {}
    if mag is not None:
        up = acc / np.linalg.norm(acc)
        m = mag / np.linalg.norm(mag)
        kwargs["magnetic_ref"] = float(np.degrees(np.arcsin(np.clip(-np.dot(m, up), -1, 1))))
    f = EKF(frame="ENU", noises=[0.3 ** 2, 0.5 ** 2 * gain, 0.8 ** 2 * gain], **kwargs)
    f.mag = None if mag is None else np.zeros((1, 3))  # tells ahrs to include the magnetometer model
    return f


def filter_recording(times: Sequence[float], gyr: np.ndarray, acc: np.ndarray, mag: np.ndarray | None,
                     method: str = "madgwick", gain: float | None = None) -> np.ndarray:
    """Run one filter over a whole recording; returns (T, 4) sensor→ENU quaternions."""
    if method == "madgwick":  # straight on the arrays: no per-sample objects
        suit = SuitMadgwick(1, DEFAULT_GAINS["madgwick"] if gain is None else gain)
        t = np.asarray(times, dtype=np.float64)
        return np.concatenate([suit.update(t[k:k + 1], gyr[k:k + 1], acc[k:k + 1],
                                           None if mag is None else mag[k:k + 1]) for k in range(len(t))])
    f = OrientationFilter(method, gain)
    out = np.empty((len(times), 4))
    for k, t in enumerate(times):
        out[k] = f.update(ImuSample("s", float(t), 0, acc=acc[k], gyr=gyr[k],
                                    mag=None if mag is None else mag[k]))
    return out
