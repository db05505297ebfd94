"""Loopback ports for tests: never a fixed number, so two copies of the suite can run at once."""

import socket


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (the kernel's pick, so two concurrent test
    sessions get different ones; it may be taken again before use, which the kernel makes rare by
    handing out ephemeral ports in turn)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
