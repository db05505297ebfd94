"""Command line of the emulator: ``vsd emulate dynamixel`` and ``python -m vsd.sim_drivers.dynamixel_emulator``."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time

from vsd.drivers.dynamixel_control_table import BAUD_CODES, MODELS, baud_code


def _ids(text: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--ids: expected comma-separated integers, got {text!r}") from None
    if not ids or any(not 0 <= i <= 252 for i in ids) or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"--ids: need distinct IDs in 0..252, got {text!r}")
    return ids


def _id_value(text: str) -> tuple[int, float]:
    try:
        a, _, b = text.partition(":")
        return int(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID:VALUE, got {text!r}") from None


def _rate(text: str) -> float:
    v = float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"a rate must be in [0, 1], got {text}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--link", default="/tmp/vsd-dynamixel",
                   help="symlink to create, pointing at the pty slave (open this path as the adapter)")
    p.add_argument("--ids", type=_ids, default=[1, 2], help="servo IDs on the chain (default 1,2)")
    p.add_argument("--model", default="XM430-W350", choices=sorted(MODELS), help="servo model")
    p.add_argument("--baud", type=int, default=57600, choices=sorted(BAUD_CODES.values()),
                   help="initial servo baud rate (factory default 57600)")
    p.add_argument("--return-delay-us", type=int, default=500,
                   help="initial Return Delay Time in us (factory 500, 2 us steps)")
    p.add_argument("--control", default=None,
                   help="control socket path (default LINK.ctl; empty string disables it)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random fault draws")
    p.add_argument("--tau-ms", type=float, default=12.0, help="motor velocity time constant (ms)")
    p.add_argument("--boot-ms", type=float, default=50.0, help="time a servo is deaf after a reboot (ms)")
    p.add_argument("--initial-deg", type=_id_value, action="append", default=[],
                   metavar="ID:DEG", help="initial shaft angle of a servo (deg, 0 = centre 2048)")
    g = p.add_argument_group("fault injection (also settable at run time over the control socket)")
    g.add_argument("--fault-ids", type=_ids, default=None, help="servos the reply faults apply to (default all)")
    g.add_argument("--no-reply", type=_rate, default=0.0, metavar="RATE", help="probability a status packet is not sent")
    g.add_argument("--corrupt", type=_rate, default=0.0, metavar="RATE", help="probability a status packet has a flipped bit")
    g.add_argument("--slow-ms", type=float, default=0.0, help="extra delay before every status packet (ms)")
    g.add_argument("--hw-error", type=_id_value, action="append", default=[], metavar="ID:BITS",
                   help="raise Hardware Error Status bits at start (e.g. 1:32 = overload on ID 1)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run the emulator SCHED_FIFO at priority N (1..99; 0 = normal scheduling), so that it "
                        "answers like hardware next to a realtime daemon")
    p.add_argument("--trace", action="store_true", help="print every packet (hex) on stderr")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")


def run(args: argparse.Namespace) -> int:
    from vsd.drivers.dynamixel_control_table import POSITION_UNIT_RAD
    from vsd.sim_drivers.dynamixel_emulator.chain import Chain, Faults
    from vsd.sim_drivers.dynamixel_emulator.server import PtyEmulator, make_realtime

    if not 0 <= args.return_delay_us <= 508:
        print(f"vsd emulate dynamixel: --return-delay-us must be in 0..508, got {args.return_delay_us}",
              file=sys.stderr)
        return 2
    chain = Chain(args.ids, args.model, now_s=time.monotonic(), seed=args.seed, tau_s=args.tau_ms / 1000.0,
                  boot_time_s=args.boot_ms / 1000.0)
    for s in chain.servos:
        s.set_value("Baud Rate", baud_code(args.baud))
        s.set_value("Return Delay Time", args.return_delay_us // 2)
    for dxl_id, deg in args.initial_deg:
        s = chain.servo(dxl_id)
        if s is None:
            print(f"vsd emulate dynamixel: --initial-deg: no servo {dxl_id}", file=sys.stderr)
            return 2
        s.pos = 2048.0 + math.radians(deg) / POSITION_UNIT_RAD
        s.refresh_present(time.monotonic())
    for dxl_id, bits in args.hw_error:
        s = chain.servo(dxl_id)
        if s is None:
            print(f"vsd emulate dynamixel: --hw-error: no servo {dxl_id}", file=sys.stderr)
            return 2
        s.inject_hardware_error(int(bits))
    if args.no_reply or args.corrupt or args.slow_ms:
        for key in (args.fault_ids or [-1]):
            chain.faults[key] = Faults(no_reply_rate=args.no_reply, corrupt_rate=args.corrupt,
                                       slow_reply_s=args.slow_ms / 1000.0)
    if not 0 <= args.rt_priority <= 99:
        print(f"vsd emulate dynamixel: --rt-priority must be in 0..99, got {args.rt_priority}", file=sys.stderr)
        return 2
    warning = make_realtime(args.rt_priority)
    if warning:
        print(f"vsd emulate dynamixel: warning: {warning}", file=sys.stderr, flush=True)
    try:
        emu = PtyEmulator(chain, args.link, args.control, trace=args.trace,
                          log=lambda line: print(line, file=sys.stderr, flush=True))
    except OSError as exc:
        print(f"vsd emulate dynamixel: cannot create {args.link}: {exc}", file=sys.stderr)
        return 1

    def _stop(signum, frame):
        emu.running = False

    in_main = threading.current_thread() is threading.main_thread()  # signals: main thread only
    old = {sig: signal.signal(sig, _stop) for sig in (signal.SIGTERM, signal.SIGINT)} if in_main else {}
    try:
        print(f"dynamixel emulator ready: {emu.link} -> {emu.slave_name} ids={','.join(map(str, args.ids))} "
              f"model={args.model} baud={args.baud} control={emu.control_path or '-'}", flush=True)
        emu.serve(None if args.duration is None else time.monotonic() + args.duration)
    finally:
        emu.close()
        for sig, h in old.items():
            signal.signal(sig, h)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="vsd emulate dynamixel",
                                description="Emulated Dynamixel Protocol 2.0 servo chain behind a pty")
    add_arguments(p)
    return run(p.parse_args(argv))
