"""The client commands: ``vsd status``, ``vsd set FIELD [VALUE]``, ``vsd watch``, ``vsd enable``,
``vsd disable``, ``vsd stop``.

Each opens a short-lived zenoh session in client mode to ``--connect ENDPOINT`` (default
tcp/127.0.0.1:7447, the daemon's default listener), with multicast scouting off, and talks to
the daemon named ``--name`` (default sim) in the key space of DESIGN.md.  ``--zenoh-config FILE``
merges a zenoh JSON5 client config first (TLS certificates, user/password; see configs/zenoh/).
They are conveniences: a generic zenoh client can do the same (README).

Exit codes: 0 ok; 1 no daemon answered (or the connection failed); 2 usage or config error;
3 the daemon rejected the setpoint (the reason is printed).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from typing import Any

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
DEFAULT_NAME = "sim"
EXIT_OK, EXIT_NO_DAEMON, EXIT_USAGE, EXIT_REJECTED = 0, 1, 2, 3
_BAD_CHUNK = set("/*?#$ ")


class ClientError(Exception):
    """A one-line failure with its exit code."""

    def __init__(self, message: str, code: int = EXIT_NO_DAEMON):
        super().__init__(message)
        self.code = code


def connection_options(default_name: str = DEFAULT_NAME, name_help: str = "") -> argparse.ArgumentParser:
    """The parent parser of every client command: --connect, --name, --zenoh-config, --timeout."""
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("connection")
    g.add_argument("--connect", "-e", default=DEFAULT_CONNECT, metavar="ENDPOINT",
                   help=f"zenoh endpoint of the daemon or router (default {DEFAULT_CONNECT}; e.g. tls/robot-pc:7447)")
    g.add_argument("--name", "-n", default=default_name,
                   help=name_help or f"the daemon's robot name (default {default_name}); status and watch also "
                                     "take a pattern: '*' (every daemon) or e.g. 'cell-a-*'")
    g.add_argument("--zenoh-config", metavar="FILE",
                   help="zenoh JSON5 client config merged first (TLS certificates, user/password)")
    g.add_argument("--timeout", type=float, default=3.0, metavar="S",
                   help="seconds to wait for the connection and for each answer (default 3)")
    return common


def add_parsers(subparsers) -> None:
    """Register status, set, watch, enable, disable and stop."""
    from vsd.telemetry.setpoints import field_help

    common = connection_options()

    p = subparsers.add_parser("status", parents=[common], help="print the daemon's status")
    p.add_argument("--json", action="store_true", help="print the raw JSON")
    p.set_defaults(func=cmd_status)

    p = subparsers.add_parser(
        "set", parents=[common], help="send a setpoint and print whether it was applied",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Send VALUE (JSON or a plain value) to vsd/<name>/setpoint/FIELD as a query and "
                    "print the daemon's answer.  Exit 0 if applied, 3 if rejected, 1 if no daemon answered.",
        epilog="fields:\n" + field_help())
    p.add_argument("field", metavar="FIELD")
    p.add_argument("value", metavar="VALUE", nargs="?", default="",
                   help="payload (default: empty, for enable/disable/stop/teach)")
    p.add_argument("--json", action="store_true", help="print the daemon's JSON reply")
    p.set_defaults(func=cmd_set)

    for field, text in (("enable", "start or resume servoing"),
                        ("disable", "stop commanding motion and bring the robot to rest (daemon keeps running)"),
                        ("stop", "halt the robot now")):
        p = subparsers.add_parser(field, parents=[common], help=text)
        p.add_argument("--json", action="store_true", help="print the daemon's JSON reply")
        p.set_defaults(func=cmd_set, field=field, value="")

    p = subparsers.add_parser("watch", parents=[common], help="live view of the daemon's state and events")
    p.add_argument("--json", action="store_true", help="print every state and event message as a JSON line")
    p.add_argument("--rate", type=float, default=5.0, metavar="HZ",
                   help="refresh rate of the human view (default 5; --json prints every message)")
    p.add_argument("--count", type=int, default=0, metavar="N",
                   help="exit after showing N states (lines of the human view, or state messages with --json)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="exit after S seconds")
    p.set_defaults(func=cmd_watch)


# -- session ------------------------------------------------------------------------------

def open_session(args):
    """A zenoh client session to ``args.connect`` (ClientError when it cannot connect)."""
    import zenoh

    if args.zenoh_config:
        try:
            with open(args.zenoh_config, "rb"):
                pass
        except OSError as exc:
            raise ClientError(f"--zenoh-config: cannot read {args.zenoh_config}: {exc.strerror or exc}",
                              EXIT_USAGE) from None
    try:
        conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    except Exception as exc:
        raise ClientError(f"--zenoh-config: cannot load {args.zenoh_config}: {_short_zenoh_error(exc)}",
                          EXIT_USAGE) from None
    try:
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
        conf.insert_json5("connect/timeout_ms", str(int(args.timeout * 1000)))
        conf.insert_json5("connect/exit_on_failure", "true")
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
    except Exception as exc:
        raise ClientError(f"--connect: invalid endpoint {args.connect!r}: {_one_line(exc)}", EXIT_USAGE) from None
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise ClientError(f"cannot connect to {args.connect}: {_short_zenoh_error(exc)} "
                          "(is the daemon running and listening there?)") from None


def query(session, key: str, payload: bytes | None, timeout_s: float) -> list[tuple[bool, bytes]]:
    """All replies to a get on ``key``: (ok, payload bytes)."""
    kwargs: dict[str, Any] = {"timeout": timeout_s}
    if payload is not None:
        kwargs["payload"] = payload
    out = []
    for reply in session.get(key, **kwargs):
        if reply.ok is not None:
            out.append((True, reply.ok.payload.to_bytes()))
        else:
            out.append((False, reply.err.payload.to_bytes()))
    return out


def daemon_alive(session, name: str, timeout_s: float) -> bool:
    """Whether the daemon's liveliness token vsd/<name>/alive is visible."""
    from vsd.telemetry import keys

    try:
        return any(r.ok is not None for r in session.liveliness().get(keys.alive(name), timeout=timeout_s))
    except Exception:
        return False


def _no_answer(session, args, what: str) -> ClientError:
    if daemon_alive(session, args.name, min(args.timeout, 1.0)):
        return ClientError(f"daemon {args.name!r} at {args.connect} is alive but did not answer {what} within "
                           f"{args.timeout:g} s (not authorised by its access control?)")
    return ClientError(f"no vsd daemon named {args.name!r} answered at {args.connect} within {args.timeout:g} s")


# -- commands -----------------------------------------------------------------------------

def cmd_status(args) -> int:
    return _run(args, _status)


def cmd_set(args) -> int:
    return _run(args, _set)


def cmd_watch(args) -> int:
    return _run(args, _watch)


def check_arguments(args) -> None:
    """Usage errors (exit 2) before any connection is attempted."""
    if not args.timeout > 0 or not math.isfinite(args.timeout):
        raise ClientError("--timeout must be a positive number of seconds", EXIT_USAGE)
    if getattr(args, "field", None) is not None:  # a setpoint goes to one daemon, never a pattern
        _check_chunk(args.name, "--name")
        _check_chunk(args.field, "FIELD")
        _check_value_given(args.field, getattr(args, "value", ""))
    else:
        from vsd.plant.listing import name_pattern

        args.key_name = name_pattern(args.name)
        if args.key_name is None:
            raise ClientError(f"--name must be a single key chunk or a pattern such as '*' or 'cell-a-*' "
                              f"(no / ? # $ ** or spaces), got {args.name!r}", EXIT_USAGE)
    if hasattr(args, "count") and (args.count < 0 or args.duration < 0 or not args.rate > 0):
        raise ClientError("--count and --duration must be >= 0 and --rate > 0", EXIT_USAGE)


def _run(args, fn) -> int:
    session = None
    try:
        check_arguments(args)
        session = open_session(args)
        return fn(session, args)
    except ClientError as exc:
        print(f"vsd: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        return EXIT_OK if fn is _watch else 130
    finally:
        if session is not None:
            try:
                session.close()
            except Exception:
                pass


def _status(session, args) -> int:
    from vsd.telemetry import keys

    if "*" in args.name:
        return _status_many(session, args)
    replies = query(session, keys.status(args.name), None, args.timeout)
    if not replies:
        raise _no_answer(session, args, "the status query")
    ok, payload = replies[0]
    if not ok:
        raise ClientError(f"daemon answered with an error: {_text(payload)}")
    try:
        status = json.loads(payload)
    except ValueError:
        raise ClientError(f"daemon sent a status that is not JSON: {_text(payload)[:80]}") from None
    if args.json:
        print(json.dumps(status, indent=2))
    else:
        print(format_status(status))
    return EXIT_OK


def _status_many(session, args) -> int:
    """``--name`` a pattern: every matching daemon's status, each from its own key."""
    from vsd.plant.listing import statuses

    found = {n: st for n, st in statuses(session, args.key_name, args.timeout).items() if isinstance(st, dict)}
    if not found:
        raise ClientError(f"no vsd daemon matching {args.name!r} answered at {args.connect} within {args.timeout:g} s")
    if args.json:
        print(json.dumps(found, indent=2))
    else:
        print("\n\n".join(f"== {n} ==\n{format_status(found[n])}" for n in sorted(found)))
    return EXIT_OK


def _set(session, args) -> int:
    from vsd.telemetry import keys

    replies = query(session, keys.setpoint(args.name, args.field), args.value.encode(), args.timeout)
    if not replies:
        raise _no_answer(session, args, f"setpoint {args.field}")
    if len(replies) > 1:
        print(f"vsd: warning: {len(replies)} daemons named {args.name!r} answered; showing the first",
              file=sys.stderr)
    ok, payload = replies[0]
    if not ok:
        print(f"vsd: {args.field}: rejected: {_text(payload)}", file=sys.stderr)
        return EXIT_REJECTED
    try:
        reply = json.loads(payload)
        applied, reason = bool(reply["applied"]), str(reply.get("reason", ""))
    except (ValueError, KeyError, TypeError):
        raise ClientError(f"daemon sent an unexpected reply: {_text(payload)[:80]}") from None
    if args.json:
        print(json.dumps(reply))
    if applied:
        if not args.json:
            print(f"{args.field}: applied: {reason}")
        return EXIT_OK
    print(f"vsd: {args.field}: rejected: {reason}", file=sys.stderr)
    return EXIT_REJECTED


def _watch(session, args) -> int:
    from vsd.telemetry import keys

    if "*" in args.name:
        return _watch_many(session, args)
    if not daemon_alive(session, args.name, args.timeout):
        raise ClientError(f"no vsd daemon named {args.name!r} is alive at {args.connect}")
    done = threading.Event()
    lock = threading.Lock()
    gone = []
    latest: dict[str, Any] = {}
    counts = {"state": 0}
    tty = sys.stdout.isatty()
    out = sys.stdout

    def emit(line: str) -> None:
        with lock:
            try:
                out.write(line + "\n")
                out.flush()
            except (BrokenPipeError, ValueError):
                done.set()

    def on_state(sample) -> None:
        raw = sample.payload.to_bytes()
        if not args.json:  # the human view counts the lines it shows (below)
            try:
                latest["state"] = json.loads(raw)
            except ValueError:
                pass
            return
        with lock:
            if done.is_set():
                return
            out_line = raw.decode("utf-8", "replace")
            counts["state"] += 1
            if args.count and counts["state"] >= args.count:
                done.set()
        emit(out_line)

    def on_event(sample) -> None:
        raw = sample.payload.to_bytes().decode("utf-8", "replace")
        if args.json:
            emit(raw)
        else:
            emit(("\n" if tty else "") + f"event: {raw}")

    def on_alive(sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.DELETE:
            gone.append(True)
            done.set()

    subs = [session.declare_subscriber(keys.state(args.name), on_state),
            session.declare_subscriber(keys.events(args.name), on_event),
            session.liveliness().declare_subscriber(keys.alive(args.name), on_alive)]
    try:
        deadline = time.monotonic() + args.duration if args.duration else math.inf
        period = 1.0 / args.rate
        shown = None

        def show(state) -> None:
            line = format_state(state)
            if tty:
                with lock:
                    out.write("\r\x1b[2K" + line)
                    out.flush()
            else:
                emit(line)
            counts["state"] += 1
            if args.count and counts["state"] >= args.count:
                done.set()

        while not done.is_set() and time.monotonic() < deadline:
            done.wait(min(period, max(0.0, deadline - time.monotonic())))
            state = latest.get("state")
            if not args.json and not done.is_set() and state is not None and state is not shown:
                shown = state
                show(state)
        if not args.json and not gone and not (args.count and counts["state"] >= args.count) \
                and latest.get("state") is not None and latest["state"] is not shown:
            show(latest["state"])  # the last state before --duration ended the watch
        if tty and not args.json:
            out.write("\n")
    finally:
        for s in subs:
            try:
                s.undeclare()
            except Exception:
                pass
    if gone:
        raise ClientError(f"daemon {args.name!r} went away")
    return EXIT_OK


def _watch_many(session, args) -> int:
    """``--name`` a pattern: the state and events of every matching daemon, each line prefixed
    by its name (``--json``: each message with a ``name`` key added).  A daemon that goes away
    is reported and the watch goes on; ``--count`` counts states of all daemons together."""
    import zenoh

    from vsd.plant.listing import name_of
    from vsd.telemetry import keys

    if not daemon_alive(session, args.key_name, args.timeout):
        raise ClientError(f"no vsd daemon matching {args.name!r} is alive at {args.connect}")
    done = threading.Event()
    lock = threading.Lock()
    latest: dict[str, dict] = {}
    counts = {"state": 0}

    def emit(line: str) -> None:
        with lock:
            try:
                sys.stdout.write(line + "\n")
                sys.stdout.flush()
            except (BrokenPipeError, ValueError):
                done.set()

    def tagged(name: str, raw: bytes) -> dict | None:
        try:
            msg = json.loads(raw)
        except ValueError:
            return None
        return {"name": name, **msg} if isinstance(msg, dict) else {"name": name, "value": msg}

    def count_state() -> bool:
        with lock:
            if done.is_set():
                return False
            counts["state"] += 1
            if args.count and counts["state"] >= args.count:
                done.set()
            return True

    def on_state(sample) -> None:
        name = name_of(sample.key_expr)
        msg = tagged(name, sample.payload.to_bytes())
        if msg is None:
            return
        if not args.json:
            latest[name] = msg
        elif count_state():
            emit(json.dumps(msg))

    def on_event(sample) -> None:
        name = name_of(sample.key_expr)
        msg = tagged(name, sample.payload.to_bytes())
        if msg is not None:
            emit(json.dumps(msg) if args.json else f"{name}: event: {json.dumps(msg)}")

    def on_alive(sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            name = name_of(sample.key_expr)
            emit(json.dumps({"name": name, "event": "daemon_gone"}) if args.json else f"{name}: went away")

    subs = [session.declare_subscriber(keys.state(args.key_name), on_state),
            session.declare_subscriber(keys.events(args.key_name), on_event),
            session.liveliness().declare_subscriber(keys.alive(args.key_name), on_alive)]
    try:
        deadline = time.monotonic() + args.duration if args.duration else math.inf
        shown: dict[str, dict] = {}
        while not done.is_set() and time.monotonic() < deadline:
            done.wait(min(1.0 / args.rate, max(0.0, deadline - time.monotonic())))
            for name in sorted(latest):
                state = latest[name]
                if not args.json and state is not shown.get(name) and count_state():
                    shown[name] = state
                    emit(f"{name:16s} {format_state(state)}")
    finally:
        for s in subs:
            try:
                s.undeclare()
            except Exception:
                pass
    return EXIT_OK


# -- formatting ---------------------------------------------------------------------------

def format_state(s: dict) -> str:
    """One line from a state message (fields the daemon does not send are skipped)."""
    parts = [f"[{s.get('mode', '?')}]"]
    if "t_s" in s and isinstance(s["t_s"], (int, float)):
        parts.append(f"t {s['t_s']:9.3f} s")
    if s.get("law"):
        parts.append(f"law {s['law']}")
    err = s.get("feature_error_px")
    parts.append("err    -   px" if not isinstance(err, (int, float)) else f"err {err:7.2f} px")
    cmd = s.get("command")
    if isinstance(cmd, list) and cmd and all(isinstance(x, (int, float)) for x in cmd):
        parts.append("cmd [" + " ".join(f"{x:+.3f}" for x in cmd) + "]")
    if s.get("limits_hit"):
        why = s.get("limits_reason")
        ok = isinstance(why, list) and why and all(isinstance(x, str) for x in why)
        parts.append(f"limits hit ({', '.join(why)})" if ok else f"limits hit {s['limits_hit']}")
    timing = s.get("timing")
    if isinstance(timing, dict):
        late = timing.get("lateness_us")
        if isinstance(late, (int, float)):
            parts.append(f"late {late:6.1f} us")
        if isinstance(timing.get("missed"), int):
            parts.append(f"missed {timing['missed']}")
    return "  ".join(parts)


def format_status(s: dict) -> str:
    """A readable summary of a status reply, then any keys not shown as compact JSON."""
    lines = []
    shown = set()

    def row(label: str, key: str, fmt=lambda v: str(v)) -> None:
        if key in s:
            shown.add(key)
            lines.append(f"{label:26s}{fmt(s[key])}")

    row("name:", "name")
    row("mode:", "mode")
    row("law:", "law")
    row("gain:", "gain", lambda v: "-" if v is None else f"{v:g}" if isinstance(v, (int, float)) else str(v))
    row("adaptive gain:", "adaptive_gain", lambda v: "-" if v is None else json.dumps(v))
    row("feature error:", "feature_error_px",
        lambda v: "-" if not isinstance(v, (int, float)) else f"{v:.2f} px")
    row("measurement age:", "measurement_age_s",
        lambda v: "-" if not isinstance(v, (int, float)) else f"{v * 1000:.1f} ms")
    row("target lost timeout:", "target_lost_timeout_s", lambda v: f"{v} s")
    row("fault:", "fault", lambda v: "-" if v is None else str(v))
    row("uptime:", "uptime_s", lambda v: f"{v:.1f} s" if isinstance(v, (int, float)) else str(v))
    for key in ("limits", "hard_limits"):
        if isinstance(s.get(key), dict):
            shown.add(key)
            for k, v in s[key].items():
                vals = " ".join(f"{x:g}" for x in v) if isinstance(v, list) else str(v)
                lines.append(f"{key.replace('_', ' ') + ' ' + k + ':':26s}{vals}")
    for key, value in s.items():
        if key not in shown:
            for label, text in _flat(key.replace("_", " "), value):
                lines.append(f"{label + ':':26s}{text}")
    return "\n".join(lines)


def _scalar(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def _flat(label: str, value, depth: int = 0):
    """(label, text) rows of a status value: nested tables one row per key (``timing lateness
    us p99``), lists of scalars on one row; anything deeper than 3 levels as compact JSON."""
    if isinstance(value, dict) and value and depth < 3:
        for k, v in value.items():
            yield from _flat(f"{label} {str(k).replace('_', ' ')}", v, depth + 1)
    elif isinstance(value, list) and all(not isinstance(x, (dict, list)) for x in value):
        yield label, " ".join(_scalar(x) for x in value) if value else "-"
    elif isinstance(value, (dict, list)):
        yield label, json.dumps(value, separators=(",", ":")) if value else "-"
    else:
        yield label, _scalar(value)


def _check_value_given(field: str, value: str) -> None:
    """A known field that carries a value (all but enable/disable/stop/teach) needs VALUE: an
    empty payload would only be sent to be rejected (an unknown field goes to the daemon)."""
    from vsd.telemetry.setpoints import FIELDS

    spec = next((f for f in FIELDS if f.name == field), None)
    if spec is not None and value == "" and not spec.payload.startswith("empty"):
        raise ClientError(f"vsd set {field} needs a VALUE ({spec.payload}), e.g. vsd set {field} '{spec.example.split('  or ')[0]}'",
                          EXIT_USAGE)


def _check_chunk(text: str, what: str) -> None:
    if not text or any(c in _BAD_CHUNK for c in text):
        raise ClientError(f"{what} must be a single key chunk (no / * ? # $ or spaces), got {text!r}", EXIT_USAGE)


def _text(payload: bytes) -> str:
    return payload.decode("utf-8", "replace").strip()


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _short_zenoh_error(exc: BaseException) -> str:
    text = _one_line(exc)
    cut = text.find(" at /")  # zenoh appends the Rust source location
    return text[:cut] if cut > 0 else text
