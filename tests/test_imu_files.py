"""Readers for real multi-sensor IMU recordings (``coach_live.io.imu_files``): the OpenSense MTw
trial (MT Manager text exports + mapping XML), five Xsens DOT CSVs with packet loss, and an
OpenSim orientation ``.sto``.  Expected values are the corpus README's facts, typed in by hand;
the matrix convention is pinned by physics (gravity while the subject stands still)."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from coach_live.errors import FormatError
from coach_live.inertial.rotations import quat_to_matrix
from coach_live.io.imu_files import (OPENSIM_SEGMENTS, ImuRecordingSet, SensorTrack, align_tracks,
                                     is_imu_recording, read_imu_recording)

MTW = "imu/opensense-xsens-mtw/IMUData"
MAPPING = "imu/opensense-xsens-mtw/myIMUMappings.xml"
STO = "imu/opensense-xsens-mtw/MT_012005D6_009-quaternions_RHJCSwinger.sto"
DOT = "imu/xsens-dot"
SKK = "imu/scikit-kinematics/data_xsens.txt"

#: corpus README: sensor id → OpenSim body, and the last PacketCounter of each file
MTW_SEGMENTS = {"00B42268": "trunk", "00B42279": "pelvis", "00B4227D": "r_shank", "00B4227C": "r_thigh",
                "00B421ED": "l_shank", "00B421EE": "l_thigh", "00B421EF": "r_foot", "00B421E6": "l_foot"}
MTW_LAST = {"00B421E6": 2903, "00B421ED": 2952, "00B421EE": 2923, "00B421EF": 2940,
            "00B42268": 2967, "00B42279": 2964, "00B4227C": 2945, "00B4227D": 2976}
DOT_SEGMENTS = {"Pelvis": "pelvis", "LFemur": "l_thigh", "RFemur": "r_thigh", "LTibia": "l_shank",
                "RTibia": "r_shank"}
DOT_TAGS = {"Pelvis": "Yao", "LFemur": "zdt", "LTibia": "zxt", "RFemur": "ydt", "RTibia": "yxt"}
G = np.array([0.0, 0.0, 9.81])


@pytest.fixture(scope="module")
def mtw() -> ImuRecordingSet:
    from conftest import shared_file
    return read_imu_recording(shared_file(MTW))


@pytest.fixture(scope="module")
def dot() -> ImuRecordingSet:
    from conftest import shared_file
    return read_imu_recording(shared_file(DOT))


@pytest.fixture(scope="module")
def sto() -> ImuRecordingSet:
    from conftest import shared_file
    return read_imu_recording(shared_file(STO))


def _by_id(rec: ImuRecordingSet) -> dict[str, SensorTrack]:
    return {t.sensor_id: t for t in rec.tracks}


def _rotate(q: np.ndarray, v: np.ndarray, transpose: bool = False) -> np.ndarray:
    r = quat_to_matrix(q)
    return np.einsum("nji,nj->ni" if transpose else "nij,nj->ni", r, v)


def _mat_by_name(path) -> tuple[np.ndarray, np.ndarray]:
    """PacketCounter and the 3×3 matrices of an MT Manager export, Mat[r][c] taken by its name
    (an independent little parser, so the reader's column handling is checked too)."""
    lines = [line for line in path.read_text().splitlines() if not line.startswith("//")]
    header = lines[0].split("\t")
    rows = [line.split("\t") for line in lines[1:]]
    col = {h: i for i, h in enumerate(header)}
    mats = np.array([[[float(r[col[f"Mat[{i}][{j}]"]]) for j in (1, 2, 3)] for i in (1, 2, 3)] for r in rows])
    return np.array([int(r[col["PacketCounter"]]) for r in rows]), mats


# --- MT Manager (OpenSense MTw) -----------------------------------------------------------------

def test_mtw_sensors_are_mapped_by_the_folders_mapping_xml(mtw):
    assert mtw.format == "mtmanager" and mtw.rate_hz == 100.0
    assert {t.sensor_id: t.segment for t in mtw.tracks} == MTW_SEGMENTS
    assert mtw.meta["mapping"].endswith("opensense-xsens-mtw/myIMUMappings.xml")  # found in the parent
    assert mtw.meta["segments_from"] == "mapping" and mtw.meta["trial_prefix"] == "MT_012005D6_009-001"
    assert _by_id(mtw)["00B4227C"].meta["name_in_model"] == "femur_r_imu"


def test_mtw_counters_start_at_472_end_as_documented_without_gaps(mtw):
    for sid, track in _by_id(mtw).items():
        last = MTW_LAST[sid]
        assert track.counters[0] == 472 and track.counters[-1] == last
        assert len(track.times) == last - 472 + 1 and np.all(np.diff(track.counters) == 1)
        assert track.meta["missing"] == 0 and track.meta["gaps"] == 0
        # times from counters at 100 Hz; every file starts at 472, so all start at 0
        np.testing.assert_allclose(track.times, (track.counters - 472) / 100.0, atol=1e-12)
        assert track.free_acc is None and track.acc.shape == (len(track.times), 3)


def test_mtw_matrices_have_determinant_one_and_become_the_tracks_quaternions(mtw, shared):
    for sid, track in _by_id(mtw).items():
        counters, mats = _mat_by_name(shared(f"{MTW}/MT_012005D6_009-001_{sid}.txt"))
        np.testing.assert_allclose(np.linalg.det(mats), 1.0, atol=1e-4)
        np.testing.assert_array_equal(counters, track.counters)
        np.testing.assert_allclose(quat_to_matrix(track.quats), mats, atol=1e-5)


def test_mtw_gravity_pins_the_matrix_convention(mtw):
    """Standing still (first second), R · Acc is +g along world Z for all eight sensors; the
    transposed reading of the Mat columns misses by more than 1 m/s² on every sensor."""
    for track in mtw.tracks:
        acc = track.acc[:100]
        assert np.all(acc.std(axis=0) < 0.1), track.sensor_id  # the subject does stand still
        residual = np.linalg.norm(_rotate(track.quats[:100], acc).mean(axis=0) - G)
        transposed = np.linalg.norm(_rotate(track.quats[:100], acc, transpose=True).mean(axis=0) - G)
        assert residual < 0.1 and transposed > 1.0, (track.sensor_id, residual, transposed)


def test_mtw_align_spans_the_shortest_file_and_keeps_every_sample(mtw):
    al = align_tracks(mtw)
    assert len(al.times) == 2903 - 472 + 1 and al.times[0] == 0.0
    assert al.times[-1] == pytest.approx(24.31) and al.rate_hz == 100.0
    assert al.sensors == {seg: sid for sid, seg in MTW_SEGMENTS.items()}
    assert all(g == {"missing": 0, "gaps": 0, "bridged": 0, "left": 0} for g in al.gaps.values())
    for track in mtw.tracks:
        np.testing.assert_array_equal(al.quats[track.segment], track.quats[:len(al.times)])


def test_mt_manager_quaternion_layout_with_sample_rate_header(shared):
    """scikit-kinematics' export: ``// Sample rate: 50.0Hz``, ``Counter``, Acc/Gyr/Mag, Quat_w..z."""
    rec = read_imu_recording(shared(SKK))
    (track,) = rec.tracks
    assert rec.rate_hz == 50.0 and track.sensor_id == "data_xsens" and track.segment is None
    assert track.meta["orientation_from"] == "quat" and len(track.times) == 953
    assert (track.counters[0], track.counters[-1]) == (2552, 3504)
    q0 = np.array([0.567189, 0.769786, 0.003829, 0.292765])
    np.testing.assert_allclose(track.quats[0], q0 / np.linalg.norm(q0), atol=1e-12)
    np.testing.assert_allclose(track.acc[0], [4.374240, 8.578849, -1.814515])
    up = _rotate(track.quats[:50], track.acc[:50]).mean(axis=0)
    assert up[2] > 9.5 and np.linalg.norm(up[:2]) < 0.6  # the same sensor → world convention
    assert np.linalg.norm(_rotate(track.quats[:50], track.acc[:50], transpose=True).mean(axis=0)[:2]) > 5


# --- Xsens DOT ----------------------------------------------------------------------------------

def test_dot_five_sensors_mapped_from_file_names(dot):
    assert dot.format == "xsens-dot" and dot.rate_hz == 60.0
    assert {t.sensor_id: t.segment for t in dot.tracks} == DOT_SEGMENTS
    assert dot.meta["segments_from"] == "sensor names" and dot.meta["mapping"] is None
    assert {t.sensor_id: t.meta["device_tag"] for t in dot.tracks} == DOT_TAGS
    assert all(t.meta["sync_status"] == "Synced" for t in dot.tracks)
    assert all(t.acc is None and t.free_acc.shape == (len(t.times), 3) for t in dot.tracks)


def test_dot_counters_and_the_lfemur_packet_loss(dot):
    tracks = _by_id(dot)
    for sid in ("Pelvis", "RFemur", "LTibia", "RTibia"):
        c = tracks[sid].counters
        assert c[0] == 1 and c[-1] in (381, 382) and len(c) == c[-1] and np.all(np.diff(c) == 1)
    lf = tracks["LFemur"]
    steps = np.diff(lf.counters)
    assert len(lf.times) == 195 and (lf.counters[0], lf.counters[-1]) == (1, 352)
    assert np.sum(steps > 1) == 138 and steps.max() == 5 and lf.meta["gaps"] == 138
    assert lf.meta["missing"] == 352 - 195


def test_dot_times_come_from_sample_time_fine_on_the_shared_clock(dot):
    first = {t.sensor_id: t.meta["first_sample_time_fine"] for t in dot.tracks}
    assert min(first.values()) == 3343411218 and max(first.values()) == 3343444552
    for track in dot.tracks:
        assert track.times[0] == pytest.approx((first[track.sensor_id] - 3343411218) / 1e6, abs=1e-9)
        steps = np.diff(track.times) / np.diff(track.counters)
        np.testing.assert_allclose(steps, 0.016667, atol=1e-6)  # ≈16,667 µs per packet


def test_dot_align_bridges_the_lfemur_gaps(dot):
    al = align_tracks(dot)
    # LFemur is the last to start (with RFemur) and the first to stop: its 352 packets set the grid
    assert len(al.times) == 352 and al.times[0] == pytest.approx(33334e-6, abs=1e-9)
    assert al.gaps["LFemur"] == {"missing": 157, "gaps": 138, "bridged": 157, "left": 0}
    assert all(al.gaps[s] == {"missing": 0, "gaps": 0, "bridged": 0, "left": 0} for s in DOT_TAGS if s != "LFemur")
    assert all(np.isfinite(q).all() for q in al.quats.values())
    # 0.05 s at 60 Hz bridges at most 3 lost packets: the one step of 5 (4 lost) stays NaN
    short = align_tracks(dot, max_gap_s=0.05)
    assert short.gaps["LFemur"] == {"missing": 157, "gaps": 138, "bridged": 153, "left": 4}
    assert np.isnan(short.quats["l_thigh"]).any(axis=1).sum() == 4
    assert align_tracks(dot, max_gap_s=0).gaps["LFemur"]["left"] == 157


def test_bridged_dot_samples_lie_on_the_great_arc_between_their_neighbours(dot):
    """Grid times within 1 % of a period of a sample take that sample (the DOT clock's 16,667 µs
    tick drifts 117 µs off the nominal 60 Hz grid over the trial); the others are slerped."""
    lf = _by_id(dot)["LFemur"]
    al = align_tracks(dot)
    steps = np.diff(lf.counters)
    snap = 0.01 / 60
    checked = 0
    for k in np.flatnonzero(steps > 1):
        t0, t1, q0, q1 = lf.times[k], lf.times[k + 1], lf.quats[k], lf.quats[k + 1]
        for j in np.flatnonzero((al.times > t0 + snap) & (al.times < t1 - snap)):
            q = al.quats["l_thigh"][j]
            coef, *_ = np.linalg.lstsq(np.stack([q0, q1], axis=1), q, rcond=None)
            assert np.allclose(np.stack([q0, q1], axis=1) @ coef, q, atol=1e-9) and np.all(coef >= 0)
            whole = np.arccos(min(1.0, q0 @ q1))
            part = np.arccos(min(1.0, q0 @ q))
            assert part == pytest.approx(whole * (al.times[j] - t0) / (t1 - t0), abs=1e-7)
            checked += 1
    assert checked == 157


def test_slerp_across_a_lost_packet_on_a_synthetic_track():
    """Rotations about Z of 0°, 10°, (lost), 30°, 40° → 20° in the gap; the 40° sample is given
    with the opposite sign, which must not change the rotation."""
    def about_z(deg):
        h = np.radians(deg) / 2
        return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])
    quats = np.stack([about_z(0), about_z(10), about_z(30), -about_z(40)])
    track = SensorTrack("s1", "pelvis", np.array([0.0, 0.01, 0.03, 0.04]), quats, None, None,
                        np.array([7, 8, 10, 11]), {})
    rec = ImuRecordingSet([track], 100.0, "mtmanager", "synthetic", {})
    al = align_tracks(rec)
    np.testing.assert_allclose(al.times, [0.0, 0.01, 0.02, 0.03, 0.04])
    np.testing.assert_allclose(al.quats["pelvis"][2], about_z(20), atol=1e-12)
    assert al.gaps["s1"] == {"missing": 1, "gaps": 1, "bridged": 1, "left": 0}
    np.testing.assert_allclose(np.abs(al.quats["pelvis"][4] @ about_z(40)), 1.0, atol=1e-12)
    none = align_tracks(rec, max_gap_s=0.0)
    assert np.isnan(none.quats["pelvis"][2]).all() and none.gaps["s1"]["left"] == 1


# --- OpenSim .sto -------------------------------------------------------------------------------

def test_sto_orientations(sto, shared):
    assert sto.format == "opensim-sto" and sto.rate_hz == 100.0
    assert [t.sensor_id for t in sto.tracks] == ["torso_imu", "pelvis_imu", "tibia_r_imu", "femur_r_imu",
                                                 "tibia_l_imu", "femur_l_imu", "calcn_r_imu", "calcn_l_imu"]
    assert [t.segment for t in sto.tracks] == ["trunk", "pelvis", "r_shank", "r_thigh", "l_shank", "l_thigh",
                                               "r_foot", "l_foot"]
    assert sto.meta["time_offset_s"] == 417.0
    for t in sto.tracks:
        assert len(t.times) == 1401 and t.times[-1] + sto.meta["time_offset_s"] == pytest.approx(431.0)
        np.testing.assert_allclose(np.linalg.norm(t.quats, axis=1), 1.0, atol=1e-12)
        assert t.counters is None and t.meta["gaps"] == 0
    np.testing.assert_allclose(sto.tracks[0].quats[0], [0.5273768413786509, 0.4389488431526514,
                                                        -0.6717016634709637, 0.2793106792852121], atol=1e-15)
    with_ids = read_imu_recording(shared(STO), mapping=shared(MAPPING))
    assert {t.sensor_id: t.segment for t in with_ids.tracks} == MTW_SEGMENTS


def test_quaternion_signs_are_continuous_in_every_format(mtw, dot, sto):
    for rec in (mtw, dot, sto):
        for t in rec.tracks:
            assert np.all(np.sum(t.quats[1:] * t.quats[:-1], axis=1) >= 0), (rec.format, t.sensor_id)


def test_opensim_segment_table():
    assert OPENSIM_SEGMENTS["torso"] == "trunk" and OPENSIM_SEGMENTS["calcn_l"] == "l_foot"
    assert OPENSIM_SEGMENTS["radius_r"] == OPENSIM_SEGMENTS["ulna_r"] == "r_forearm"
    assert OPENSIM_SEGMENTS["humerus_l"] == "l_upper_arm" and OPENSIM_SEGMENTS["hand_r"] == "r_hand"


# --- sniffing -----------------------------------------------------------------------------------

def test_is_imu_recording(shared, tmp_path):
    for rel in (MTW, DOT, STO, SKK, f"{DOT}/Pelvis_20210820_202113_836.csv"):
        assert is_imu_recording(shared(rel)), rel
    assert not is_imu_recording(shared(MAPPING))
    assert not is_imu_recording(shared("imu/xio-fusion/sensor_data.csv"))  # a CSV, but not a DOT's
    assert not is_imu_recording(tmp_path) and not is_imu_recording(tmp_path / "missing")
    os.mkfifo(tmp_path / "pipe.csv")  # a FIFO nobody writes to must not block the sniff
    assert not is_imu_recording(tmp_path / "pipe.csv") and not is_imu_recording(tmp_path)


# --- bad input ----------------------------------------------------------------------------------

def _one_line_error(path, *needles, mapping=None) -> str:
    with pytest.raises(FormatError) as exc:
        read_imu_recording(path, mapping=mapping)
    msg = str(exc.value)
    assert "\n" not in msg, msg
    for needle in needles:
        assert needle in msg, msg
    return msg


def _copy(shared, rel, tmp_path, name=None):
    dst = tmp_path / (name or rel.rsplit("/", 1)[-1])
    dst.write_bytes(shared(rel).read_bytes())
    return dst


def _edit(path, lineno, fn):
    lines = path.read_text().split("\n")
    lines[lineno - 1] = fn(lines[lineno - 1])
    path.write_text("\n".join(lines))


def _set_cell(path, lineno, index, value, sep):
    _edit(path, lineno, lambda s: sep.join(value if i == index else c for i, c in enumerate(s.split(sep))))


def _mt_file(shared, tmp_path, sid="00B421E6"):
    return _copy(shared, f"{MTW}/MT_012005D6_009-001_{sid}.txt", tmp_path)


def _dot_file(shared, tmp_path, name="LFemur_20210820_202113_831.csv"):
    return _copy(shared, f"{DOT}/{name}", tmp_path)


def test_truncated_files(shared, tmp_path):
    """Each file cut in the middle of a row, before a separator: the error names the cut line."""
    for rel in (f"{MTW}/MT_012005D6_009-001_00B421E6.txt", f"{DOT}/LFemur_20210820_202113_831.csv", STO):
        path = _copy(shared, rel, tmp_path)
        data = path.read_bytes()
        end = data.index(b"\n", 4000)
        start = data.rindex(b"\n", 0, end) + 1
        cut = data.index(b"," if rel.endswith(".csv") else b"\t", (start + end) // 2)
        path.write_bytes(data[:cut])
        lineno = data[:cut].count(b"\n") + 1
        _one_line_error(path, path.name, f"line {lineno} ", "truncated")


def test_bad_cells_name_their_line_and_column(shared, tmp_path):
    mt = _mt_file(shared, tmp_path)
    _set_cell(mt, 10, 14, "abc", "\t")  # Acc_X
    _one_line_error(mt, mt.name, "line 10, column Acc_X: 'abc' is not a finite number")
    dot = _dot_file(shared, tmp_path)
    _set_cell(dot, 20, 7, "nan", ",")  # FreeAcc_Y
    _one_line_error(dot, dot.name, "line 20, column FreeAcc_Y: 'nan'")
    sto = _copy(shared, STO, tmp_path)
    _edit(sto, 9, lambda s: s.replace(",", ";", 1))
    _one_line_error(sto, sto.name, "line 9, column torso_imu", "four comma-separated numbers")
    _edit(sto, 9, lambda s: s.replace(";", ",", 1).replace("\t0.", "\tx.", 1))
    _one_line_error(sto, sto.name, "line 9, column torso_imu[w]: 'x.", "not a finite number")


def test_orientations_that_are_not_rotations(shared, tmp_path):
    mt = _mt_file(shared, tmp_path)
    _set_cell(mt, 12, 17, "0.5", "\t")  # Mat[1][1]
    _one_line_error(mt, mt.name, "line 12", "not a rotation")
    dot = _dot_file(shared, tmp_path)
    _set_cell(dot, 15, 2, "0.9", ",")  # Quat_W
    _one_line_error(dot, dot.name, "line 15", "norm")
    near = _dot_file(shared, tmp_path, "Pelvis_20210820_202113_836.csv")  # 0.5 % off: renormalised
    _edit(near, 15, lambda s: ",".join(f"{float(c) * 1.005:.6f}" if 2 <= i < 6 else c
                                       for i, c in enumerate(s.split(","))))
    q = read_imu_recording(near).tracks[0].quats
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)


def test_missing_columns_and_headers(shared, tmp_path):
    dot = _dot_file(shared, tmp_path)
    _edit(dot, 12, lambda s: s.replace("Quat_", "Euler_"))
    _one_line_error(dot, dot.name, "no Quat_W..Quat_Z columns")
    mt = _mt_file(shared, tmp_path)
    _edit(mt, 6, lambda s: s.replace("Mat[", "Rot["))
    _one_line_error(mt, mt.name, "no orientation columns")
    _edit(mt, 6, lambda s: s.replace("Rot[", "Mat[").replace("Acc_Z", "Acc_W"))
    _one_line_error(mt, mt.name, "Acc_Z")
    _edit(mt, 6, lambda s: s.replace("Acc_W", "Acc_Z"))
    _edit(mt, 2, lambda s: "// Filter: none")
    _one_line_error(mt, mt.name, "Update Rate")


def test_counters_that_repeat_or_go_back(shared, tmp_path):
    dot = _dot_file(shared, tmp_path, "Pelvis_20210820_202113_836.csv")
    lines = dot.read_text().split("\n")
    lines[30], lines[31] = lines[31], lines[30]
    dot.write_text("\n".join(lines))
    _one_line_error(dot, dot.name, "line 32", "PacketCounter goes from 20 to 19")


def test_empty_and_mixed_folders(shared, tmp_path):
    _one_line_error(tmp_path, str(tmp_path), "no MT Manager .txt export or Xsens DOT .csv")
    (tmp_path / "notes.txt").write_text("just notes\n")
    _one_line_error(tmp_path, "no MT Manager")
    _mt_file(shared, tmp_path)
    _dot_file(shared, tmp_path)
    _one_line_error(tmp_path, "mixes MT Manager .txt exports and Xsens DOT .csv")
    _one_line_error(tmp_path / "nothing-here", "no such file or folder")


def test_two_files_on_one_segment(shared, tmp_path):
    _dot_file(shared, tmp_path).rename(tmp_path / "LThigh_20210820_202113_831.csv")
    _dot_file(shared, tmp_path)
    _one_line_error(tmp_path, "'LFemur' and 'LThigh'", "l_thigh")


def _mapping_xml(entries: str, prefix: str = "MT_012005D6_009-001") -> str:
    return (f'<?xml version="1.0" encoding="UTF-8" ?>\n<OpenSimDocument Version="40000"><XsensDataReaderSettings>'
            f"<trial_prefix>{prefix}</trial_prefix><ExperimentalSensors>{entries}</ExperimentalSensors>"
            "</XsensDataReaderSettings></OpenSimDocument>\n")


def _sensor(name: str, model: str) -> str:
    return f'<ExperimentalSensor name="_{name}"><name_in_model>{model}</name_in_model></ExperimentalSensor>'


def test_mappings(shared, tmp_path):
    data = tmp_path / "IMUData"
    data.mkdir()
    for sid in ("00B421E6", "00B421ED"):
        _mt_file(shared, data, sid)
    # the real mapping names six sensors this folder lacks
    msg = _one_line_error(data, "myIMUMappings.xml", "_00B42268", "_00B4227D", mapping=shared(MAPPING))
    assert "_00B421E6" not in msg
    xml = tmp_path / "map.xml"
    xml.write_text(_mapping_xml(_sensor("00B421E6", "calcn_l_imu") + _sensor("00B421ED", "calcn_l_imu")))
    _one_line_error(data, "map.xml", "'_00B421E6' and '_00B421ED'", "l_foot")
    xml.write_text(_mapping_xml(_sensor("00B421E6", "wing_imu")))
    _one_line_error(data, "map.xml", "'wing_imu'", "not a known body")
    xml.write_text(_mapping_xml(_sensor("00B421E6", "calcn_l_imu"), prefix="MT_999"))
    _one_line_error(data, "trial_prefix 'MT_999'")
    xml.write_text('<?xml version="1.0"?><!DOCTYPE x [<!ENTITY a "aaaa">]><x>&a;</x>')
    _one_line_error(data, "map.xml", "DTD", mapping=xml)
    xml.write_text("<OpenSimDocument><ExperimentalSensor")
    _one_line_error(data, "map.xml", "not well-formed", mapping=xml)
    xml.write_text('<?xml version="1.0" encoding="x-unknown"?><x/>')          # LookupError in the parser
    _one_line_error(data, "map.xml", "unknown encoding", mapping=xml)
    xml.write_bytes('<?xml version="1.0" encoding="UTF-16"?><!DOCTYPE x [<!ENTITY a "b">]><x/>'.encode("utf-16"))
    _one_line_error(data, "map.xml", "DTD", mapping=xml)                       # the guard reads UTF-16 too
    xml.write_text(_mapping_xml(_sensor("00B421E6", "calcn_l_imu")) + "<!--" + "x" * (1 << 20) + "-->")
    _one_line_error(data, "map.xml", "MB", mapping=xml)
    # one good mapping in the parent folder: found, and the unmapped sensor kept without a segment
    xml.write_text(_mapping_xml(_sensor("00B421E6", "calcn_l_imu")))
    rec = read_imu_recording(data)
    assert rec.meta["mapping"] == str(xml) and rec.meta["unmapped"] == ["00B421ED"]
    assert {t.sensor_id: t.segment for t in rec.tracks} == {"00B421E6": "l_foot", "00B421ED": None}
    shutil.copy(xml, tmp_path / "other.xml")
    _one_line_error(data, "several sensor mappings", "pass mapping=")


def test_a_single_sensor_file_is_one_sensor_of_its_trial(shared):
    """One file: no mapping is searched for (the trial's would name seven absent sensors); a given
    mapping labels it."""
    path = shared(f"{MTW}/MT_012005D6_009-001_00B421EF.txt")
    alone = read_imu_recording(path)
    assert [(t.sensor_id, t.segment) for t in alone.tracks] == [("00B421EF", None)]
    assert alone.meta["mapping"] is None and alone.source == str(path)
    mapped = read_imu_recording(path, mapping=shared(MAPPING))
    assert [(t.sensor_id, t.segment) for t in mapped.tracks] == [("00B421EF", "r_foot")]
    assert (mapped.tracks[0].counters[0], mapped.tracks[0].counters[-1]) == (472, 2940)


def test_garbage_never_crashes(shared, tmp_path):
    """Truncations and byte flips of real files: read fine or raise FormatError, nothing else."""
    rng = np.random.default_rng(7)
    sources = [shared(f"{DOT}/LFemur_20210820_202113_831.csv"), shared(f"{MTW}/MT_012005D6_009-001_00B421E6.txt"),
               shared(STO)]
    for i in range(60):
        src = sources[i % 3]
        data = bytearray(src.read_bytes()[:30000])
        for pos in rng.integers(0, len(data), size=int(rng.integers(1, 6))):
            data[pos] = int(rng.integers(0, 256))
        dst = tmp_path / f"f{i}{src.suffix}"
        dst.write_bytes(bytes(data[:int(rng.integers(1, len(data)))]))
        try:
            read_imu_recording(dst)
        except FormatError as exc:
            assert "\n" not in str(exc)
