"""The emulator seen through the unmodified dynamixel-sdk on its pty, like a USB adapter."""

import time

import dynamixel_sdk as sdk
import pytest

pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def bus(emulator):
    port = sdk.PortHandler(emulator.link)
    ph = sdk.PacketHandler(2.0)
    assert port.openPort()
    try:
        yield port, ph, emulator.control()
    finally:
        port.closePort()


def test_factory_baud_and_broadcast_ping(bus):
    port, ph, _ = bus
    assert port.getBaudRate() == 1_000_000  # the SDK default: the factory servo does not hear it
    assert ph.ping(port, 1)[1] == sdk.COMM_RX_TIMEOUT
    assert port.setBaudRate(57600)
    assert ph.ping(port, 1) == (1020, sdk.COMM_SUCCESS, 0)
    found, result = ph.broadcastPing(port)
    assert result == sdk.COMM_SUCCESS and found == {1: [1020, 45], 2: [1020, 45]}
    assert ph.write1ByteTxRx(port, 1, 8, 3) == (sdk.COMM_SUCCESS, 0)  # Baud Rate 1 Mbps (answered at 57600)
    assert ph.ping(port, 1)[1] == sdk.COMM_RX_TIMEOUT
    assert port.setBaudRate(1_000_000) and ph.ping(port, 1)[1] == sdk.COMM_SUCCESS


def test_return_delay_time_delays_the_status(bus):
    port, ph, _ = bus
    port.setBaudRate(57600)

    def min_rtt_ms():  # the minimum: load on a shared machine only ever adds
        rtts = []
        for _ in range(15):
            t = time.perf_counter()
            assert ph.ping(port, 2)[1] == sdk.COMM_SUCCESS
            rtts.append((time.perf_counter() - t) * 1e3)
        return min(rtts)

    slow = min_rtt_ms()  # factory 250 x 2 us = 500 us
    assert ph.write1ByteTxRx(port, 2, 9, 0) == (sdk.COMM_SUCCESS, 0)
    fast = min_rtt_ms()
    # ping + status at 57600 bps: 24 bytes x 10 bits = 4.2 ms of wire time
    assert 4.0 < fast < slow and slow - fast > 0.3, (slow, fast)


def test_status_errors_decoded_by_the_sdk(bus):
    port, ph, _ = bus
    port.setBaudRate(57600)
    res, err = ph.write2ByteTxRx(port, 1, 0, 1)
    assert res == sdk.COMM_SUCCESS and "not available" in ph.getRxPacketError(err)  # read-only
    ph.write1ByteTxRx(port, 1, 11, 1)
    res, err = ph.write4ByteTxRx(port, 1, 104, 500)
    assert err == sdk.ERRNUM_DATA_RANGE and "out of range" in ph.getRxPacketError(err)  # > Velocity Limit
    ph.write1ByteTxRx(port, 1, 64, 1)
    res, err = ph.write1ByteTxRx(port, 1, 11, 3)
    assert err == sdk.ERRNUM_ACCESS  # EEPROM with torque on


def test_group_sync_and_bulk_and_stuffed_status(bus):
    port, ph, _ = bus
    port.setBaudRate(57600)
    for i in (1, 2):
        ph.write1ByteTxRx(port, i, 11, 1)
    sw = sdk.GroupSyncWrite(port, ph, 104, 4)
    sw.addParam(1, list((-1 & 0xFFFFFFFF).to_bytes(4, "little")))
    sw.addParam(2, list((7).to_bytes(4, "little")))
    assert sw.txPacket() == sdk.COMM_SUCCESS
    bw = sdk.GroupBulkWrite(port, ph)
    bw.addParam(1, 108, 4, [253, 0, 0, 0])  # FF FF FF FF | FD ... : the status must be stuffed
    bw.addParam(2, 65, 1, [1])
    assert bw.txPacket() == sdk.COMM_SUCCESS
    sr = sdk.GroupSyncRead(port, ph, 104, 8)
    sr.addParam(1)
    sr.addParam(2)
    assert sr.txRxPacket() == sdk.COMM_SUCCESS
    assert sr.getData(1, 104, 4) == 0xFFFFFFFF and sr.getData(1, 108, 4) == 253
    assert sr.getData(2, 104, 4) == 7
    br = sdk.GroupBulkRead(port, ph)
    br.addParam(1, 104, 8)
    br.addParam(2, 65, 1)
    assert br.txRxPacket() == sdk.COMM_SUCCESS
    assert br.getData(1, 108, 4) == 253 and br.getData(2, 65, 1) == 1


def test_reg_write_action_reboot_factory_reset(bus):
    port, ph, ctl = bus
    port.setBaudRate(57600)
    assert ph.regWriteTxRx(port, 1, 65, 1, [1]) == (sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, 65)[0] == 0 and ph.read1ByteTxRx(port, 1, 69)[0] == 1
    assert ph.action(port, 1) == sdk.COMM_SUCCESS
    assert ph.read1ByteTxRx(port, 1, 65)[0] == 1
    ctl.call(op="hardware_error", id=2, bits=0x10)  # electrical shock
    _, res, err = ph.read1ByteTxRx(port, 2, 70)
    assert err & 0x80 and "Hardware error" in ph.getRxPacketError(err)
    assert ph.reboot(port, 2)[0] == sdk.COMM_SUCCESS
    time.sleep(0.1)
    assert ph.read1ByteTxRx(port, 2, 70) == (0, sdk.COMM_SUCCESS, 0)
    ph.write1ByteTxRx(port, 2, 9, 10)
    assert ph.factoryReset(port, 2, 0x02) == (sdk.COMM_SUCCESS, 0)
    time.sleep(0.1)
    assert ph.read1ByteTxRx(port, 2, 9) == (250, sdk.COMM_SUCCESS, 0)


def test_bus_watchdog_through_the_sdk(bus):
    port, ph, ctl = bus
    port.setBaudRate(57600)
    ph.write1ByteTxRx(port, 1, 11, 1)
    ph.write1ByteTxRx(port, 1, 64, 1)
    ph.write1ByteTxRx(port, 1, 98, 2)  # 40 ms
    ph.write4ByteTxRx(port, 1, 104, 100)
    time.sleep(0.15)
    assert ph.read1ByteTxRx(port, 1, 98)[0] == 0xFF  # -1: tripped
    assert abs(ctl.servo(1)["velocity_units"]) < 1.0
    assert ph.write4ByteTxRx(port, 1, 104, 50)[1] == sdk.ERRNUM_DATA_RANGE
    assert ph.write1ByteTxRx(port, 1, 98, 0) == (sdk.COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, 104, 50) == (sdk.COMM_SUCCESS, 0)


def test_vsd_emulate_dynamixel_command(tmp_path, capfd):
    """The `vsd emulate dynamixel` entry point: serves, traces packets, removes its link on exit."""
    import threading

    from vsd.cli.main import main

    link = str(tmp_path / "tty")
    rc = []
    t = threading.Thread(target=lambda: rc.append(main(["emulate", "dynamixel", "--link", link, "--ids", "3",
                                                        "--trace", "--duration", "1.0", "--control", ""])))
    t.start()
    try:
        deadline = time.monotonic() + 5
        while not __import__("os").path.islink(link) and time.monotonic() < deadline:
            time.sleep(0.01)
        port, ph = sdk.PortHandler(link), sdk.PacketHandler(2.0)
        assert port.openPort() and port.setBaudRate(57600)
        assert ph.ping(port, 3)[0] == 1020
        port.closePort()
    finally:
        t.join(timeout=5)
    assert rc == [0] and not __import__("os").path.exists(link)
    err = capfd.readouterr().err
    assert "ff ff fd 00 03 03 00 01" in err  # the traced ping
