"""Conformance of the emulator's Protocol 2.0 codec and instruction semantics (no pty, no clock).

Golden packets: the e-manual examples and the bytes captured from dynamixel-sdk 4.1.0 on a pty
(shared/reference/dynamixel-zenoh-systemd-notes.md, sections 1.1 and 1.7).
"""

import pytest

from vsd.sim_drivers.dynamixel_emulator import protocol as P
from vsd.sim_drivers.dynamixel_emulator.chain import Chain

pytestmark = pytest.mark.timeout(10)

GOLDEN = {
    "ping": "ff ff fd 00 01 03 00 01 19 4e",
    "ping status (e-manual)": "ff ff fd 00 01 07 00 55 00 06 04 26 65 5d",
    "read 132,4": "ff ff fd 00 01 07 00 02 84 00 04 00 1d 15",
    "write 116<-512": "ff ff fd 00 01 09 00 03 74 00 00 02 00 00 ca 89",
    "sync read (e-manual)": "ff ff fd 00 fe 09 00 82 84 00 04 00 01 02 ce fa",
    "sync write (e-manual)": "ff ff fd 00 fe 11 00 83 74 00 04 00 01 96 00 00 00 02 aa 00 00 00 82 87",
    "bulk read (e-manual)": "ff ff fd 00 fe 0d 00 92 01 90 00 02 00 02 92 00 01 00 1a 05",
    "read 70,1": "ff ff fd 00 01 07 00 02 46 00 01 00 3c a3",
    "write 64<-1": "ff ff fd 00 01 06 00 03 40 00 01 db 66",
    "sync write 104": "ff ff fd 00 fe 11 00 83 68 00 04 00 01 64 00 00 00 02 9c ff ff ff 5a 21",
    "sync read 128,8": "ff ff fd 00 fe 09 00 82 80 00 08 00 01 02 c8 ea",
    "bulk read 70/132": "ff ff fd 00 fe 0d 00 92 01 46 00 01 00 02 84 00 04 00 60 fb",
    "bulk write": "ff ff fd 00 fe 12 00 93 01 40 00 01 00 01 02 74 00 04 00 00 08 00 00 e9 84",
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_crc_golden_vectors(name):
    pkt = bytes.fromhex(GOLDEN[name])
    assert P.crc16(pkt[:-2]) == pkt[-2] | (pkt[-1] << 8)


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_builder_reproduces_golden_packets(name):
    pkt = bytes.fromhex(GOLDEN[name])
    if pkt[7] == P.INST_STATUS:
        rebuilt = P.build_status(pkt[4], pkt[8], pkt[9:-2])
    else:
        rebuilt = P.build_packet(pkt[4], pkt[7], pkt[8:-2])
    assert rebuilt == pkt


def test_crc_check_value():
    # CRC-16/BUYPASS catalogue check value over ASCII "123456789"
    assert P.crc16(b"123456789") == 0xFEE8


def test_stuffing_round_trip_and_length():
    params = bytes([0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x00])  # Goal Position <- 0x00FDFFFF
    pkt = P.build_packet(1, P.INST_WRITE, params)
    assert pkt[7:-2] == bytes([0x03, 0x74, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x00])
    assert pkt[5] | (pkt[6] << 8) == 10  # LEN counts the inserted FD (the SDK bug sends 9)
    assert P.crc16(pkt[:-2]) == pkt[-2] | (pkt[-1] << 8)  # CRC over the stuffed bytes
    (got,) = P.StreamParser().feed(pkt)
    assert isinstance(got, P.Packet) and got.params == params


def test_stuffing_of_repeated_patterns():
    data = bytes.fromhex("fffdfffffdfffffdfd")
    assert P.unstuff(P.stuff(data)) == data
    assert P.stuff(bytes.fromhex("fffffdfffffd")) == bytes.fromhex("fffffdfdfffffdfd")


def test_unstuffed_header_in_body_is_rejected():
    # what dynamixel-sdk 4.1.0 actually sends for Goal Position 0x00FDFFFF (notes 1.7)
    sdk_bytes = bytes.fromhex("ff ff fd 00 01 09 00 03 74 00 ff ff fd 00 c9 07")
    (got,) = P.StreamParser().feed(sdk_bytes)
    assert isinstance(got, P.BadPacket) and got.reason == "stuffing"


def test_parser_resyncs_after_noise_and_split_reads():
    pkt = bytes.fromhex(GOLDEN["read 132,4"])
    parser = P.StreamParser()
    stream = b"\x00\xff\x13" + pkt + pkt
    out = []
    for i in range(0, len(stream), 3):  # bytes arrive in small chunks
        out += parser.feed(stream[i:i + 3])
    assert [type(p) for p in out] == [P.Packet, P.Packet]
    assert parser.skipped_bytes == 3


def test_bad_crc_detected():
    pkt = bytearray.fromhex(GOLDEN["ping"])
    pkt[-1] ^= 0x01
    (got,) = P.StreamParser().feed(bytes(pkt))
    assert isinstance(got, P.BadPacket) and got.reason == "crc"


# ---------------------------------------------------------------- instruction semantics
BAUD = 57600


def _exchange(chain, pkt, now=0.0):
    replies = chain.receive(pkt, BAUD, now)
    parser = P.StreamParser(status=True)
    out = []
    for _, data in replies:
        out += parser.feed(data)
    return out


def _status(chain, dxl_id, inst, params=b"", now=0.0):
    return _exchange(chain, P.build_packet(dxl_id, inst, params), now)


def test_ping_reports_model_1020_and_factory_defaults():
    chain = Chain([1, 2])
    (st,) = _status(chain, 1, P.INST_PING)
    assert st.error == 0 and P.u16(st.params) == 1020
    s = chain.servo(1)
    assert s.baud_bps == 57600 and s.mem[9] == 250 and s.mem[11] == 3  # 57600, 500 us, position mode
    sts = _status(chain, P.BROADCAST_ID, P.INST_PING)
    assert [x.dxl_id for x in sts] == [1, 2]


def test_status_errors():
    chain = Chain([1])
    rd = lambda a, n: _status(chain, 1, P.INST_READ, P.le_bytes(a, 2) + P.le_bytes(n, 2))[0]
    wr = lambda a, d: _status(chain, 1, P.INST_WRITE, P.le_bytes(a, 2) + d)[0]
    assert rd(132, 4).error == 0 and P.from_le(rd(132, 4).params, True) == 2048
    assert rd(300, 4).error == P.ERR_ACCESS  # beyond the table
    assert wr(0, b"\x00\x00").error == P.ERR_ACCESS  # Model Number is read-only
    assert wr(132, P.le_bytes(0, 4)).error == P.ERR_ACCESS  # Present Position is read-only
    assert wr(104, b"\x00\x00").error == P.ERR_DATA_LENGTH  # half of Goal Velocity
    assert wr(11, b"\x02").error == P.ERR_DATA_RANGE  # no operating mode 2
    assert wr(11, b"\x01").error == 0
    assert wr(104, P.le_bytes(201, 4)).error == P.ERR_DATA_RANGE  # > Velocity Limit 200
    assert wr(104, P.le_bytes(-200, 4)).error == 0
    assert wr(64, b"\x01").error == 0
    assert wr(44, P.le_bytes(100, 4)).error == P.ERR_ACCESS  # EEPROM while torque on
    (bad,) = _status(chain, 1, 0x7F)
    assert bad.error == P.ERR_INSTRUCTION
    corrupt = bytearray(P.build_packet(1, P.INST_PING))
    corrupt[-2] ^= 0xFF
    (crc,) = _exchange(chain, bytes(corrupt))
    assert crc.error == P.ERR_CRC


def test_alert_bit_and_shutdown_until_reboot():
    chain = Chain([1])
    s = chain.servo(1)
    s.write(64, b"\x01")
    s.inject_hardware_error(1 << 5)  # overload: in the default Shutdown mask 52
    assert not s.torque
    (st,) = _status(chain, 1, P.INST_PING)
    assert st.error & P.ALERT
    (st,) = _status(chain, 1, P.INST_WRITE, P.le_bytes(64, 2) + b"\x01")
    assert st.error & P.ALERT and st.error & 0x7F == P.ERR_RESULT_FAIL
    _status(chain, 1, P.INST_REBOOT, now=1.0)
    assert s.hardware_error == 0
    assert _status(chain, 1, P.INST_PING, now=1.01) == []  # still booting
    (st,) = _status(chain, 1, P.INST_PING, now=1.2)
    assert st.error == 0


def test_reg_write_action_and_sync_bulk():
    chain = Chain([1, 2])
    for i in (1, 2):
        _status(chain, i, P.INST_REG_WRITE, P.le_bytes(65, 2) + b"\x01")
    assert chain.servo(1).mem[65] == 0 and chain.servo(1).mem[69] == 1
    assert _status(chain, P.BROADCAST_ID, P.INST_ACTION) == []
    assert chain.servo(1).mem[65] == 1 and chain.servo(2).mem[65] == 1
    _exchange(chain, bytes.fromhex(GOLDEN["bulk write"]))
    assert chain.servo(1).torque and chain.servo(2).value("Goal Position") == 2048
    sts = _exchange(chain, bytes.fromhex(GOLDEN["sync read 128,8"]))
    assert [s.dxl_id for s in sts] == [1, 2] and all(len(s.params) == 8 for s in sts)
    sts = _exchange(chain, bytes.fromhex(GOLDEN["bulk read 70/132"]))
    assert [(s.dxl_id, len(s.params)) for s in sts] == [(1, 1), (2, 4)]


def test_status_is_stuffed_when_data_contains_header():
    chain = Chain([1])
    s = chain.servo(1)
    s.write(11, b"\x01")
    s.write(104, P.le_bytes(-1, 4))  # FF FF FF FF
    s.write(108, P.le_bytes(253, 4))  # FD 00 00 00  -> FF FF FD in the read data
    pkt = P.build_packet(1, P.INST_READ, P.le_bytes(104, 2) + P.le_bytes(8, 2))
    (_, raw), = chain.receive(pkt, BAUD, 0.0)
    assert b"\xff\xff\xfd\xfd" in raw
    (st,) = P.StreamParser(status=True).feed(raw)
    assert P.from_le(st.params[:4], True) == -1 and P.from_le(st.params[4:], False) == 253


def test_no_reply_at_wrong_baud_and_reply_timing():
    chain = Chain([1])
    pkt = P.build_packet(1, P.INST_PING)
    assert chain.receive(pkt, 1_000_000, 0.0) == []
    (t, raw), = chain.receive(pkt, BAUD, 10.0)
    # instruction wire time + return delay 500 us + status wire time
    assert t == pytest.approx(10.0 + (len(pkt) + len(raw)) * 10 / BAUD + 500e-6, rel=1e-9)
    sync = bytes.fromhex(GOLDEN["sync read 128,8"])
    chain2 = Chain([1, 2])
    (t1, r1), (t2, r2) = chain2.receive(sync, BAUD, 0.0)
    assert t2 == pytest.approx(t1 + 500e-6 + len(r2) * 10 / BAUD)  # one after the other
    chain.servo(1).write(68, b"\x00")  # Status Return Level 0: only ping answers
    assert _status(chain, 1, P.INST_WRITE, P.le_bytes(65, 2) + b"\x01", now=11) == []
    assert len(_status(chain, 1, P.INST_PING, now=11)) == 1


def test_factory_reset_options():
    chain = Chain([3])
    s = chain.servo(3)
    s.write(8, b"\x03")
    s.write(9, b"\x00")
    assert _status(chain, 3, P.INST_FACTORY_RESET, b"\x02") == []  # deaf at 57600 now
    replies = chain.receive(P.build_packet(3, P.INST_FACTORY_RESET, b"\x02"), 1_000_000, 0.0)
    assert len(replies) == 1  # the status goes out before the reset
    assert s.dxl_id == 3 and s.mem[8] == 3 and s.mem[9] == 250  # ID and baud kept
    chain.receive(P.build_packet(3, P.INST_FACTORY_RESET, b"\xff"), 1_000_000, 1.0)
    assert s.dxl_id == 1 and s.mem[8] == 1


def test_velocity_dynamics_first_order_with_profile_acceleration():
    chain = Chain([1], tau_s=0.01)
    s = chain.servo(1)
    s.write(11, b"\x01")
    s.write(108, P.le_bytes(20, 4))  # 20 x 214.577 rev/min^2 = 7.49 rad/s^2
    s.write(64, b"\x01")
    s.write(104, P.le_bytes(100, 4))  # 2.40 rad/s
    t = 0.0
    for _ in range(100):  # 0.1 s: acceleration limited, so ~0.75 rad/s
        t += 0.001
        s.step(t)
    v = s.vel * 0.0239691227
    assert 0.6 < v < 0.8
    for _ in range(900):
        t += 0.001
        s.step(t)
    assert s.value("Present Velocity") == 100
    s.write(104, P.le_bytes(0, 4))
    for _ in range(1000):
        t += 0.001
        s.step(t)
    assert s.value("Present Velocity") == 0


def test_position_mode_respects_limits():
    chain = Chain([1])
    s = chain.servo(1)
    s.write(48, P.le_bytes(3000, 4))
    assert s.write(116, P.le_bytes(3500, 4)) == P.ERR_DATA_RANGE
    s.write(64, b"\x01")
    assert s.write(116, P.le_bytes(2900, 4)) == 0
    t = 0.0
    for _ in range(3000):
        t += 0.001
        s.step(t)
    assert abs(s.value("Present Position") - 2900) <= 2


def test_bus_watchdog_trips_and_locks_goals():
    chain = Chain([1])
    s = chain.servo(1)
    s.write(11, b"\x01")
    s.write(64, b"\x01")
    s.write(98, b"\x05")  # 100 ms
    s.write(104, P.le_bytes(150, 4))
    t = 0.0
    while t < 0.09:
        t += 0.001
        s.step(t)
    assert not s.watchdog_tripped and s.vel > 100
    t += 0.02
    s.step(t)
    assert s.watchdog_tripped and s.value("Bus Watchdog") == -1
    for _ in range(100):
        t += 0.001
        s.step(t)
    assert abs(s.vel) < 1.0
    assert s.write(104, P.le_bytes(10, 4)) == P.ERR_DATA_RANGE
    assert s.write(98, b"\x05") == P.ERR_DATA_RANGE  # must clear with 0 first
    assert s.write(98, b"\x00") == 0 and s.write(104, P.le_bytes(10, 4)) == 0


def test_fault_injection_no_reply_and_corrupt():
    chain = Chain([1], seed=3)
    from vsd.sim_drivers.dynamixel_emulator.chain import Faults

    chain.faults[1] = Faults(no_reply_count=2)
    assert _status(chain, 1, P.INST_PING) == [] and _status(chain, 1, P.INST_PING) == []
    assert len(_status(chain, 1, P.INST_PING)) == 1
    chain.faults[1] = Faults(corrupt_count=1)
    (_, raw), = chain.receive(P.build_packet(1, P.INST_PING), BAUD, 0.0)
    assert P.crc16(raw[:-2]) != raw[-2] | (raw[-1] << 8) or raw[:4] != P.HEADER or raw[5] != 7


def test_indirect_addresses_pack_scattered_fields():
    chain = Chain([1])
    s = chain.servo(1)
    # Indirect Address 1..3 -> Hardware Error Status (70), Present Position (132, 133)
    for k, target in enumerate((70, 132, 133)):
        assert s.write(168 + 2 * k, P.le_bytes(target, 2)) == 0
    s.inject_hardware_error(1 << 2)
    err, data = s.read(224, 3)
    assert err == 0 and data[0] == 0x04 and P.from_le(data[1:], False) == 2048
    s.write(168, P.le_bytes(65, 2))  # Indirect Data 1 now writes the LED
    assert s.write(224, b"\x01") == 0 and s.mem[65] == 1
