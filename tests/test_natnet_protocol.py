"""NatNet codec against real Motive captures (NatNet 2.5–3.0) and round trips for 2.5–4.2."""

from __future__ import annotations

import re
from decimal import ROUND_HALF_UP, Decimal

import numpy as np
import pytest

from _natnet_util import V2, V3, read_pcapng_udp, rich_frame, rich_modeldef
from coach_live.errors import DecodeError
from drivers.natnet import protocol as P


def _read(name: str) -> bytes:
    return (V3 / name).read_bytes()


# ------------------------------------------------------------------ NatNet 3.0 single packets


def test_mocap_frame_v3_values():
    m = P.decode(_read("mocapframe_packet_v3.bin"), (3, 0))
    assert m.msg_id == P.FRAMEOFDATA
    f = m.body
    assert f.frame_number == 162734
    assert f.marker_sets == []
    assert f.unlabeled.shape == (5, 3)
    np.testing.assert_allclose(f.unlabeled[0], (0.1272162, 1.5050275, -0.8858284), atol=1e-7)
    np.testing.assert_allclose(f.unlabeled[-1], (0.3213989, 1.4146513, -0.7529538), atol=1e-7)
    assert len(f.rigid_bodies) == 1
    rb = f.rigid_bodies[0]
    assert rb["id"] == 2
    np.testing.assert_allclose(rb["pos"], (0.1744466, 1.4471314, -0.7343040), atol=1e-7)
    np.testing.assert_allclose(rb["pos"], (0.17445, 1.44713, -0.73430), atol=5e-6)
    np.testing.assert_allclose(rb["rot"], (-0.05459423, 0.5099482, 0.04370357, -0.8573577), atol=1e-7)
    assert rb["error"] == pytest.approx(0.0005152203, rel=1e-6)
    assert rb["params"] == 1
    assert f.skeletons == []
    lab = f.labeled
    assert len(lab) == 6
    assert (lab["id"][0] >> 16, lab["id"][0] & 0xFFFF) == (2, 1)
    assert lab["size"][0] == pytest.approx(0.02143982, rel=1e-6)
    assert lab["params"][0] == 10
    assert lab["residual"][0] == pytest.approx(0.0002074828, rel=1e-6)
    assert (lab["id"][5] >> 16, lab["id"][5] & 0xFFFF) == (0, 50007)
    np.testing.assert_allclose(lab["pos"][5], (0.1708117, 1.5076591, -0.8402346), atol=1e-7)
    assert lab["params"][5] == 18 and lab["params"][5] & P.MARKER_UNLABELED
    assert f.force_plates == [] and f.devices == []
    assert (f.timecode, f.timecode_sub) == (0, 0)
    assert f.timestamp == pytest.approx(1356.1166666666666, abs=1e-9)
    assert round(f.timestamp, 3) == 1356.117
    assert (f.stamp_camera_mid_exposure, f.stamp_data_received, f.stamp_transmit) == (
        1416497730518, 1416497745808, 1416497748722)
    assert f.params == 0 and not f.models_changed
    assert f.trailing == 0


def test_mocap_frame_v3_reencodes_byte_for_byte():
    raw = _read("mocapframe_packet_v3.bin")
    assert P.encode_frame(P.decode(raw, (3, 0)).body, (3, 0)) == raw
    raw = _read("mocapframe_packet_occluded_v3.bin")
    assert P.encode_frame(P.decode(raw, (3, 0)).body, (3, 0)) == raw


def test_occluded_frame_v3():
    f = P.decode(_read("mocapframe_packet_occluded_v3.bin"), (3, 0)).body
    assert f.frame_number == 269007
    assert [(n, len(p)) for n, p in f.marker_sets] == [("FakeTree", 5), ("all", 5)]
    assert f.rigid_bodies["id"][0] == 7
    np.testing.assert_allclose(f.rigid_bodies["pos"][0], (-0.1541316, 0.2829448, 0.4706643), atol=1e-7)
    ids = f.labeled["id"]
    assert list(ids >> 16) == [7] * 4 and list(ids & 0xFFFF) == [2, 3, 4, 5]   # marker 1 occluded
    np.testing.assert_allclose(f.marker_sets[0][1][0], (-0.1684834, 0.2831866, 0.4908055), atol=1e-7)
    assert f.timestamp == pytest.approx(8966.9)
    assert f.trailing == 0


def test_serverinfo_connect_echo_modeldef_v3():
    info = P.decode(_read("serverinfo_packet_v3.bin")).body
    assert (info.app_name, info.app_version, info.natnet_version) == ("Motive", (2, 1, 0, 0), (3, 0, 0, 0))
    assert info.clock_hz == 3312787 and info.data_port == 1511
    assert info.multicast and info.multicast_group == "239.255.42.99"
    for name, mid in (("connect_packet_v3.bin", P.CONNECT), ("discovery_packet_v3.bin", P.DISCOVERY)):
        m = P.decode(_read(name))
        assert m.msg_id == mid
        assert (m.body.name, m.body.app_version, m.body.natnet_version) == ("NatNetLib", (3, 0, 0, 0), (3, 0, 0, 0))
        assert P.encode_sender(mid, m.body) == _read(name)
    assert P.decode(_read("echorequest_packet_v3.bin")).body == 278554190
    er = P.decode(_read("echoresponse_packet_v3.bin")).body
    assert (er.request, er.received) == (278554190, 1416498545924)
    assert P.encode_echo_request(278554190) == _read("echorequest_packet_v3.bin")
    assert P.encode_echo_response(278554190, 1416498545924) == _read("echoresponse_packet_v3.bin")
    req = P.decode(_read("requestmodeldef_packet_v3.bin"))
    assert req.msg_id == P.REQUEST_MODELDEF and P.encode_empty(P.REQUEST_MODELDEF) == _read("requestmodeldef_packet_v3.bin")
    md = P.decode(_read("modeldef_packet_v3.bin"), (3, 0)).body
    assert len(md.descriptions) == 3
    rb, ms1, ms2 = md.descriptions
    assert isinstance(rb, P.RigidBodyDescription)
    assert (rb.name, rb.id, rb.parent_id, rb.offset) == ("RaceQuad", 2, -1, (0.0, 0.0, 0.0))
    assert rb.marker_offsets.shape == (5, 3)
    np.testing.assert_allclose(rb.marker_offsets[0], (0.16115899, 0.0350516, -0.0321813), atol=1e-7)
    assert (ms1.name, ms1.markers) == ("RaceQuad", [f"Marker{i}" for i in range(1, 6)])
    assert (ms2.name, ms2.markers) == ("all", [f"RaceQuad_{i}" for i in range(1, 6)])
    assert P.encode_modeldef(md, (3, 0)) == _read("modeldef_packet_v3.bin")


def test_serverinfo_name_stops_at_first_nul():
    raw = _read("serverinfo_packet_v3.bin")
    assert b"Motive\0" in raw and raw[4 + 7:4 + 256].strip(b"\0")      # stale bytes after the NUL
    assert P.decode(raw).body.app_name == "Motive"


# ------------------------------------------------------------------ the captured session


def test_pcapng_session_decodes_in_order():
    packets = read_pcapng_udp(V3 / "raw" / "traffic.pcapng")
    assert len(packets) == 550
    frames = [p for p in packets if p["dport"] == 1511]
    assert len(frames) == 518
    assert all(p["src"] == "192.168.0.106" and p["dst"] == "239.255.42.99" for p in frames)
    decoded = [P.decode(p["payload"], (3, 0)) for p in frames]
    assert all(m.msg_id == P.FRAMEOFDATA and m.body.trailing == 0 for m in decoded)
    numbers = [m.body.frame_number for m in decoded]
    assert numbers == list(range(162734, 163252))
    stamps = np.array([m.body.timestamp for m in decoded])
    assert stamps[0] == pytest.approx(1356.116667, abs=1e-6) and stamps[-1] == pytest.approx(1360.425, abs=1e-6)
    np.testing.assert_allclose(np.diff(stamps), 1 / 120, atol=1e-6)
    rb = np.array([m.body.rigid_bodies["pos"][0] for m in decoded])
    assert np.ptp(rb, axis=0).max() < 5e-5                                  # stationary within 0.05 mm
    assert {(len(m.body.labeled), len(m.body.unlabeled), len(m.body.rigid_bodies)) for m in decoded} == {(6, 5, 1)}
    assert P.encode_frame(decoded[0].body, (3, 0)) == (V3 / "mocapframe_packet_v3.bin").read_bytes()
    # every command-port packet decodes too, and the fixtures sit where the README says
    others = [P.decode(p["payload"], (3, 0)) for p in packets if p["dport"] != 1511]
    ids = [m.msg_id for m in others]
    assert ids.count(P.ECHOREQUEST) == 9 and ids.count(P.ECHORESPONSE) == 9
    assert P.UNRECOGNIZED_REQUEST in ids and P.RESPONSE in ids
    for name, index in (("discovery_packet_v3.bin", 0), ("serverinfo_packet_v3.bin", 1),
                        ("connect_packet_v3.bin", 2), ("mocapframe_packet_v3.bin", 10),
                        ("modeldef_packet_v3.bin", 20), ("echorequest_packet_v3.bin", 45)):
        assert packets[index]["payload"] == (V3 / name).read_bytes()


def _sample_client_frames(text: str) -> list[dict]:
    """The frames OptiTrack's SampleClient printed, as the strings it printed (2 decimals)."""
    frames: list[dict] = []
    lines = text.splitlines()
    for k, line in enumerate(lines):
        if line.startswith("FrameID : "):
            frames.append({"id": int(line.split(":")[1]), "other": [], "rigid": [], "labeled": []})
        elif not frames:
            continue
        elif line.startswith("Timestamp : "):
            frames[-1]["timestamp"] = line.split(":")[1].strip()
        elif re.match(r"Other Marker \d+ : ", line):
            frames[-1]["other"].append(tuple(line.split(":")[1].split()))
        elif line.startswith("Rigid Body [ID="):
            head = dict(re.findall(r"(\w+)=(\S+?)[\s\]]", line))
            frames[-1]["rigid"].append((head["ID"], head["Error"], head["Valid"], tuple(lines[k + 2].split())))
        elif line.startswith("Labeled Marker ["):
            flags = dict(re.findall(r"(\w+)=(-?[\d.]+(?:,-?[\d.]+)*)", line))
            frames[-1]["labeled"].append(tuple(flags[key] for key in (
                "ModelID", "MarkerID", "Occluded", "PCSolved", "ModelSolved", "size", "pos")))
    return frames


def test_pcapng_matches_sample_client_output():
    """OptiTrack's SampleClient is the oracle: for each of the 251 frames it printed, our decode of
    the same packet prints the same frame number, timestamp, unlabelled markers, rigid body
    (id, error, valid, position, orientation) and labelled markers (model id, marker id, flags,
    size, position), value by value at the printed precision."""
    text = (V3 / "raw" / "SampleClient_output.txt").read_text(errors="replace")
    printed = _sample_client_frames(text)
    assert "Mocap Framerate : 120.00" in text
    assert [f["id"] for f in printed] == list(range(162734, 162985))
    packets = [p for p in read_pcapng_udp(V3 / "raw" / "traffic.pcapng") if p["dport"] == 1511]
    ours = {f.frame_number: f for f in (P.decode(p["payload"], (3, 0)).body for p in packets)}

    def fmt(*values) -> tuple[str, ...]:
        """``%.2f`` as the Windows C runtime SampleClient ran on prints: the value's first 17
        significant digits rounded half away from zero (1356.17499999999995 prints 1356.18)."""
        return tuple(str(Decimal(f"{float(v):.17g}").quantize(Decimal("0.01"), ROUND_HALF_UP)) for v in values)

    for want in printed:
        f = ours[want["id"]]
        assert fmt(f.timestamp) == (want["timestamp"],), want["id"]
        assert [fmt(*m) for m in f.unlabeled] == want["other"], want["id"]
        assert [(str(rb["id"]), fmt(rb["error"])[0], str(int(rb["params"]) & 1), fmt(*rb["pos"], *rb["rot"]))
                for rb in f.rigid_bodies] == want["rigid"], want["id"]
        assert [(str(m["id"] >> 16), str(m["id"] & 0xFFFF), str(int(bool(m["params"] & P.MARKER_OCCLUDED))),
                 str(int(bool(m["params"] & P.MARKER_PC_SOLVED))), str(int(bool(m["params"] & P.MARKER_MODEL_SOLVED))),
                 fmt(m["size"])[0], ",".join(fmt(*m["pos"]))) for m in f.labeled] == want["labeled"], want["id"]


# ------------------------------------------------------------------ NatNet 2.x


@pytest.mark.parametrize("motive,version,numbers", [
    ("1.5.0", (2, 5), (92881, 92882)),
    ("1.7.2", (2, 7), (411213, 411214)),
    ("1.9.0", (2, 9), (11823217, 11823218)),
])
def test_natnet2_frames_decode_exactly(motive, version, numbers):
    info = P.decode((V2 / f"frame-motive-{motive}-000.bin").read_bytes()).body
    assert info.app_name == "NatNetLib" and info.version == version and info.clock_hz is None
    frames = [P.decode((V2 / f"frame-motive-{motive}-00{k}.bin").read_bytes(), version).body for k in (1, 2)]
    assert tuple(f.frame_number for f in frames) == numbers
    for f in frames:
        assert f.trailing == 0
        assert len(f.rigid_bodies) == 1 and len(f.labeled) == 3
        assert len(f.rigid_body_markers[0].pos) == 3
        assert len(f.marker_sets) == 2 and f.marker_sets[1][0] == "all"
        raw_version = version
        assert P.encode_frame(f, raw_version) == (V2 / f"frame-motive-{motive}-00{frames.index(f) + 1}.bin").read_bytes()
    if motive == "1.5.0":
        assert [n for n, _ in frames[0].marker_sets] == ["Rigid Body 1", "all"] and len(frames[0].unlabeled) == 2
    if motive == "1.7.2":
        assert [f.timestamp for f in frames] == pytest.approx([3426.775, 3426.7833], abs=1e-4)
        assert frames[0].params == 0
    if motive == "1.9.0":
        assert frames[0].marker_sets[0][0] == "Triangle" and len(frames[0].unlabeled) == 0
        assert frames[0].rigid_bodies["id"][0] == 2 and frames[0].force_plates == []
        assert [f.timestamp for f in frames] == pytest.approx([98526.808333, 98526.816667], abs=1e-5)


# ------------------------------------------------------------------ round trips, every version


@pytest.mark.parametrize("version", P.SUPPORTED_VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_frame_round_trip(version):
    f = rich_frame(version, seed=version[0] * 10 + version[1])
    raw = P.encode_frame(f, version)
    g = P.decode(raw, version).body
    assert g.trailing == 0
    assert P.encode_frame(g, version) == raw
    assert g.frame_number == f.frame_number
    np.testing.assert_array_equal(g.labeled["pos"], f.labeled["pos"])
    np.testing.assert_array_equal(g.labeled["id"], f.labeled["id"])
    assert g.models_changed == (version >= (2, 6))
    assert len(g.skeletons) == (1 if version >= (2, 1) else 0)
    assert len(g.assets) == (1 if version >= (4, 1) else 0)
    assert g.timestamp == f.timestamp
    assert (g.stamp_transmit, g.precision_secs) == (f.stamp_transmit, f.precision_secs)
    if version >= (2, 9):
        np.testing.assert_array_equal(g.force_plates[0].channels[5], f.force_plates[0].channels[5])


@pytest.mark.parametrize("version", P.SUPPORTED_VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
def test_modeldef_round_trip(version):
    md = rich_modeldef(version)
    raw = P.encode_modeldef(md, version)
    back = P.decode(raw, version).body
    assert [type(d) for d in back.descriptions] == [type(d) for d in md.descriptions]
    assert P.encode_modeldef(back, version) == raw
    assert back.descriptions[0].markers == ["m1", "m2", "m3"]
    if version >= (4, 0):
        assert back.descriptions[1].marker_names == ["a", "b", "c"]


def test_messages_round_trip():
    info = P.ServerInfo("Sim", (1, 2, 3, 4), (4, 1, 0, 0), 10_000_000, 1511, False, "239.255.42.99")
    raw = P.encode_serverinfo(info)
    assert len(raw) == 4 + 279 and P.decode(raw).body == info
    old = P.ServerInfo("Old", (1, 5, 0, 0), (2, 5, 0, 0))
    assert len(P.encode_serverinfo(old)) == 4 + 264
    assert P.decode(P.encode_request("Bitstream,4.1")).body == "Bitstream,4.1"
    assert P.decode(P.encode_response(0)).body == 0
    assert P.decode(P.encode_response("Bitstream,4.1")).body == "Bitstream,4.1"
    assert P.decode(P.encode_empty(P.KEEPALIVE)).msg_id == P.KEEPALIVE
    # natnetsdk's KEEPALIVE declares 0 bytes and carries one; its CONNECT is 271 bytes of "Ping..."
    assert P.decode(b"\x0a\x00\x00\x00\x00").msg_id == P.KEEPALIVE
    ping = P.decode(P.packet(P.CONNECT, b"Ping" + bytes(266) + b"\0"))
    assert ping.msg_id == P.CONNECT and ping.body.name == "Ping"
    assert P.decode(P.packet(P.CONNECT, b"Ping\0")).body.name == "Ping"


def test_parse_version():
    assert P.parse_version("4.1") == (4, 1) and P.parse_version("3.1.0.0") == (3, 1)
    with pytest.raises(DecodeError, match="not supported"):
        P.parse_version("9.9")
    with pytest.raises(DecodeError, match="MAJOR.MINOR"):
        P.parse_version("x")


@pytest.mark.parametrize("raw,what", [
    (b"", "shorter than its 4-byte header"),
    (b"\x07\x00\x10\x00abc", "declares 16 payload bytes"),
    (b"\x07\x00\x04\x00\x01\x00\x00\x00", "truncated"),
    (b"\x07\x00\x08\x00\x01\x00\x00\x00\xff\xff\xff\x7f", "count"),
    (b"\xc8\x00\x00\x00", "unknown NatNet message id 200"),
])
def test_malformed_packets_raise_decode_error(raw, what):
    with pytest.raises(DecodeError, match=what):
        P.decode(raw, (3, 0))


def test_every_truncation_of_real_packets_raises_decode_error():
    """Cutting a real packet anywhere before its end-of-data tag is reported, never mis-read."""
    for name, tail in (("mocapframe_packet_v3.bin", 4), ("mocapframe_packet_occluded_v3.bin", 4),
                       ("modeldef_packet_v3.bin", 0), ("serverinfo_packet_v3.bin", 279 - 264)):
        raw = (V3 / name).read_bytes()
        full = len(raw) - 4
        for n in range(full - tail):            # cut the payload, keep the header consistent
            cut = raw[:2] + n.to_bytes(2, "little") + raw[4:4 + n]
            with pytest.raises(DecodeError):
                P.decode(cut, (3, 0))
