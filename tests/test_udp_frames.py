"""UDP frames: round trip, rejection of damaged frames, link statistics, and docs/udp-protocol.md against the code."""

import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from app.drivers import udp_frames as uf
from app.drivers.udp_frames import ActuatorFrame, FrameError, LinkStats, SensorFrame

DOC = (Path(__file__).resolve().parents[1] / "docs" / "udp-protocol.md").read_text()

SENSOR = SensorFrame(seq=1234, t_us=5_000_250, flags=0, p_lv_Pa=102658.22, p_ao_Pa=113324.0, h_lv_m=0.035,
                     h_ao_m=0.0352, q_pump_m3_s=7.5e-5, q_back_m3_s=7.4e-5, pump_speed_Hz=86.667,
                     blood_temp_K=310.15, x_hv_steps=1193, valid=uf.ALL_SENSORS_VALID,
                     inputs=uf.INPUT_SAFETY_VALVE_LV_OPEN | uf.INPUT_SAFETY_VALVE_AO_OPEN)
ACTUATOR = ActuatorFrame(seq=1230, t_us=7_000_400, flags=0, echo_seq=1234, echo_t_us=5_000_250, x_pv_lv=0.125,
                         x_pv_ao=-0.25, u_gp_V=1.5, pump_speed_Hz=86.667, x_hv_steps=1193,
                         outputs=uf.OUTPUT_SAFETY_VALVE_LV_OPEN | uf.OUTPUT_SAFETY_VALVE_AO_OPEN)
"""The examples of docs/udp-protocol.md section 8."""


def _as_float32(frame):
    return type(frame)(*(float(np.float32(v)) if isinstance(v, float) else v for v in frame))


def test_frames_round_trip_at_float32_precision():
    for frame, size in ((SENSOR, 68), (ACTUATOR, 60)):
        data = (uf.encode_sensor if isinstance(frame, SensorFrame) else uf.encode_actuator)(frame)
        assert len(data) == size
        assert uf.decode(data) == _as_float32(frame)
    nan_frame = SENSOR._replace(p_lv_Pa=float("nan"), valid=uf.ALL_SENSORS_VALID & ~1, flags=uf.FLAG_SAFE_STATE)
    decoded = uf.decode(uf.encode_sensor(nan_frame))
    assert np.isnan(decoded.p_lv_Pa) and decoded.valid == 0x3FE and decoded.flags == uf.FLAG_SAFE_STATE
    wrapped = uf.decode(uf.encode_actuator(ACTUATOR._replace(seq=2**32 + 5, x_hv_steps=1192.6)))
    assert (wrapped.seq, wrapped.x_hv_steps) == (5, 1193)


def test_every_damaged_byte_is_rejected_and_counted():
    stats = LinkStats()
    for good in (uf.encode_sensor(SENSOR), uf.encode_actuator(ACTUATOR)):
        for i in range(len(good)):
            for bit in range(8):
                bad = bytearray(good)
                bad[i] ^= 1 << bit
                with pytest.raises(FrameError):
                    uf.decode(bytes(bad))
                stats.record_corrupt()
        for bad in (good[:-1], good + b"\0", b""):
            with pytest.raises(FrameError):
                uf.decode(bad)
    assert stats.corrupt == 8 * (68 + 60)


def test_off_limit_commands_are_refused_by_encoder_and_decoder():
    for field, value in (("x_pv_lv", 1.5), ("x_pv_ao", float("nan")), ("u_gp_V", 3.4), ("x_hv_steps", 1301),
                         ("pump_speed_Hz", 151.0)):
        with pytest.raises(ValueError, match=field):
            uf.encode_actuator(ACTUATOR._replace(**{field: value}))
    # A well-formed frame with a valid CRC but a slide of 2.0 still fails the receive checks.
    body = bytearray(uf.encode_actuator(ACTUATOR)[:-4])
    struct.pack_into("<f", body, 32, 2.0)
    with pytest.raises(FrameError, match="x_pv_lv"):
        uf.decode(bytes(body) + struct.pack("<I", zlib.crc32(body)))
    version_2 = bytearray(uf.encode_sensor(SENSOR)[:-4])
    version_2[2] = 2
    with pytest.raises(FrameError, match="version"):
        uf.decode(bytes(version_2) + struct.pack("<I", zlib.crc32(version_2)))


def _feed(seqs, transit_us=100, late_after_us=500):
    stats = LinkStats(late_after_us=late_after_us)
    used = [seq for seq in seqs if stats.accept(seq, sent_us=seq * 500, arrival_us=seq * 500 + transit_us)]
    return stats, used


def test_link_stats_count_gaps_duplicates_and_reordering():
    stats, used = _feed(range(10))
    assert stats.as_dict() == {"received": 10, "lost": 0, "late": 0, "duplicate": 0, "out_of_order": 0,
                               "corrupt": 0, "foreign": 0, "resyncs": 0}
    stats, used = _feed([0, 1, 2, 5, 6, 10])
    assert (stats.lost, stats.received) == (5, 6)
    stats, used = _feed([0, 1, 3, 2, 4, 4, 1, 7, 5])
    assert used == [0, 1, 3, 4, 7]
    assert (stats.received, stats.lost, stats.duplicate, stats.out_of_order) == (7, 1, 2, 2)  # 6 never came
    top = 2**32
    stats, used = _feed([top - 2, top - 1, 0, 1, 3])  # wraps like the u32 on the wire
    assert (stats.lost, stats.out_of_order, used) == (1, 0, [top - 2, top - 1, 0, 1, 3])
    stats, used = _feed([9000, 9001, 9002, 0, 1, 2])  # the sender restarted
    assert (stats.resyncs, stats.lost, stats.out_of_order, used) == (1, 0, 0, [9000, 9001, 9002, 0, 1, 2])


def test_link_stats_count_frames_later_than_the_stream_minimum_transit():
    stats = LinkStats(late_after_us=500)
    transits = [120, 100, 130, 650, 599, 900, 110]  # µs; minimum 100
    for seq, transit in enumerate(transits):
        assert stats.accept(seq, sent_us=1_000_000 + seq * 500, arrival_us=9_000_000 + seq * 500 + transit)
    assert stats.late == 2  # 650 and 900 exceed 100 + 500; 599 does not


def _doc_hex(kind: str) -> bytes:
    block = re.search(rf"<!-- example: {kind} -->\s*```\n(.*?)```", DOC, re.S).group(1)
    return bytes.fromhex("".join(line[6:] for line in block.strip().splitlines()))


def _doc_table(heading: str) -> list[tuple[int, int, str, str]]:
    section = DOC.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| (\d+) \| (\d+) \| (\S+) \| (\w+) \|", section, re.M)
    return [(int(offset), int(size), kind, name) for offset, size, kind, name in rows]


_CODES = {"char[2]": "2s", "u8": "B", "u16": "H", "u32": "I", "u64": "Q", "i32": "i", "f32": "f"}


@pytest.mark.parametrize("kind, frame, encode", [("sensor", SENSOR, uf.encode_sensor),
                                                 ("actuator", ACTUATOR, uf.encode_actuator)])
def test_the_documented_layout_and_hex_example_match_the_code(kind, frame, encode):
    data = _doc_hex(kind)
    assert data == encode(frame)
    decoded = uf.decode(data)
    assert decoded == _as_float32(frame)
    crc = int(re.search(rf"{kind.capitalize()}.*?CRC32 over bytes 0-{len(data) - 5} =\s+(0x[0-9a-f]+)", DOC,
                        re.S).group(1), 16)
    assert crc == zlib.crc32(data[:-4]) == struct.unpack_from("<I", data, len(data) - 4)[0]
    expected = {"magic": b"HM", "version": 1, "type": 1 if kind == "sensor" else 2,
                "payload_length": len(data) - 24, "reserved": 0, "crc32": crc, **decoded._asdict()}
    rows = _doc_table("## 3. Header") + _doc_table(f"## {4 if kind == 'sensor' else 5}.")
    assert rows[0][0] == 0 and sum(size for _, size, _, _ in rows) == len(data)
    for (offset, size, code, name), following in zip(rows, rows[1:] + [(len(data),)]):
        assert offset + size == following[0] and struct.calcsize("<" + _CODES[code]) == size, name
        assert struct.unpack_from("<" + _CODES[code], data, offset)[0] == expected[name], name


def test_documented_crc_check_value_holds():
    assert "0xCBF43926" in DOC and zlib.crc32(b"123456789") == 0xCBF43926
