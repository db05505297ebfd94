"""The control thread's side of the per-cycle record (vsd.record.schema.CycleLayout).

The control loop calls these methods at the points of a cycle where the step's inputs are known;
:meth:`CycleWriter.end` pushes the record into a shared-memory ring the bus process drains.  A
full ring drops the record and counts it (``ShmRing.count_drop``): the control thread never
waits.  Nothing is written while no consumer wants records (``wanted`` word in shared memory,
set by the bus process while a recorder or a live view is active): then each call is one
attribute test.

Cost when active: a handful of numpy slice assignments and one ~2 KB copy per cycle (a few us).
"""

from __future__ import annotations

import numpy as np

from vsd.interfaces import ROBOT_MODES
from vsd.modes import SERVO_MODES
from vsd.record import schema as sc

_NAN = float("nan")


class CycleWriter:
    """Fills one preallocated record per cycle.  ``ring``: a ShmRing of ``layout.nbytes``
    records; ``wanted``: a ShmFlag-like object (``is_set()``) the consumer sets."""

    def __init__(self, layout: sc.CycleLayout, ring, wanted, t0_ns: int):
        self.lay = layout
        self.t0_ns = int(t0_ns)
        self.ring = ring
        self.wanted = wanted
        self.rec = np.zeros(layout.size)
        self.active = False
        self.flags = 0
        self.n_req = 0
        self.n_sp = 0
        self._mode_index = {m: i for i, m in enumerate(SERVO_MODES)}
        self._robot_mode_index = {m: i for i, m in enumerate(ROBOT_MODES)}
        self.written = 0
        # the ServoController (set by the control loop): its state goes out when the recorder
        # asks (a new file: vsd/record/snapshot.py), at the end of the next cycle
        self.controller = None
        self._snapshots_seen = wanted.snapshot_requests if hasattr(wanted, "snapshot_requests") else 0
        self.snapshots = self.snapshot_failures = 0
        self._snapshot_records = 128  # ring records a snapshot needs (~250 KB), refined by the last one
        # views made once: filling them costs no slicing on the control thread
        r, lay = self.rec, layout
        i = layout.idx
        self._i_now, self._i_ct, self._i_te = i["now_s"], i["command_time_s"], i["took_effect_s"]
        self._i_stamp, self._i_smode, self._i_nsp = i["state_stamp_s"], i["state_mode"], i["n_setpoints"]
        assert [i[k] for k in ("cycle", "flags", "mode", "lateness_us", "compute_us", "missed", "n_requests")] \
            == [0, 4, 5, 6, 7, 8, 9]
        self._q, self._dq = r[lay.q:lay.q + lay.n_joints], r[lay.dq:lay.dq + lay.n_joints]
        self._T = r[lay.b_T_e:lay.b_T_e + 16].reshape(4, 4)
        self._v = r[lay.v_b:lay.v_b + 6]
        self._meas = r[lay.meas:lay.meas + lay.meas_n]
        self._cmd = r[lay.command:lay.command + lay.n_axes]
        self._goal = r[lay.goal_px:lay.goal_px + 2 * lay.n_points].reshape(lay.n_points, 2)
        self._bytes = r.view(np.uint8)  # pushed as is: one copy, into the ring

    # -- the command-time source the controller calls inside step() ------------------------------
    def wrap_time_source(self, source):
        """A command_time_s callable that also records what it returned (None stays None)."""
        if source is None:
            return None
        rec, i = self.rec, self.lay.idx["command_time_s"]

        def timed():
            t = source()
            rec[i] = t
            return t

        return timed

    # -- one cycle ----------------------------------------------------------------------------------
    def begin(self, now_s: float, resting: bool) -> None:
        self.active = self.wanted.is_set()
        if not self.active:
            return
        r = self.rec
        r[self._i_now] = now_s
        r[self._i_ct] = _NAN
        r[self._i_te] = _NAN
        self.flags = sc.F_RESTING if resting else 0
        self.n_req = self.n_sp = 0

    def request(self, kind: str) -> None:
        if self.active and self.n_req < sc.MAX_REQUESTS:
            self.rec[self.lay.requests + self.n_req] = sc.REQUEST_CODES.get(kind, 0)
            self.n_req += 1

    def state(self, s) -> None:
        if not self.active:
            return
        r = self.rec
        r[self._i_stamp] = (s.stamp_ns - self.t0_ns) * 1e-9
        r[self._i_smode] = self._robot_mode_index.get(s.mode, -1)
        n = self.lay.n_joints
        q, dq = s.q, s.dq
        if q is not None and len(q) == n:
            self._q[:] = q
        if dq is not None and len(dq) == n:
            self._dq[:] = dq
        self._T[:] = s.b_T_e
        self._v[:] = s.v_b
        self.flags |= sc.F_HAS_STATE

    def measurement(self, rec: np.ndarray | None, new: bool) -> None:
        """The measurement record the step will read (``rec``: its encoded float64 record)."""
        if not self.active or rec is None:
            return
        self._meas[:] = rec[:self.lay.meas_n]
        self.flags |= sc.F_HAS_MEAS | (sc.F_NEW_MEAS if new else 0)

    def setpoint(self, data: bytes) -> None:
        if not self.active or self.n_sp >= sc.MAX_SETPOINTS:
            return
        lay = self.lay
        a = np.frombuffer(data, dtype=np.float64)
        n = min(a.size, lay.setpoint_n)
        o = lay.setpoints + self.n_sp * lay.setpoint_stride
        self.rec[o] = n
        self.rec[o + 1:o + 1 + n] = a[:n]
        self.rec[o + 1 + n:o + lay.setpoint_stride] = 0.0
        self.n_sp += 1

    def stepped(self, command: np.ndarray) -> None:
        """The step ran and returned ``command`` (n_axes)."""
        if self.active:
            self._cmd[:] = command
            self.flags |= sc.F_STEPPED

    def flag(self, bit: int) -> None:
        if self.active:
            self.flags |= bit

    def took_effect(self, t_s: float) -> None:
        if self.active:
            self.rec[self._i_te] = t_s
            self.flags |= sc.F_WROTE

    def end(self, cycle: int, mode: str, lateness_ns: int, compute_ns: int, missed: int,
            held_command: np.ndarray, goal_px: np.ndarray) -> None:
        """Close the cycle's record and push it.  ``held_command``: the limiter's velocity,
        recorded as the command of a cycle whose step did not run."""
        if not self.active:
            return
        r = self.rec
        r[0] = cycle
        # flags, mode, lateness_us, compute_us, missed, n_requests: contiguous (CycleLayout._FIXED)
        r[4:10] = (self.flags, self._mode_index.get(mode, -1), lateness_ns / 1000.0, compute_ns / 1000.0,
                   missed, self.n_req)
        r[self._i_nsp] = self.n_sp
        self._goal[:] = goal_px
        if not self.flags & sc.F_STEPPED:
            self._cmd[:] = held_command
        if self.ring.push(self._bytes):
            self.written += 1
        else:
            self.ring.count_drop()  # the bus process fell behind: count, never wait
        if self.controller is not None and getattr(self.wanted, "snapshot_requests", 0) != self._snapshots_seen:
            self._snapshot(cycle)

    def _snapshot(self, cycle: int) -> None:
        """The controller's state after this cycle into the ring (about 1-2 ms, once per new
        file; the cycle's compute time is already taken).  No room: tried again next cycle,
        the room checked before anything is pickled (a ring the recorder fell behind on does not
        cost a pickle per cycle)."""
        from vsd.record import snapshot

        if self.ring.capacity - len(self.ring) < self._snapshot_records:
            return
        try:
            blob = snapshot.capture(self.controller, cycle)
            recs = snapshot.chunk_records(blob, self.snapshots + 1, cycle, self.ring.record_bytes)
        except Exception:  # never the control loop's end: the file just cannot be replayed exactly
            self._snapshots_seen = self.wanted.snapshot_requests
            self.snapshot_failures += 1
            return
        self._snapshot_records = len(recs) + len(recs) // 4  # the next one: room for a bigger state
        if self.ring.capacity - len(self.ring) < len(recs):
            return
        self._snapshots_seen = self.wanted.snapshot_requests
        self.snapshots += 1
        for r in recs:
            self.ring.push(r)
