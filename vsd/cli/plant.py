"""``vsd router`` (a zenoh router for tests and development) and ``vsd list`` (every live
daemon on the plant with its mode, law, feature error and host)."""

from __future__ import annotations

import json
import signal
import sys
import threading

from vsd.cli import client


def add_parser(sub) -> None:
    from vsd.plant.router import DEFAULT_LISTEN

    p = sub.add_parser("router", help="run a zenoh router (eclipse-zenoh in router mode) for a plant of daemons",
                       description="A zenoh router from the eclipse-zenoh package, listening on loopback by "
                                   "default.  Daemons reach it with [zenoh] mode = \"client\" (or \"peer\") and "
                                   "connect = [ENDPOINT]; production uses zenohd or rmw_zenohd with the same "
                                   "JSON5 config (README).  Runs until Ctrl-C / SIGTERM or --duration.")
    p.add_argument("--listen", "-l", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_LISTEN})")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="zenoh JSON5 router config loaded first (access control, authentication, TLS), "
                        "e.g. configs/plant/router-cells-acl.json5")
    p.add_argument("--duration", type=float, default=0.0, metavar="S", help="exit after S seconds (0: run until stopped)")
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("list", parents=[client.connection_options("*", "daemon name or pattern (default '*': all)")],
                       help="list every live vsd daemon reachable through the router (liveliness)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(func=cmd_list)


def cmd_router(args) -> int:
    from vsd.plant.router import DEFAULT_LISTEN, open_router
    from vsd.telemetry.endpoints import endpoint_problem

    listen = args.listen or [DEFAULT_LISTEN]
    for ep in listen:
        problem = endpoint_problem(ep, listen=True)
        if problem is not None:
            print(f"vsd: --listen: {problem}", file=sys.stderr)
            return 2
    if args.duration < 0:
        print("vsd: --duration must be >= 0", file=sys.stderr)
        return 2
    if args.zenoh_config:
        try:
            open(args.zenoh_config, "rb").close()
        except OSError as exc:
            print(f"vsd: --zenoh-config: cannot read {args.zenoh_config}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    try:
        router = open_router(listen, args.zenoh_config or "")
    except Exception as exc:
        text = client._short_zenoh_error(exc)
        print(f"vsd: router: cannot listen on {', '.join(listen)}: {text}", file=sys.stderr)
        return 2 if "config" in text.lower() and "bind" not in text.lower() else 1
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"vsd router {router.info.zid()} listening on {', '.join(listen)}", flush=True)
        stop.wait(args.duration if args.duration > 0 else None)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        router.close()
    return 0


def cmd_list(args) -> int:
    return client._run(args, _list)


def _list(session, args) -> int:
    from vsd.plant.listing import format_rows, live_names, rows, statuses

    names = live_names(session, args.key_name, args.timeout)
    status = statuses(session, args.key_name, args.timeout) if names else {}
    table = rows(names, status)
    if args.json:
        print(json.dumps(table, indent=2))
    elif table:
        print(format_rows(table))
    else:
        print(f"no live vsd daemon matching {args.name!r} at {args.connect}", file=sys.stderr)
        return client.EXIT_NO_DAEMON
    return client.EXIT_OK
