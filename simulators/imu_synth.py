"""Inertial signals synthesised from an optical recording (joint centres), for the IMU simulators.

For each chosen segment: the segment's anatomical frame comes from its joint centres (the same
definition the body model uses), a virtual sensor is strapped on with a fixed mounting rotation
and position, and the sensor's readings follow from its motion: specific force = acceleration −
gravity in the sensor frame, angular rate from the orientation change between samples, the Earth's
magnetic field in the sensor frame, and the orientation itself (as a device quaternion).  Noise,
constant bias and bias drift (random walk) are optional.

The recording is preceded by a calibration phase: ``still_s`` seconds in an N-pose (facing the
performer's initial heading, :attr:`Synthesis.heading`) and ``blend_s`` seconds of smooth
transition into the first frame, because real suits are calibrated the same way and a recording
rarely starts in a clean N-pose.  ``mounts`` straps the sensors on at any orientation
(:func:`random_mounts` draws them), as real users do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from coach_live.inertial.body import SEGMENTS, forward_kinematics, measure_offsets, segment_frames
from coach_live.inertial.rotations import (ENU_TO_YUP, heading_y, matrix_log, matrix_to_quat,
                                           quat_to_matrix, rot_y, rotvec_to_matrix)
from coach_live.model import Motion

GRAVITY = 9.81
#: Local geomagnetic field: magnitude (µT) and dip (rad, positive downwards), as in central Europe.
MAG_FIELD_UT, MAG_DIP = 49.0, np.radians(66.0)
LOWER_BODY_8: tuple[str, ...] = ("pelvis", "trunk", "r_thigh", "l_thigh", "r_shank", "l_shank",
                                 "r_foot", "l_foot")


@dataclass
class NoiseModel:
    """White noise σ, constant bias magnitude and bias random-walk σ per √s, per signal (SI units)."""

    acc_noise: float = 0.0
    gyr_noise: float = 0.0
    mag_noise: float = 0.0
    acc_bias: float = 0.0
    gyr_bias: float = 0.0
    gyr_drift: float = 0.0
    seed: int = 0

    @classmethod
    def realistic(cls, seed: int = 0) -> "NoiseModel":
        """Figures of a consumer/industrial MEMS IMU (about an MTi-3 or a Joy-Con)."""
        return cls(acc_noise=0.03, gyr_noise=0.003, mag_noise=0.3, acc_bias=0.05, gyr_bias=0.005,
                   gyr_drift=0.0005, seed=seed)


@dataclass
class ImuRecording:
    """One sensor's samples: times (T,), acc/gyr/mag (T,3) in the sensor frame, quat (T,4) ENU."""

    sensor_id: str
    times: np.ndarray
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray | None
    quat: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    @property
    def rate_hz(self) -> float:
        return float((len(self.times) - 1) / (self.times[-1] - self.times[0]))


@dataclass
class Synthesis:
    """Synthesised sensors, the offsets (segment lengths) used, and the motion they follow.

    ``reference`` holds the joint centres (the optical data after the calibration phase);
    ``rigid`` the same motion as a rigid-segment body with ``offsets`` would perform it (the
    segment frames of the data, constant lengths): what an exact inertial chain must reproduce.
    """

    recordings: dict[str, ImuRecording]
    offsets: dict[str, dict[str, np.ndarray]]
    reference: Motion
    calibration_s: float
    rigid: Motion | None = None
    #: the direction faced in the N-pose (rad about Y: the performer's right from +x)
    heading: float = 0.0


def default_mount(segment: str) -> np.ndarray:
    """A fixed, deliberately non-trivial sensor mounting per segment (sensor frame in segment frame).

    The pelvis sensor is only tilted about its x axis, keeping +x to the performer's right (the
    pelvis heading rule holds); the others are turned arbitrarily.
    """
    k = list(SEGMENTS).index(segment)
    if segment == "pelvis":
        return rotvec_to_matrix(np.array([0.3, 0.0, 0.0]))
    rng = np.random.default_rng(1000 + k)
    return rotvec_to_matrix(rng.normal(0.0, 0.8, 3))


def random_mounts(segments: tuple[str, ...], seed: int) -> dict[str, np.ndarray]:
    """A uniformly random sensor mounting (sensor frame in segment frame) for every segment."""
    rng = np.random.default_rng(seed)
    out = {}
    for seg in segments:
        q = rng.normal(size=4)
        out[seg] = quat_to_matrix(q / np.linalg.norm(q))
    return out


def _fill_gaps(times: np.ndarray, x: np.ndarray) -> np.ndarray:
    x = x.copy()
    for c in range(x.shape[1]):
        ok = np.isfinite(x[:, c])
        if not ok.all() and ok.any():
            x[~ok, c] = np.interp(times[~ok], times[ok], x[ok, c])
    return x


def _slerp_matrix(r0: np.ndarray, r1: np.ndarray, w: float) -> np.ndarray:
    return r0 @ rotvec_to_matrix(w * matrix_log(r0.T @ r1))


def extend_with_calibration(motion: Motion, segments: tuple[str, ...], still_s: float, blend_s: float
                            ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    """Times, joint positions and segment frames with an N-pose phase and a blend prepended."""
    rate = motion.rate_hz
    times = motion.times - motion.times[0]
    pts = {j: _fill_gaps(times, motion.joint(j)) for j in motion.joints}
    frames = segment_frames(pts)
    missing = [s for s in segments if s not in frames]
    if missing:
        raise ValueError(f"the motion lacks the joints to build segment(s) {', '.join(missing)}")
    offsets = measure_offsets(Motion(times, np.stack([pts[j] for j in motion.joints], 1),
                                     np.ones((len(times), len(motion.joints)), bool), motion.joints, rate))
    n_still, n_blend = int(round(still_s * rate)), int(round(blend_s * rate))
    head = rot_y(heading_y(frames["pelvis"][0]))
    all_segs = [s for s in SEGMENTS if s in frames]
    first = {s: frames[s][0] for s in all_segs}
    root = pts["pelvis"][0]
    fk0 = forward_kinematics(first, offsets, root)
    resid = {j: pts[j][0] - fk0[j] for j in fk0}
    pre_pos = {j: [] for j in fk0}
    pre_rot = {s: [] for s in all_segs}
    for k in range(n_still + n_blend):
        w = 0.0 if k < n_still else 0.5 - 0.5 * np.cos(np.pi * (k - n_still) / max(n_blend, 1))
        rots = {s: _slerp_matrix(head, first[s], w) for s in all_segs}
        pos = forward_kinematics(rots, offsets, root)
        for j in pos:
            pre_pos[j].append(pos[j] + w * resid[j])
        for s in all_segs:
            pre_rot[s].append(rots[s])
    n_pre = n_still + n_blend
    t_all = np.concatenate([np.arange(n_pre) / rate, n_pre / rate + times])
    pos_all = {j: np.concatenate([np.reshape(pre_pos[j], (n_pre, 3)), pts[j]]) for j in fk0}
    rot_all = {s: np.concatenate([np.reshape(pre_rot[s], (n_pre, 3, 3)), frames[s]]) for s in all_segs}
    return t_all, pos_all, rot_all, offsets


def synthesize(motion: Motion, segments: tuple[str, ...] = LOWER_BODY_8, *, still_s: float = 2.0,
               blend_s: float = 1.0, noise: NoiseModel | None = None, quaternion: bool = True,
               mounts: dict[str, np.ndarray] | None = None) -> Synthesis:
    """Sensors on ``segments`` following ``motion`` (joint centres, Y up), sensor ids = segment names."""
    noise = noise or NoiseModel()
    rng = np.random.default_rng(noise.seed)
    t, pos, rot, offsets = extend_with_calibration(motion, segments, still_s, blend_s)
    dt = np.diff(t)
    mag_yup = ENU_TO_YUP @ (MAG_FIELD_UT * np.array([0.0, np.cos(MAG_DIP), -np.sin(MAG_DIP)]))
    recs: dict[str, ImuRecording] = {}
    for seg in segments:
        d = SEGMENTS[seg]
        mount = (mounts or {}).get(seg, default_mount(seg))
        r_s = rot[seg] @ mount
        first = next(iter(offsets[seg].values()))
        place = 0.5 * first + np.array([0.0, 0.0, -0.05])  # half way along, on the front
        p_s = pos[d.origin] + np.einsum("tij,j->ti", rot[seg], place)
        acc_w = np.gradient(np.gradient(p_s, t, axis=0), t, axis=0)
        f_w = acc_w + np.array([0.0, GRAVITY, 0.0])
        acc = np.einsum("tji,tj->ti", r_s, f_w)
        gyr = np.zeros_like(acc)
        gyr[1:] = matrix_log(np.transpose(r_s[:-1], (0, 2, 1)) @ r_s[1:]) / dt[:, None]
        gyr[0] = gyr[1]
        mag = np.einsum("tji,j->ti", r_s, mag_yup)
        n = len(t)
        if noise.acc_bias or noise.acc_noise:
            acc = acc + noise.acc_bias * _unit_random(rng) + rng.normal(0, noise.acc_noise, (n, 3))
        if noise.gyr_bias or noise.gyr_noise or noise.gyr_drift:
            walk = np.cumsum(rng.normal(0, noise.gyr_drift, (n, 3)) * np.sqrt(np.r_[0.0, dt])[:, None], 0)
            gyr = gyr + noise.gyr_bias * _unit_random(rng) + walk + rng.normal(0, noise.gyr_noise, (n, 3))
        if noise.mag_noise:
            mag = mag + rng.normal(0, noise.mag_noise, (n, 3))
        quat = matrix_to_quat(ENU_TO_YUP.T @ r_s) if quaternion else None
        recs[seg] = ImuRecording(seg, t, acc, gyr, mag, quat, meta={"segment": seg, "mount": mount})
    ref = Motion(t, np.stack([pos[j] for j in motion.joints if j in pos], 1),
                 np.ones((len(t), sum(j in pos for j in motion.joints)), bool),
                 tuple(j for j in motion.joints if j in pos), motion.rate_hz, meta=dict(motion.meta))
    rigid_pos = forward_kinematics(rot, offsets, pos["pelvis"])
    rj = tuple(j for j in ref.joints if j in rigid_pos)
    rigid = Motion(t, np.stack([rigid_pos[j] for j in rj], 1), np.ones((len(t), len(rj)), bool), rj,
                   motion.rate_hz, meta=dict(motion.meta))
    return Synthesis(recs, offsets, ref, int(round(still_s * motion.rate_hz)) / motion.rate_hz, rigid,
                     heading_y(rot["pelvis"][0]))


def _unit_random(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)
