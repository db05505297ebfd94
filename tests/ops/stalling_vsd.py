"""Test launcher: ``python -m tests.ops.stalling_vsd <vsd args>`` runs the real ``vsd`` command
line with the daemon's stall debug hook (``Daemon.stall_s``) armed: VSD_TEST_STALL_AT_S seconds
after the control loop first cycles on time (start-up can take seconds on a loaded machine) the
control thread stalls once for VSD_TEST_STALL_S seconds."""

from __future__ import annotations

import os
import sys
import threading
import time


def main() -> int:
    from vsd.cli.main import main as vsd_main
    from vsd.runtime import daemon as daemon_module

    at_s = float(os.environ["VSD_TEST_STALL_AT_S"])
    stall_s = float(os.environ["VSD_TEST_STALL_S"])
    original_start = daemon_module.Daemon.start

    def start(self) -> None:
        original_start(self)

        def arm() -> None:
            deadline = time.monotonic() + 60.0
            while not self.loop_healthy() and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(at_s)
            self.stall_s = stall_s

        threading.Thread(target=arm, name="test-stall", daemon=True).start()

    daemon_module.Daemon.start = start
    return vsd_main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
