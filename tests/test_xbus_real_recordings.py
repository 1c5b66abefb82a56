"""Real suit recordings replayed by the Xbus simulator as live MTis (``simulate xbus FOLDER``):
the decoded orientations are the file's, bit for bit at the wire's float32 precision, sensor by
sensor on a bus; derived signals obey their definitions; lost packets stay lost."""

from __future__ import annotations

import select
import time

import numpy as np
import pytest

from conftest import shared_file
from coach_live.inertial.rotations import quat_to_matrix
from drivers.xbus import protocol as xp
from drivers.xbus.device import MtiDevice
from simulators.imu_synth import GRAVITY
from simulators.xbus.recordings import load_recordings
from simulators.xbus.virtual import VirtualMti

MTW = "imu/opensense-xsens-mtw/IMUData"
DOT = "imu/xsens-dot"


class _DecodedMti(MtiDevice):
    """A real MtiDevice that also keeps the decoded MTData2 items of every message, per bus id."""

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.decoded: dict[int, list[dict[int, object]]] = {}

    def to_sample(self, items, capture_ns, bid=xp.BID_MASTER):
        self.decoded.setdefault(bid, []).append({it.xdi & xp.XDI_FIELD_MASK: it.value for it in items})
        return super().to_sample(items, capture_ns, bid)


def _folder(relative_file: str):
    return shared_file(relative_file).parent


def _stream(recs, tmp_path, per_sensor: int) -> _DecodedMti:
    sim = VirtualMti(recs, link=str(tmp_path / "bus"), speed=4.0)
    sim.start()
    bus = {k + 1: r.sensor_id for k, r in enumerate(recs)}
    dev = _DecodedMti(sim.path, recs[0].sensor_id, bus=bus)
    try:
        dev.connect()
        deadline = time.monotonic() + 30.0
        while min((len(dev.decoded.get(b, [])) for b in bus), default=0) < per_sensor:
            assert time.monotonic() < deadline, {b: len(v) for b, v in dev.decoded.items()}
            select.select([dev.fileno()], [], [], 0.1)
            dev.read()
    finally:
        dev.close()
        sim.stop()
    return dev


def test_mtw_folder_streams_its_orientations_bit_exact_on_a_bus(tmp_path):
    recs = load_recordings(_folder(f"{MTW}/MT_012005D6_009-001_00B42268.txt"))
    assert sorted(r.sensor_id for r in recs) == sorted(
        ["pelvis", "trunk", "r_thigh", "l_thigh", "r_shank", "l_shank", "r_foot", "l_foot"])
    dev = _stream(recs, tmp_path, 30)
    for k, rec in enumerate(recs):
        got = dev.decoded[k + 1][:30]
        quats = np.array([m[0x2010] for m in got], dtype=np.float64)
        np.testing.assert_array_equal(quats, rec.quat[:30].astype(np.float32).astype(np.float64))
        acc = np.array([m[0x4020] for m in got], dtype=np.float64)
        np.testing.assert_array_equal(acc, rec.acc[:30].astype(np.float32).astype(np.float64))
        assert [m[0x1020] for m in got] == list(range(30))


def test_mtw_orientations_are_the_files_values(shared):
    """The simulator's orientation at sample k is the file's matrix at the k-th packet, as the
    export writes it (checked against the raw text, not through the reader)."""
    path = shared(f"{MTW}/MT_012005D6_009-001_00B4227D.txt")
    rows = [line.split("\t") for line in path.read_text().splitlines() if line[:1].isdigit()]
    head = next(line for line in path.read_text().splitlines() if line.startswith("PacketCounter")).split("\t")
    col = {name: i for i, name in enumerate(head)}
    (rec,) = [r for r in load_recordings(path.parent) if r.sensor_id == "r_shank"]
    for k in (0, 700, 1500):
        m = np.array([[float(rows[k][col[f"Mat[{r}][{c}]"]]) for c in (1, 2, 3)] for r in (1, 2, 3)])
        np.testing.assert_allclose(quat_to_matrix(rec.quat[k]), m, atol=2e-6)


def test_derived_signals_follow_their_definitions():
    """Angular rate: integrating it from one orientation gives the next; DOT specific force:
    rotated back to the world it is free acceleration plus gravity's reaction."""
    (mtw,) = [r for r in load_recordings(_folder(f"{MTW}/MT_012005D6_009-001_00B42268.txt")) if r.sensor_id == "r_shank"]
    from coach_live.inertial.rotations import rotvec_to_matrix
    dt = 1.0 / mtw.rate_hz
    for k in (100, 900, 1800):
        r0, r1 = quat_to_matrix(mtw.quat[k]), quat_to_matrix(mtw.quat[k + 1])
        np.testing.assert_allclose(r0 @ rotvec_to_matrix(mtw.gyr[k] * dt), r1, atol=1e-9)
    dot = {r.sensor_id: r for r in load_recordings(_folder(f"{DOT}/Pelvis_20210820_202113_836.csv"))}
    rec = dot["pelvis"]
    world = np.einsum("tij,tj->ti", quat_to_matrix(rec.quat), rec.acc)
    raw = shared_file(f"{DOT}/Pelvis_20210820_202113_836.csv").read_text().splitlines()
    head = raw.index(next(line for line in raw if line.startswith("PacketCounter")))
    rows = [[float(c) for c in line.split(",")[:9]] for line in raw[head + 1:] if line.strip()]
    k = next(i for i, r in enumerate(rows) if np.allclose(r[2:6], rec.quat[0], atol=1e-6))
    free0 = np.array(rows[k][6:9])
    np.testing.assert_allclose(world[0], free0 + [0.0, 0.0, GRAVITY], atol=1e-9)


def test_dot_gaps_reported_and_bridged():
    recs = {r.sensor_id: r for r in load_recordings(_folder(f"{DOT}/LFemur_20210820_202113_831.csv"))}
    assert sorted(recs) == ["l_shank", "l_thigh", "pelvis", "r_shank", "r_thigh"]
    assert recs["l_thigh"].meta["gaps"] == {"missing": 157, "gaps": 138, "bridged": 157, "left": 0}
    assert all(recs[s].meta["gaps"]["missing"] == 0 for s in recs if s != "l_thigh")
    assert all(np.isfinite(r.quat).all() for r in recs.values())


def test_a_lost_packet_is_not_sent(tmp_path):
    """A sample the recording could not bridge is replayed as a lost packet: the counter jumps."""
    recs = load_recordings(_folder(f"{DOT}/Pelvis_20210820_202113_836.csv"))[:2]
    recs[1].quat = recs[1].quat.copy()
    recs[1].quat[5:8] = np.nan
    dev = _stream(recs, tmp_path, 12)
    counters = [m[0x1020] for m in dev.decoded[2][:10]]
    assert counters == [0, 1, 2, 3, 4, 8, 9, 10, 11, 12]
    assert [m[0x1020] for m in dev.decoded[1][:10]] == list(range(10))
    assert dev.lost >= 3
