"""``vsd run``: the daemon."""

from __future__ import annotations

import gc
import json
import signal
import sys

from vsd.errors import ConfigError, DriverNotFound, HardwareError


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run the daemon (default: the embedded simulated arm, camera and target)")
    p.add_argument("--config", help="TOML config file, or the name of a shipped one (ur-emulated, "
                                    "ptu-emulated, ...; default: the embedded simulated default)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--until-converged", action="store_true", help="stop once the goal is reached")
    p.add_argument("--summary-json", metavar="FILE", help="write the summary as JSON")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (TOML syntax), e.g. --set control.law=\"'pbvs'\"")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record the run to an MCAP file (see [record]: images, rotation; never overwrites)")
    p.add_argument("--view", nargs="?", const="", default=None, metavar="HOST:PORT",
                   help="serve a Foxglove live view (WebSocket; default 127.0.0.1:8765, "
                        "another address only when given here or in [view])")
    p.add_argument("--dry-run", action="store_true",
                   help="validate the config and read the hardware without moving it, as vsd check-config")
    p.set_defaults(func=run)


def parse_view(text: str) -> dict:
    """``--view`` value -> [view] overrides: "" (defaults), "HOST", "HOST:PORT", ":PORT", "[v6]:PORT"."""
    out: dict = {"enabled": True}
    if not text:
        return out
    host, port = text, None
    if text.startswith("["):
        host, sep, rest = text[1:].partition("]")
        if not sep or (rest and not rest.startswith(":")):
            raise ConfigError("--view", f"expected HOST:PORT, got {text!r}")
        port = rest[1:] if rest else None
    elif text.count(":") == 1:
        host, port = text.split(":")
    if port is not None:
        if not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError("--view", f"port must be 1-65535, got {port!r}")
        out["port"] = int(port)
    if host:
        out["host"] = host
    return out


def record_view_overrides(args) -> dict:
    """The [record]/[view] overrides of --record and --view (ConfigError on a bad value)."""
    import os

    out: dict = {}
    if getattr(args, "record", None) is not None:
        path = args.record
        if not path.endswith(".mcap"):
            raise ConfigError("--record", f"must name a .mcap file, got {path!r}")
        if os.path.exists(path):
            raise ConfigError("--record", f"{path} exists (never overwritten)")
        out["record"] = {"enabled": True, "path": path}
    if getattr(args, "view", None) is not None:
        out["view"] = parse_view(args.view)
    return out


def parse_overrides(items: list[str]) -> dict:
    import tomllib

    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError("--set", f"expected KEY=VALUE, got {item!r}")
        try:
            v = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            v = value  # a bare word is a string
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = v
    return out


class Progress:
    """The live progress line: mode, feature error, control and camera rates, lateness."""

    def __init__(self):
        self._last = None

    def line(self, d) -> str:
        import time as _time

        now = _time.monotonic()
        st, t = d.controller.status, d.stats
        ctl_hz = cam_hz = 0.0
        if self._last is not None:
            t0, cycles0, frames0 = self._last
            dt = max(now - t0, 1e-6)
            ctl_hz, cam_hz = (t.cycles - cycles0) / dt, (d.frames - frames0) / dt
        self._last = (now, t.cycles, d.frames)
        err = "    -  " if st.feature_error_px != st.feature_error_px else f"{st.feature_error_px:7.2f}"
        return (f"\r[{st.mode:11s}] error {err} px | control {ctl_hz:5.0f} Hz, late "
                f"{d.sched_lateness_us():7.1f} us, missed {t.missed} | camera {cam_hz:4.1f} fps, "
                f"dropped {d.frames_dropped}   ")


def format_summary(s: dict) -> str:
    from vsd.bench import missed_pct

    lines = [
        f"converged:              {'yes' if s['converged'] else 'no'}",
        f"time to converge:       {s['time_to_converge_s']} s" if s["converged"] else "time to converge:       -",
        f"final feature error:    {s['final_feature_error_px']} px",
        f"control cycles:         {s['cycles']}",
        # a period the loop overran is skipped (no command in it): periods = cycles + missed
        f"missed deadlines:       {s['missed_deadlines']} of {s['cycles'] + s['missed_deadlines']} periods "
        f"({missed_pct(s['missed_deadlines'], s['cycles']):.2f} %)",
        "lateness p50/p99/max:   {p50} / {p99} / {max} us".format(**s["lateness_us"]),
        f"frames dropped:         {s['frames_dropped']} of {s['frames']}",
    ]
    rec = s.get("recording")
    if rec and (rec["cycles_sent"] or rec["cycles_dropped"] or rec["frames_sent"] or rec["frames_dropped"]):
        lines.append(f"recorded:               {rec['cycles_sent']} cycles ({rec['cycles_dropped']} dropped), "
                     f"{rec['frames_sent']} frames ({rec['frames_dropped']} dropped)")
    if s.get("ended_by_fault"):
        lines.append(f"ended by a fault:       {s['ended_by_fault']}")
    return "\n".join(lines)


def status_text(d) -> str:
    st = d.controller.status
    err = "-" if st.feature_error_px != st.feature_error_px else f"{st.feature_error_px:.2f} px"
    return (f"{st.mode}, law {d.controller.law_name}, error {err}, cycles {d.stats.cycles}, "
            f"missed {d.stats.missed}, frames {d.frames} (dropped {d.frames_dropped})")


def run(args) -> int:
    if getattr(args, "dry_run", False):  # vsd check-config: no daemon, no motion
        from vsd.cli.check_config import check

        return check(args.config, args.set)
    from vsd.config import load_config
    from vsd.ops.journal import setup_logging
    from vsd.ops.notify import SystemdNotifier
    from vsd.ops.watchdog import WatchdogPinger
    from vsd.runtime.daemon import Daemon

    # Logging from a helper thread: the control thread never blocks on a write to stderr.
    import os

    from vsd.ops.journal import LEVELS

    level = getattr(args, "log_level", None) or os.environ.get("VSD_LOG_LEVEL", "info")
    logs = setup_logging(level if level in LEVELS else "info")
    # unset_environment: the vision child process must not talk to systemd for us.
    notifier = SystemdNotifier.from_env(unset_environment=True)
    try:
        return _run(args, load_config, Daemon, notifier, WatchdogPinger)
    finally:
        notifier.close()
        logs.close()


def usage_problem(args) -> str | None:
    """A usage error of ``vsd run`` found before anything starts (one line), else None."""
    import math

    from vsd.cli.paths import output_path_problem

    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        return f"--duration must be a positive number of seconds, got {args.duration:g}"
    return output_path_problem("--summary-json", args.summary_json)


def _run(args, load_config, Daemon, notifier, WatchdogPinger) -> int:
    problem = usage_problem(args)
    if problem:
        print(f"vsd: {problem}", file=sys.stderr)
        return 2
    try:
        from vsd.config import merge

        from vsd.shipped import resolve_config

        cfg = load_config(resolve_config(args.config), merge(parse_overrides(args.set), record_view_overrides(args)))
        if cfg.record.enabled and not args.record:
            import os

            if os.path.exists(cfg.record.path):
                raise ConfigError("record.path", f"{cfg.record.path} exists (never overwritten)")
    except ConfigError as exc:
        print(f"vsd: {exc}", file=sys.stderr)
        return 2
    daemon = Daemon(cfg)
    stop_event = daemon.stop_event  # the handler holds the event, not the daemon

    def on_signal(signum, frame):
        stop_event.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    failed = None
    try:
        daemon.start()
    except ConfigError as exc:
        print(f"vsd: {exc}", file=sys.stderr)
        failed = 2
    except (HardwareError, DriverNotFound) as exc:
        print(f"vsd: {exc}", file=sys.stderr)
        failed = 1
    if failed is not None:
        daemon.shutdown()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        del daemon, on_signal  # freed before exit (see below)
        gc.collect()
        return failed
    # WATCHDOG=1 only while the control loop cycles on time (see Daemon.loop_healthy).
    pinger = WatchdogPinger(notifier, daemon.loop_healthy)
    pinger.start()
    notifier.ready(status_text(daemon))
    tty = sys.stdout.isatty() if cfg.runtime.progress == "auto" else cfg.runtime.progress == "always"

    progress = Progress()

    def on_tick(d) -> None:
        if tty:
            print(progress.line(d), end="", flush=True)
        notifier.status(status_text(d))

    try:
        daemon.wait(duration_s=args.duration, until_converged=args.until_converged, on_tick=on_tick)
    finally:
        notifier.stopping("bringing the robot to rest")
        pinger.stop()
        daemon.shutdown()
    if tty:
        print()
    summary = daemon.summary()
    print(format_summary(summary))
    if args.summary_json:
        with open(args.summary_json, "w") as f:
            json.dump(summary, f, indent=2)
    # A fault that ended the run is a failure: exit 1, so systemd's Restart=on-failure acts.
    ended_by = daemon.terminal
    # Free the daemon (and its ruckig objects) before interpreter exit: nanobind reports
    # objects still alive at finalisation as leaks on stderr.  The signal handlers hold it too.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    del daemon, on_signal, on_tick
    gc.collect()
    if ended_by:
        print(f"vsd: the run ended on a fault: {ended_by}", file=sys.stderr)
        return 1
    return 0
