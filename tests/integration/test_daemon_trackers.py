"""The daemon servos with the other trackers too: ESM on a textured target (vision in a thread
of the daemon, the other hand-off path) and ArUco corners."""

import pytest

from vsd.config import load_config
from vsd.runtime.daemon import Daemon

from tests.net import free_tcp_port


@pytest.mark.timeout(90)
@pytest.mark.parametrize("kind, tracker, process", [
    ("texture", "esm", False),
    ("aruco", "aruco", True),
])
def test_daemon_converges_with_tracker(kind, tracker, process):
    port = free_tcp_port()  # a second copy of the suite may run at the same time
    cfg = load_config(None, {"target": {"kind": kind}, "vision": {"tracker": tracker, "process": process},
                             "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]}})
    d = Daemon(cfg)
    d.start()
    try:
        d.wait(duration_s=25.0, until_converged=True)
    finally:
        d.shutdown()
    s = d.summary()
    assert s["converged"], s
    assert s["final_feature_error_px"] < cfg.control.convergence_px
