"""A read-only look at the pan-tilt servos for ``vsd check-config`` / ``vsd run --dry-run``.

dynamixel-sdk's Protocol 2.0 PING and READ only: no WRITE (torque, operating mode, baud rate,
profile, Bus Watchdog untouched), no REBOOT.  The servos are looked for at the configured baud
rate, then at the search rates, as the driver does; the driver would then move them to the
configured rate (an EEPROM write) -- not done here.
"""

from __future__ import annotations

import os

import numpy as np

from vsd.drivers import dynamixel_control_table as ct
from vsd.errors import HardwareError
from vsd.geometry import ptu as kin


def _signed32(v: int) -> int:
    return v - (1 << 32) if v >= 1 << 31 else v


def probe(ptu) -> dict:
    """The unit's state, read only: ``ptu`` is a built (not opened) DynamixelPTU."""
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

    st = ptu.settings
    if not os.path.exists(st.port):
        hint = " (robot.options.emulator: vsd run starts the emulator; check-config only reads a running one)" \
            if st.emulator else ""
        raise HardwareError(f"dynamixel-ptu: {st.port} does not exist{hint}")
    port, pk = PortHandler(st.port), PacketHandler(2.0)
    if not port.openPort():
        raise HardwareError(f"dynamixel-ptu: cannot open {st.port}")
    try:
        found_at = None
        for baud in dict.fromkeys((st.baudrate, *st.search_baudrates)):
            port.setBaudRate(baud)
            if all(pk.ping(port, i)[1] == COMM_SUCCESS for i in st.ids):
                found_at = baud
                break
        if found_at is None:
            raise HardwareError(f"dynamixel-ptu: servos {list(st.ids)} do not answer on {st.port}")

        def read(dxl_id, addr, n):
            fn = {1: pk.read1ByteTxRx, 4: pk.read4ByteTxRx}[n]
            v, res, err = fn(port, dxl_id, addr)
            if res != COMM_SUCCESS:
                raise HardwareError(f"dynamixel-ptu: servo {dxl_id}: reading address {addr}: {pk.getTxRxResult(res)}")
            return v, err

        q, torque, limits, hw = [], [], [], []
        for j, i in enumerate(st.ids):
            pos, _ = read(i, ct.ADDR_PRESENT_POSITION, 4)
            q.append(st.directions[j] * (_signed32(pos) - ct.POSITION_CENTER) * ct.POSITION_UNIT_RAD
                     - st.zero_offsets_rad[j])
            torque.append(bool(read(i, ct.ADDR_TORQUE_ENABLE, 1)[0]))
            lo = (read(i, ct.ADDR_MIN_POSITION_LIMIT, 4)[0] - ct.POSITION_CENTER) * ct.POSITION_UNIT_RAD
            hi = (read(i, ct.ADDR_MAX_POSITION_LIMIT, 4)[0] - ct.POSITION_CENTER) * ct.POSITION_UNIT_RAD
            lims = sorted((st.directions[j] * lo - st.zero_offsets_rad[j], st.directions[j] * hi - st.zero_offsets_rad[j]))
            limits.append(lims)
            hw.append(int(read(i, ct.ADDR_HARDWARE_ERROR, 1)[0]))
        q = np.array(q)
        return {"b_T_e": kin.forward(q, st.geometry), "q": q, "torque_enabled": torque,
                "servo_limits_rad": np.array(limits), "hardware_error": hw, "baudrate": found_at,
                "forced": "nothing (PING and READ only)"}
    finally:
        port.closePort()
