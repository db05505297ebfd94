"""Zenoh endpoint syntax, checked when the config is parsed (before any hardware opens).

An endpoint is ``<protocol>/<address>[?<metadata>][#<config>]`` (zenoh's own grammar), with
``metadata`` and ``config`` lists of ``key=value`` separated by ``;``.  The protocols are those
the installed zenoh opens for unicast: ``tcp``, ``udp``, ``tls``, ``quic``, ``ws`` take
``host:port`` (an IPv4 literal, a bracketed IPv6 literal, or a DNS name; port 1-65535, or 0 to
listen on any free port), ``unixsock-stream`` a socket path.  Whether a name resolves or a port
is free is not syntax: that is found when the session opens.
"""

from __future__ import annotations

import ipaddress
import re

HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
PATH_PROTOCOLS = ("unixsock-stream",)
PROTOCOLS = HOST_PORT_PROTOCOLS + PATH_PROTOCOLS

_DNS_LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)")
_PARAM = re.compile(r"[A-Za-z0-9_.\-]+=[^;=#?]*")


def endpoint_problem(endpoint: str, listen: bool) -> str | None:
    """None when ``endpoint`` is well formed; otherwise what is wrong, in a few words.
    ``listen``: a listen endpoint (port 0 allowed) rather than a connect endpoint."""
    shown = endpoint if len(endpoint) <= 60 else endpoint[:57] + "..."
    if not endpoint or any(c.isspace() or ord(c) < 0x20 or ord(c) == 0x7F for c in endpoint):
        return f"{shown!r}: empty or contains spaces/control characters"
    locator, _, config = endpoint.partition("#")
    locator, _, metadata = locator.partition("?")
    proto, sep, address = locator.partition("/")
    if not sep or not proto or not address:
        return f"{shown!r} is not of the form <protocol>/<address>[?<metadata>][#<config>]"
    if proto not in PROTOCOLS:
        return f"{shown!r}: unknown protocol {proto!r} (known: {', '.join(PROTOCOLS)})"
    for name, params in (("metadata", metadata), ("config", config)):
        if params and not all(_PARAM.fullmatch(p) for p in params.split(";")):
            return f"{shown!r}: {name} must be key=value pairs separated by ';'"
    if proto in PATH_PROTOCOLS:
        return None
    problem = _host_port_problem(address, listen)
    return None if problem is None else f"{shown!r}: {problem}"


def _host_port_problem(address: str, listen: bool) -> str | None:
    host, sep, port = address.rpartition(":")
    if not sep or not host:
        return "the address must be host:port"
    if not port.isdigit() or not port.isascii():
        return f"port {port!r} is not a number"
    lowest = 0 if listen else 1
    if not lowest <= int(port) <= 65535:
        return f"port {int(port)} is outside {lowest}-65535"
    if host.startswith("["):
        if not host.endswith("]"):
            return f"host {host!r}: an IPv6 address is written [addr]"
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            return f"host {host!r} is not an IPv6 address"
        return None
    if ":" in host:
        return f"host {host!r}: an IPv6 address must be in brackets, [addr]:port"
    if re.fullmatch(r"[0-9.]+", host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"host {host!r} is not an IPv4 address"
        return None
    labels = host[:-1].split(".") if host.endswith(".") else host.split(".")
    if len(host) > 253 or not all(_DNS_LABEL.fullmatch(label) for label in labels):
        return f"host {host!r} is not a valid host name"
    return None
