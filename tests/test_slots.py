"""Latest-value slots, the shared-memory seqlock slot and the telemetry ring."""

import multiprocessing as mp

import numpy as np

from vsd.runtime.slots import LatestSlot, Ring, SharedArraySlot


def test_latest_slot_newest_wins_and_counts_drops():
    s = LatestSlot()
    assert s.take(timeout_s=0.0) is None
    s.put(1)
    s.put(2)
    s.put(3)
    assert s.take(timeout_s=0.0) == 3
    assert s.dropped == 2
    assert s.take(timeout_s=0.01) is None  # consumed
    assert s.peek() == 3


def _writer(name, n, count):
    slot = SharedArraySlot(n, name=name)
    for k in range(1, count + 1):
        slot.write(np.full(n, float(k)))
    slot.close()


def test_shared_slot_across_processes_never_tears():
    n = 64
    slot = SharedArraySlot(n)
    try:
        assert slot.read()[0] is False  # nothing written yet: no new record
        p = mp.get_context("spawn").Process(target=_writer, args=(slot.name, n, 20000))
        p.start()
        seen = 0
        while p.is_alive() or seen == 0:
            new, rec = slot.read()
            if new:
                seen += 1
                assert np.all(rec == rec[0]), "torn record"
        p.join(timeout=30)
        new, rec = slot.read()
        assert np.all(slot.read()[1] == 20000.0)
        assert seen >= 1
    finally:
        slot.close()


def test_shared_slot_reader_keeps_last_good_copy_while_writer_is_mid_write():
    slot = SharedArraySlot(3)
    try:
        slot.write(np.array([1.0, 2.0, 3.0]))
        assert slot.read() [0] is True
        slot._buf[0] += 1.0  # a writer preempted mid-write: sequence is odd
        slot._buf[1:] = [9.0, 9.0, 9.0]
        new, rec = slot.read()
        assert new is False and rec.tolist() == [1.0, 2.0, 3.0]
        assert slot.torn_reads == 1
    finally:
        slot.close()


def test_ring_is_bounded_and_counts_what_it_dropped():
    r = Ring(4)
    for i in range(10):
        r.push(i)
    assert r.pop_all() == [6, 7, 8, 9]
    assert r.dropped == 6
    assert r.pop_all() == []
