"""``vsd router``: a zenoh router from the eclipse-zenoh package, for tests and development.

Production uses ``zenohd`` (or ROS 2's ``rmw_zenohd``) with the same JSON5 config; this is the
same router (zenoh's Rust core in router mode) started from Python, so no separate binary is
needed on a development PC.  It listens on loopback unless told otherwise, with multicast
scouting off, like the daemon.
"""

from __future__ import annotations

import json

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def router_config(listen: list[str], config_file: str = ""):
    """A zenoh.Config in router mode listening on ``listen``; ``config_file`` (JSON5: ACL,
    authentication, TLS) is loaded first and its mode/listen/scouting are overridden."""
    import zenoh

    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def open_router(listen: list[str], config_file: str = ""):
    """An open router session (zenoh.ZError when an endpoint cannot be bound)."""
    import zenoh

    return zenoh.open(router_config(listen, config_file))


class RouterProcess:
    """``vsd router`` as a child process (for the plant benchmark and tests), restartable on the
    same endpoints; its output goes to ``workdir/router<N>.out``.  Stopped by PID."""

    def __init__(self, workdir, listen: list[str], config_file: str = ""):
        from pathlib import Path

        self.workdir, self.listen, self.config_file = Path(workdir), list(listen), str(config_file or "")
        self.proc = None
        self.starts = 0

    def start(self, timeout_s: float = 30.0) -> "RouterProcess":
        """Start it and wait until it listens (RuntimeError if it exits or takes too long)."""
        import subprocess
        import sys
        import time

        argv = [sys.executable, "-P", "-m", "vsd.cli.main", "router"]
        for ep in self.listen:
            argv += ["--listen", ep]
        if self.config_file:
            argv += ["--zenoh-config", self.config_file]
        self.starts += 1
        with open(self.output_path, "wb") as out:
            self.proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         cwd=str(self.workdir))
        deadline = time.monotonic() + timeout_s
        while b"listening on" not in self.output_path.read_bytes():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"vsd router did not start: {self.output()[-1000:]}")
            time.sleep(0.02)
        return self

    @property
    def output_path(self):
        return self.workdir / f"router{self.starts}.out"

    def output(self) -> str:
        return self.output_path.read_text(errors="replace")

    def stop(self) -> None:
        import signal
        import subprocess

        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None
