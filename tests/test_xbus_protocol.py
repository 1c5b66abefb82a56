"""Xbus framing and MTData2 decoding against real captures (MTi-G-710, MTi-300) and round trips."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pytest

from _xbus_util import format_messages, format_output_config, go_float
from coach_live.errors import DecodeError
from coach_live.inertial.rotations import matrix_to_quat
from drivers.xbus import protocol as xp

DATA = Path(__file__).parent / "data"
CONFIGS = [1, 2, 3, 4, 5]


@pytest.mark.parametrize("n", CONFIGS)
def test_mtig710_output_matches_golden_text(n):
    d = DATA / "xbus-mtig710" / str(n)
    msgs = xp.parse_stream((d / "output.bin").read_bytes())
    assert len(msgs) == 100 and all(m.mid == xp.MID_MTDATA2 for m in msgs)
    text = format_messages([xp.decode_mtdata2(m.data) for m in msgs])
    assert text == (d / "output.golden").read_text()


@pytest.mark.parametrize("n", CONFIGS)
def test_mtig710_messages_and_outputconfig_golden(n):
    d = DATA / "xbus-mtig710" / str(n)
    parser = xp.XbusParser()
    msgs = parser.feed((d / "output.bin").read_bytes())
    assert parser.garbage_bytes == 0 and parser.checksum_errors == 0
    lines = (d / "messages.golden").read_text().split()
    assert [xp.encode_message(m.mid, m.data, m.bid).hex() for m in msgs] == lines
    pairs = xp.decode_output_configuration((d / "outputconfig.bin").read_bytes())
    assert format_output_config(pairs) == (d / "outputconfig.golden").read_text().rstrip("\n")


def test_mtig710_first_message_values():
    msgs = xp.parse_stream((DATA / "xbus-mtig710" / "1" / "output.bin").read_bytes())
    items = {i.spec.name: i for i in xp.decode_mtdata2(msgs[0].data)}
    assert items["PacketCounter"].value == 43398
    assert items["SampleTimeFine"].value == 51703123
    assert items["Acceleration"].value == (-0.017374228686094284, -7.255744934082031, -1.209552526473999)
    assert "EulerAngles" not in items


def _mti300_examples() -> list[tuple[bytes, str]]:
    text = (DATA / "xbus-mti300" / "mtmanager_packets.md").read_text()
    raws = re.findall(r"## Raw Data\s*```\s*([0-9A-F ]+?)\s*```", text)
    infos = re.findall(r"## Decoded Info\s*```\s*(\{.*?\})\s*```", text, re.S)
    return [(bytes.fromhex(r), i) for r, i in zip(raws, infos)]


def _documented(info: str) -> dict[str, object]:
    out: dict[str, object] = {}
    starts = list(re.finditer(r"\((\w+)[^,(]*, \d+ bytes, ", info))
    for k, m in enumerate(starts):
        seg = info[m.end(): starts[k + 1].start() if k + 1 < len(starts) else len(info)]
        name = m.group(1)
        if name in ("PacketCounter", "SampleTimeFine"):
            out[name] = int(re.match(r"(\d+)", seg).group(1))
        elif name == "BaroPressure":
            out[name] = int(re.search(r"Pressure: (\d+)", seg).group(1))
        elif name == "StatusWord":
            out[name] = int(re.match(r"([01]{32})", seg).group(1), 2)
        else:
            out[name] = tuple(float(v) for v in re.findall(r":\s+(-?\d+\.\d+)", seg))
    return out


def test_mti300_payloads_decode_to_documented_values():
    examples = _mti300_examples()
    assert [len(r) for r, _ in examples] == [139, 132, 117, 146, 139, 38]
    for raw, info in examples:
        want = _documented(info)
        got = {i.spec.name: i.value for i in xp.decode_mtdata2(raw)}
        assert set(got) == set(want)
        for name, value in want.items():
            if isinstance(value, tuple):
                assert np.allclose(got[name], value, rtol=0, atol=5.1e-9), name
            else:
                assert got[name] == value, name


def test_every_precision_round_trips():
    values = (0.5, -1.25, 3.0000019073486328)
    for prec in xp.PRECISION_NAMES:
        xdi = 0x4020 | prec
        payload = xp.encode_mtdata2([(xdi, values)])
        assert payload[2] == 3 * xp.PRECISION_SIZES[prec]
        (item,) = xp.decode_mtdata2(payload)
        assert item.precision == prec and item.spec.name == "Acceleration"
        assert np.allclose(item.value, values, atol=2e-6 if prec == xp.PREC_FP1220 else 1e-7)
    # FP16.32 is fraction first, then the signed integer part.
    raw = struct.pack(">HB", 0x0812, 6) + struct.pack(">Ih", 0x40000000, -2)
    assert xp.decode_mtdata2(raw)[0].value == (-1.75,)


@pytest.mark.parametrize("coords", [xp.COORD_NED, xp.COORD_NWU])
def test_world_frame_quantities_convert_to_enu(coords):
    m = {xp.COORD_NED: np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1.0]]),
         xp.COORD_NWU: np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])}[coords]
    # A sensor rotated 30 degrees about ENU up: express its orientation in the other frame.
    a = np.radians(30)
    r_enu = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    r_other = m.T @ r_enu
    item = xp.decode_mtdata2(xp.encode_mtdata2([(0x2023 | coords, r_other.ravel(order="F"))]))[0]
    assert np.allclose(xp.to_enu(item).reshape(3, 3, order="F"), r_enu)
    q_other = matrix_to_quat(r_other)
    qitem = xp.decode_mtdata2(xp.encode_mtdata2([(0x2013 | coords, q_other)]))[0]
    q = xp.to_enu(qitem)
    assert np.allclose(np.abs(q), np.abs(matrix_to_quat(r_enu)))
    vel = xp.decode_mtdata2(xp.encode_mtdata2([(0xD013 | coords, m.T @ [1.0, 2.0, 3.0])]))[0]
    assert np.allclose(xp.to_enu(vel), [1.0, 2.0, 3.0])
    acc = xp.decode_mtdata2(xp.encode_mtdata2([(0x4023 | coords, [1.0, 2.0, 3.0])]))[0]
    assert np.allclose(xp.to_enu(acc), [1.0, 2.0, 3.0])  # sensor frame: untouched


def test_checksum_examples_from_reference():
    assert xp.encode_message(xp.MID_GOTO_CONFIG) == bytes.fromhex("FAFF3000D1")
    assert xp.encode_message(xp.MID_GOTO_CONFIG + 1) == bytes.fromhex("FAFF3100D0")
    long = xp.encode_message(xp.MID_MTDATA2, bytes(300))
    assert long[3] == 0xFF and long[4:6] == (300).to_bytes(2, "big")
    assert xp.parse_stream(long)[0].data == bytes(300)


def test_parser_resyncs_after_garbage_and_counts_bad_checksums():
    good = xp.parse_stream((DATA / "xbus-mtig710" / "1" / "output.bin").read_bytes())[:5]
    frames = [xp.encode_message(m.mid, m.data) for m in good]
    bad = bytearray(frames[2])
    bad[10] ^= 0xFF
    stream = frames[0] + b"\xfa\x00\x13garbage\xfa" + frames[1] + bytes(bad) + frames[3] + frames[4]
    parser = xp.XbusParser()
    out = []
    for k in range(0, len(stream), 7):  # arrives in small pieces, as from a serial port
        out += parser.feed(stream[k:k + 7])
    assert [m.data for m in out] == [good[i].data for i in (0, 1, 3, 4)]
    assert parser.checksum_errors >= 1 and parser.garbage_bytes >= 11


def test_truncated_payload_is_a_decode_error():
    payload = xp.encode_mtdata2([(0x4020, (1.0, 2.0, 3.0))])
    with pytest.raises(DecodeError, match="claims"):
        xp.decode_mtdata2(payload[:-1])
    with pytest.raises(DecodeError, match="bytes, expected"):
        xp.decode_mtdata2(struct.pack(">HB", 0x4020, 8) + bytes(8))


def test_go_float_formatting():
    assert go_float(1.0) == "1" and go_float(0.0) == "0"
    assert go_float(3345081.75) == "3.34508175e+06" and go_float(703857.625) == "703857.625"
    assert go_float(-8.58306884765625e-05) == "-8.58306884765625e-05"
    assert go_float(0.00030612945556640625) == "0.00030612945556640625"


@pytest.mark.parametrize("prec", list(xp.PRECISION_NAMES))
def test_batch_decoder_matches_item_decoder(prec):
    rng = np.random.default_rng(prec)
    payloads = [xp.encode_mtdata2([(0x1020, k), (0x1060, 1000 * k), (0x2010 | prec, rng.normal(size=4)),
                                   (0x4020 | prec, rng.normal(size=3)), (0x8020 | prec, rng.normal(size=3))])
                for k in range(17)]
    dec = xp.BatchDecoder()
    fast = dec.decode(payloads)
    for i, p in enumerate(payloads):
        for item in xp.decode_mtdata2(p):
            assert np.array_equal(fast[item.spec.name][i], np.atleast_1d(item.value)), item.spec.name
    # a payload of another layout (or a changed header) falls back and still decodes right
    odd = xp.encode_mtdata2([(0x1020, 5), (0x4020 | prec, (1.0, 2.0, 3.0)), (0x8020 | prec, (0.5, 0.5, 0.5))])
    mixed = dec.decode(payloads[:2] + [odd])
    assert mixed["PacketCounter"][2, 0] == 5 and np.isnan(mixed["Quaternion"][2]).all()
    assert np.array_equal(mixed["Acceleration"][0], fast["Acceleration"][0])


def test_each_damaged_message_counts_once():
    good = xp.parse_stream((DATA / "xbus-mtig710" / "1" / "output.bin").read_bytes())[:8]
    frames = [bytearray(xp.encode_message(m.mid, m.data)) for m in good]
    for k in (2, 3, 4):
        frames[k][-1] ^= 0x01  # three damaged checksums in a row
    frames[6][3] ^= 0x40  # a damaged length: the parser must hunt for the next message
    parser = xp.XbusParser()
    out = parser.feed(b"".join(bytes(f) for f in frames) + bytes(xp.encode_message(0x36, b"")))
    assert [m.data for m in out[:4]] == [good[i].data for i in (0, 1, 5, 7)]
    assert parser.checksum_errors == 4
