"""The Xbus driver: several MTis (one port each, or a bus) → fused orientations → joint centres.

Samples of all sensors are put in time order on a common time base (see
:meth:`XbusDriver._align`); one frame is produced per sample of the reference (first) sensor once
every other connected sensor has reached that time (or lags by more than ``max_wait_s``, so one
stalled sensor cannot stop the stream).  A sensor that is unplugged, or connected but lagging
(its latest sample older than the frame by more than two of its sample periods: a stalled USB
link, a sensor that went quiet), is held at its last orientation and its joints are marked
estimated until it is current again.  Calibration is :class:`~coach_live.inertial.calibration.
SuitCalibrator`'s: frames start once every sensor has been still for ``calibration_s`` (the
calibration pose, found wherever it is held), with a provisional heading that is replaced when
the performer has walked a few steps or bent the knees twice.  Frame times are on the common
base (0 = start of measurement); a frame's ``capture_ns`` is its reference sample's:
``time.monotonic_ns()`` right after the serial read that brought it (see
:mod:`drivers.xbus.device`), not when the frame is assembled.
"""

from __future__ import annotations

import select
import time
from collections import deque

import numpy as np

from coach_live.errors import ConfigError, DeviceError
from coach_live.inertial.body import Body
from coach_live.inertial.calibration import STILL_RAD_S, SuitCalibrator
from coach_live.inertial.fusion import OrientationFilter
from coach_live.model import Frame, ImuSample

from ..base import Driver
from .device import MtiDevice


class XbusDriver(Driver):
    """Frames of one performer from MTi devices; ``body`` maps segments to the devices' sensor ids.

    ``calibration_s``, ``still_rad_s`` and ``heading`` configure the calibration stage (see
    :class:`~coach_live.inertial.calibration.SuitCalibrator`; ``heading`` is ``"movement"``,
    ``"pelvis"`` or an angle in radians).
    """

    name = "xbus"
    source_kind = "inertial"

    def __init__(self, devices: list[MtiDevice], body: Body, performer_id: str = "p1", *,
                 filter: str = "madgwick", gain: float | None = None, pose: str = "npose",
                 calibration_s: float = 2.0, max_wait_s: float = 0.1, still_rad_s: float = STILL_RAD_S,
                 heading: str | float = "movement") -> None:
        super().__init__()
        if not devices:
            raise ValueError("an Xbus driver needs at least one device")
        self.devices = devices
        self.body = body
        self.performer_id = performer_id
        self.calibrator = SuitCalibrator(body, pose=pose, min_still_s=calibration_s, still_rad_s=still_rad_s,
                                         heading=heading)
        self.max_wait_s = max_wait_s
        self._device_of = {sid: d for d in devices for sid in d.sensor_ids}
        missing = sorted(set(body.sensors.values()) - set(self._device_of))
        if missing:
            raise ConfigError(f"the body model expects sensor(s) {', '.join(missing)} that no port provides; "
                              f"ports provide {', '.join(self._device_of)}")
        self.filters = {sid: OrientationFilter(filter, gain) for sid in self._device_of}
        self.queues: dict[str, deque[tuple[float, ImuSample]]] = {sid: deque() for sid in self._device_of}
        self.latest: dict[str, float] = {}  # common-time-base time of each sensor's last fused sample
        self._interval: dict[str, float] = {}  # each sensor's last sample interval
        self._period: dict[str, float] = {}  # ... and the shorter of its last two (one lost sample apart)
        self._offsets: dict[str, float] = {}
        self._last_raw: dict[str, float] = {}
        self.ref = devices[0].sensor_ids[0]
        self._reconnects = [0] * len(devices)  # each device's reconnects, as last seen
        self.held: list[str] = []  # the sensors the last frame held at their last orientation
        self.held_frames = 0       # frames that held one or more sensors
        self._seq = 0
        self._seen = {"checksum": 0, "decode": 0, "lost": 0, "reconnects": 0}
        # joints that lose their measurement while a sensor is unplugged
        by_sensor = {sid: seg for seg, sid in body.sensors.items()}
        self._sensor_joints = {}
        for sid in self._device_of:
            mask = np.zeros(len(body.joints), dtype=bool)
            seg = by_sensor.get(sid)
            for j in (body.offsets.get(seg, {}) if seg else {}):
                mask[body.joints.index(j)] = True
            self._sensor_joints[sid] = mask

    def connect(self) -> None:
        """Configure every device, then start them all together so their streams begin aligned
        (devices that fail are retried while reading)."""
        for d in self.devices:
            try:
                d.connect(measure=False)
            except DeviceError as exc:
                d.last_error = str(exc)
        for d in self.devices:
            d.start()

    def _wait(self, timeout_s: float) -> None:
        fds = [d.fileno() for d in self.devices if d.connected]
        if not fds or len(fds) < len(self.devices):
            timeout_s = min(timeout_s, 0.02)
        try:
            select.select(fds, [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(min(timeout_s, 0.01))

    def _update_stats(self) -> None:
        now = {"checksum": sum(d.checksum_errors for d in self.devices),
               "decode": sum(d.decode_errors for d in self.devices),
               "lost": sum(d.lost for d in self.devices),
               "reconnects": sum(d.reconnects for d in self.devices)}
        self.stats.malformed += now["checksum"] - self._seen["checksum"] + now["decode"] - self._seen["decode"]
        self.stats.lost += now["lost"] - self._seen["lost"]
        self.stats.reconnects += now["reconnects"] - self._seen["reconnects"]
        self._seen = now
        errs = [d.last_error for d in self.devices if d.last_error]
        if errs:
            self.stats.last_error = errs[-1]

    def _read_internal(self, timeout_s: float) -> list[Frame]:
        deadline = time.monotonic() + timeout_s
        frames: list[Frame] = []
        while True:
            for i, d in enumerate(self.devices):
                samples = d.read()
                if d.reconnects != self._reconnects[i]:
                    self._reanchor(i)
                for s in samples:
                    self.queues[s.sensor_id].append((self._align(s.sensor_id, s.time_s), s))
            if not self._device_of[self.ref].connected:  # no reference clock: keep the others current
                for sid in self.queues:
                    if sid != self.ref:
                        self._feed(sid, float("inf"))
            frames += self._assemble()
            if frames or time.monotonic() >= deadline:
                break
            self._wait(max(0.0, deadline - time.monotonic()))
        self._update_stats()
        return frames

    def _align(self, sid: str, t: float) -> float:
        """A sensor's device time on the suit's common time base.

        Separate MTis have separate clocks; started together (:meth:`connect`), each stream's first
        sample marks time zero.  A clock that jumps (a device rebooted while unplugged) is
        re-anchored to the reference sensor's latest time, as is a device that reconnected
        (:meth:`_reanchor`).
        """
        off = self._offsets.get(sid)
        last = self._last_raw.get(sid)
        if off is None or (last is not None and not 0 <= t - last < 1.0):
            base = self.latest.get(self.ref, 0.0) if sid != self.ref and self.ref in self._offsets else 0.0
            off = self._offsets[sid] = t - base
        self._last_raw[sid] = t
        return t - off

    def _reanchor(self, i: int) -> None:
        """Device ``i`` reconnected: whatever its clock did while unplugged (ran on, restarted,
        or stood still), its next samples are anchored afresh to the reference sensor's latest
        time (the reference's own clock stays the time base)."""
        d = self.devices[i]
        self._reconnects[i] = d.reconnects
        for sid in d.sensor_ids:
            if sid != self.ref:
                self._offsets.pop(sid, None)

    def _feed(self, sid: str, until: float) -> None:
        q = self.queues[sid]
        while q and q[0][0] <= until + 1e-6:
            t, s = q.popleft()
            self.filters[sid].update(s)
            self._note_interval(sid, t)
            self.latest[sid] = t

    def _note_interval(self, sid: str, t: float) -> None:
        """Track sensor ``sid``'s sample period from its fused sample times (``t`` the newest)."""
        prev = self.latest.get(sid)
        if prev is not None and t > prev:
            dt = t - prev
            self._period[sid] = min(dt, self._interval.get(sid, dt))
            self._interval[sid] = dt

    def _held(self, sid: str, t: float) -> bool:
        """Is sensor ``sid`` no measurement at frame time ``t``: unplugged, or its latest sample
        older than ``t`` by more than two of its periods (the reference sensor is never held: a
        frame is made of its sample)."""
        if not self._device_of[sid].connected:
            return True
        period = self._period.get(sid)
        return sid != self.ref and period is not None and t - self.latest[sid] > 2.0 * period

    def _assemble(self) -> list[Frame]:
        out: list[Frame] = []
        refq = self.queues[self.ref]
        while refq:
            t = refq[0][0]
            waiting = False
            for sid, d in self._device_of.items():
                if sid == self.ref or not d.connected:
                    continue
                q = self.queues[sid]
                have = q[-1][0] if q else self.latest.get(sid, -1e18)
                if have < t - 1e-6 and refq[-1][0] - t < self.max_wait_s:
                    waiting = True
            if waiting:
                break
            _, sample = refq.popleft()
            self.filters[self.ref].update(sample)
            self._note_interval(self.ref, t)
            self.latest[self.ref] = t
            for sid in self.queues:
                if sid != self.ref:
                    self._feed(sid, t)
            frame = self._frame(sample, t)
            if frame is not None:
                out.append(frame)
        return out

    def _frame(self, sample: ImuSample, t: float) -> Frame | None:
        quats = {sid: f.q for sid, f in self.filters.items() if f.q is not None}
        if len(quats) < len(self.filters):
            return None
        # a held orientation (unplugged or lagging sensor) is no measurement: it breaks a still
        # stretch and adds no knee evidence (the solve below still holds it, marked estimated)
        self.held = held = [sid for sid in self._device_of if self._held(sid, t)]
        self.calibrator.update(t, {sid: q for sid, q in quats.items() if sid not in held})
        if not self.body.calibrated:
            return None
        pos = self.body.solve(quats)
        self._seq += 1
        self.held_frames += bool(held)
        est = self.body.estimated.copy()
        for sid in held:  # held at its last orientation until it is current again
            est |= self._sensor_joints[sid]
        return Frame(self.performer_id, self._seq - 1, t, sample.capture_ns, self.body.joints,
                     pos, np.ones(len(pos), dtype=bool), source=self.source_kind, estimated=est,
                     calibration=self.calibrator.epoch)

    def reset_heading(self, segments: list[str] | None = None) -> None:
        """Heading reset on demand (the performer faces the calibration direction)."""
        self.body.reset_heading({sid: f.q for sid, f in self.filters.items()}, segments)

    def recalibrate(self) -> None:
        """Calibrate again from the next still period (no frames until it is found)."""
        self.calibrator.recalibrate()

    def status(self) -> dict:
        st = super().status()
        st["ports"] = {d.port: {"sensors": d.sensor_ids, "connected": d.connected, "messages": d.messages,
                                "checksum_errors": d.checksum_errors, "garbage_bytes": d.garbage_bytes,
                                "lost": d.lost, "reconnects": d.reconnects} for d in self.devices}
        st["held_sensors"], st["held_frames"] = list(self.held), self.held_frames
        st["calibrated"] = self.body.calibrated
        st["calibration"] = self.calibrator.status()
        return st

    def close(self) -> None:
        for d in self.devices:
            d.close()
