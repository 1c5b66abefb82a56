"""The NatNet driver: Motive's stream → joint-centre :class:`~coach_live.model.Frame` s.

Joint centres come from the labelled markers through the marker-set configs (the same ones the
file importers use: ``MarkerSet.compile(labels)``; a set without non-linear virtual markers runs
as :class:`~.labels.LinearJoints`, which gives what its ``apply`` gives in fewer calls),
directly when the markers are already joint centres (our simulator's ``coach_live`` set), or
from a streamed skeleton's bone origins (global coordinates).  Motive is Y-up metres, like us, so positions pass unchanged.

Timing: ``time_s`` is Motive's frame timestamp (kept monotonic across a server restart);
``capture_ns`` is the camera mid-exposure on our monotonic clock when the frame has hi-res
stamps: the server clock is mapped to ours by the smallest ``receive - transmit`` offset of the
last :data:`drivers.clock.CLOCK_WINDOW` frames (network delay only ever adds to it), else the receive time.
Frame-number gaps count as ``lost``; frames older than the last one delivered (reordered or
duplicated) are dropped and counted as ``late``.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from coach_live.errors import CoachLiveError, MarkerSetError
from coach_live.markersets import compile_for_stream
from coach_live.model import JOINTS, Frame
from drivers.base import Driver
from drivers.clock import ClockMap

from . import protocol as P
from .client import NatNetClient, ReceivedFrame
from .labels import LinearJoints, MarkerTable, load_linear_joints, marker_table, skeleton_bones

PENDING_MAX = 480                      # frames kept while MODELDEF is awaited (4 s at 120 Hz)


class _Mapper:
    """Turns one decoded frame into joint positions for a fixed MODELDEF."""

    def __init__(self, model: P.ModelDef, markerset: str | None, source: str) -> None:
        self.table: MarkerTable | None = None
        self.compiled = None
        self.linear: LinearJoints | None = None
        self.direct: np.ndarray | None = None
        self.bones: tuple[int, dict[int, str]] | None = None
        table = marker_table(model)
        if source in ("auto", "markers") and len(table):
            labels = list(table.labels)
            if all(lab in JOINTS for lab in labels) and not markerset:
                self.joints = tuple(j for j in JOINTS if j in labels)
                self.direct = np.array([labels.index(j) for j in self.joints])
                weights = np.zeros((len(self.joints), len(labels)))
                weights[np.arange(len(self.joints)), self.direct] = 1.0
                self.linear = LinearJoints(table, weights)
                self.table = table
                return
            try:
                self.compiled = compile_for_stream(labels, markerset)
            except MarkerSetError:
                if source == "markers":
                    raise
            else:       # the table is kept only with the marker set that maps it (else: skeleton)
                self.joints = tuple(self.compiled.joints)
                if self.compiled.weights.shape[1] == len(labels):    # no non-linear virtual markers
                    self.linear = LinearJoints(table, self.compiled.weights)
                self.table = table
                return
        if source in ("auto", "skeleton"):
            self.bones = skeleton_bones(model)
            if self.bones is not None:
                bone_joints = self.bones[1]
                jset = set(bone_joints.values())
                self.joints = tuple(j for j in JOINTS if j in jset)
                # the same id lookup as labelled markers: bone id → entry → joint column
                self._bone_table = MarkerTable(list(bone_joints), list(bone_joints.values()))
                self._bone_cols = np.array([self.joints.index(j) for j in bone_joints.values()])
                return
        raise MarkerSetError("the NatNet stream has neither labelled markers that a marker set "
                             "matches nor a skeleton; choose a marker set with --markerset or "
                             "stream a skeleton from Motive")

    def apply(self, f: P.FrameOfData) -> tuple[np.ndarray, np.ndarray] | None:
        if self.table is not None:
            if self.linear is not None:
                got = self.linear.apply(f.labeled)
                if got is not None:
                    return got
            pts, valid = self.table.points(f.labeled)
            if self.direct is not None:
                return pts[self.direct], valid[self.direct]
            pos, ok = self.compiled.apply(pts, valid)
            return np.asarray(pos, np.float64), np.asarray(ok, bool)
        sid = self.bones[0]
        skel = next((s for s in f.skeletons if s.id == sid), None)
        if skel is None:
            return None
        rbs = skel.rigid_bodies
        hit, entries = self._bone_table.columns(rbs["id"].astype(np.int64) & 0xFFFF)
        bone_pos = rbs["pos"][hit].astype(np.float64)
        tracked = ((rbs["params"][hit] & 0x01) != 0) & np.isfinite(bone_pos).all(axis=1)
        cols = self._bone_cols[entries[tracked]]
        pos = np.full((len(self.joints), 3), np.nan)
        valid = np.zeros(len(self.joints), bool)
        pos[cols] = bone_pos[tracked]
        valid[cols] = True
        return pos, valid


class NatNetDriver(Driver):
    """Joint-centre frames from a NatNet server (Motive, or ``coach-live simulate natnet``)."""

    name = "natnet"
    source_kind = "optical"

    def __init__(self, server: str = "127.0.0.1", *, command_port: int = 1510, data_port: int = 1511,
                 markerset: str | None = None, performer_id: str = "p1", multicast: bool = False,
                 multicast_group: str = "239.255.42.99", bitstream: P.Version | None = None,
                 source: str = "auto", local: str = "") -> None:
        super().__init__()
        if source not in ("auto", "markers", "skeleton"):
            raise CoachLiveError(f"unknown NatNet joint source {source!r}; use auto, markers or skeleton")
        self.client = NatNetClient(server, command_port=command_port, data_port=data_port, local=local,
                                   multicast=multicast, multicast_group=multicast_group, bitstream=bitstream)
        self.markerset, self.performer_id, self.source = markerset, performer_id, source
        if source != "skeleton":
            load_linear_joints()           # now, not when MODELDEF arrives with frames queued
        self._mapper: _Mapper | None = None
        self._model: P.ModelDef | None = None
        self._clock: ClockMap | None = None
        self._clock_gen = -1
        self._last_number: int | None = None
        self._last_gen = -1
        self._time_base = 0.0
        self._last_time: float | None = None
        self._dt = 1.0 / 120.0                             # last frame period seen (s)
        self._seq = 0
        self.waiting_for_model = 0
        self._pending: deque[ReceivedFrame] = deque(maxlen=PENDING_MAX)

    @property
    def joints(self) -> tuple[str, ...] | None:
        return self._mapper.joints if self._mapper is not None else None

    def _update_model(self) -> None:
        model = self.client.modeldef
        if model is not None and model is not self._model:
            self._model = model
            self._mapper = None
            try:
                self._mapper = _Mapper(model, self.markerset, self.source)
            except MarkerSetError as exc:
                self.note_error(str(exc))

    def _sequence(self, rf: ReceivedFrame) -> bool:
        """Loss / late bookkeeping; False when the frame must be dropped."""
        n = rf.frame.frame_number
        last = self._last_number
        if last is not None and n <= last:
            if rf.generation != self._last_gen:          # a restarted server counts from anew
                self._restart_time(rf.frame)
            else:
                self.stats.late += 1
                return False
        elif last is not None and n > last + 1:
            self.stats.lost += n - last - 1
        self._last_number, self._last_gen = n, rf.generation
        return True

    def _restart_time(self, f: P.FrameOfData) -> None:
        if self._last_time is not None:
            self._time_base = self._last_time + self._dt - self._timestamp(f)

    def _timestamp(self, f: P.FrameOfData) -> float:
        return f.timestamp if self.client.version >= (2, 6) else float(f.latency)

    def _capture_ns(self, rf: ReceivedFrame) -> int:
        info = self.client.server_info
        f = rf.frame
        if info is None or not info.clock_hz or not f.stamp_transmit or not f.stamp_camera_mid_exposure:
            return rf.recv_ns
        if self._clock is None or self._clock_gen != rf.generation:
            self._clock, self._clock_gen = ClockMap(info.clock_hz), rf.generation
        self._clock.update(f.stamp_transmit, rf.recv_ns)
        return min(self._clock.local(f.stamp_camera_mid_exposure), rf.recv_ns)

    def _read_internal(self, timeout_s: float) -> list[Frame]:
        received = self.client.poll(timeout_s)
        self.stats.malformed = self.client.stats.malformed
        self.stats.reconnects = self.client.stats.reconnects
        self._update_model()
        out: list[Frame] = []
        if self._mapper is None:              # keep early frames until MODELDEF names them
            for rf in received:
                if len(self._pending) == self._pending.maxlen:
                    self.waiting_for_model += 1
                self._pending.append(rf)
            return out
        if self._pending:
            received = list(self._pending) + received
            self._pending.clear()
        for rf in received:
            if not self._sequence(rf):
                continue
            mapped = self._mapper.apply(rf.frame)
            if mapped is None:
                continue
            pos, valid = mapped
            t = self._timestamp(rf.frame) + self._time_base
            if self._last_time is not None and t > self._last_time:
                self._dt = min(t - self._last_time, 1.0)
            self._last_time = t
            out.append(Frame(performer_id=self.performer_id, seq=self._seq, time_s=t,
                             capture_ns=self._capture_ns(rf), joints=self._mapper.joints,
                             positions=pos, valid=valid, source=self.source_kind))
            self._seq += 1
        return out

    def status(self) -> dict:
        st = super().status()
        st.update(connected=self.client.connected, packets=self.client.stats.packets,
                  bitstream=f"{self.client.version[0]}.{self.client.version[1]}",
                  dropped_before_model=self.waiting_for_model)
        return st

    def close(self) -> None:
        self.client.close()
