"""Issue 10 item 5: nothing answered ``applied`` is dropped.  stop/disable/enable take their own
path (sequence-numbered requests, in the controller and across the process boundary); other
changes are refused while the queue is full instead of pushing out older ones."""

from __future__ import annotations

import numpy as np

from vsd.config import load_config
from vsd.registry import DriverContext, robot_driver_class
from vsd.runtime.channels import RequestCounters, ShmBytesSlot, ShmRing
from vsd.runtime.clock import FakeClock
from vsd.runtime.controller import ServoController
from vsd.runtime.records import CMD_GAIN, apply_command, encode_command


def _controller():
    cfg = load_config(None, {})
    clock = FakeClock(start_ns=0)
    arm = robot_driver_class("sim-arm").from_config(cfg.robot.options, DriverContext("robot.options", clock.now_ns, cfg))
    arm.open()
    return ServoController(cfg, arm.info), arm


def test_a_stop_followed_by_1000_setpoints_is_still_applied():
    ctl, arm = _controller()
    assert ctl.submit("stop") is not False
    accepted = [ctl.submit("gain", 0.5 + 1e-4 * i, None) is not False for i in range(1000)]
    ctl.step(0.0, arm.read_state(), None)
    assert ctl.stopped and not ctl.enabled
    # Every change reported accepted was applied (the last accepted gain is the one in force).
    last = max(i for i, ok in enumerate(accepted) if ok)
    assert ctl.gain == 0.5 + 1e-4 * last


def test_request_order_is_kept_whatever_comes_between():
    ctl, arm = _controller()
    ctl.submit("stop")
    for _ in range(300):
        ctl.submit("timeout", 0.5)
    ctl.submit("enable")
    ctl.step(0.0, arm.read_state(), None)
    assert ctl.enabled and not ctl.stopped
    ctl.submit("enable")
    ctl.submit("stop")
    ctl.step(0.002, arm.read_state(), None)
    assert ctl.stopped and not ctl.enabled


def test_full_queue_refuses_instead_of_dropping():
    ctl, arm = _controller()
    results = [ctl.submit("timeout", 0.1 + 0.001 * i) for i in range(ctl.pending_capacity + 10)]
    assert results[:ctl.pending_capacity] == [True] * ctl.pending_capacity
    assert results[ctl.pending_capacity:] == [False] * 10
    ctl.step(0.0, arm.read_state(), None)
    assert ctl.timeout_s == 0.1 + 0.001 * (ctl.pending_capacity - 1)


def test_shm_ring_refuses_when_full_and_keeps_order():
    ring = ShmRing(4, 32)
    peer = ShmRing(4, 32, name=ring.name)
    try:
        assert [ring.push(bytes([i]) * 3) for i in range(6)] == [True] * 4 + [False] * 2
        assert peer.pop() == b"\x00" * 3 and peer.pop() == b"\x01" * 3
        assert ring.push(b"x") and ring.push(b"y")
        assert [peer.pop() for _ in range(5)] == [b"\x02" * 3, b"\x03" * 3, b"x", b"y", None]
    finally:
        peer.close()
        ring.close()


def test_request_counters_cannot_be_overwritten_by_a_flood():
    ctl, arm = _controller()
    counters = RequestCounters()
    reader = RequestCounters(name=counters.name)
    ring = ShmRing(8, 64)
    try:
        counters.request("stop")
        flood = [ring.push(encode_command(CMD_GAIN, 0.7)) for _ in range(1000)]
        assert flood.count(True) == 8  # the rest were refused ("busy"), none silently dropped
        assert reader.new_requests() == ["stop"]
        assert not reader.new_requests()
        counters.request("enable")
        counters.request("disable")
        assert reader.new_requests() == ["enable", "disable"]
        while (rec := ring.pop()) is not None:
            assert apply_command(ctl, rec, 4, 6)
    finally:
        reader.close()
        counters.close()
        ring.close()


def test_bytes_slot_roundtrip():
    slot = ShmBytesSlot(64)
    peer = ShmBytesSlot(64, name=slot.name)
    try:
        assert peer.read() == (0, None)
        slot.write(b'{"a": 1}')
        seq, data = peer.read()
        assert data == b'{"a": 1}' and seq == slot.seq
    finally:
        peer.close()
        slot.close()


def test_state_record_decodes():
    from vsd.runtime.records import S, StateLayout

    lay = StateLayout(6)
    rec = np.zeros(lay.size)
    rec[S["mode"]] = 4
    rec[lay.cmd:lay.pose] = np.arange(6)
    rec[S["has_pose"]] = 1
    rec[lay.pose:] = np.eye(4).reshape(-1)
    d = lay.decode(rec)
    assert d["mode"] == "stopped" and d["command"] == list(map(float, range(6)))
    assert d["b_T_e"] == np.eye(4).reshape(-1).tolist()
