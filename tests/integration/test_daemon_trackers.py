"""The daemon servos with the other trackers too: ESM on a textured target (vision in a thread
of the daemon, the other hand-off path) and ArUco corners."""

import pytest

from vsd.config import load_config
from vsd.runtime.daemon import Daemon


@pytest.mark.timeout(90)
@pytest.mark.parametrize("kind, tracker, process, port", [
    ("texture", "esm", False, 17471),
    ("aruco", "aruco", True, 17472),
])
def test_daemon_converges_with_tracker(kind, tracker, process, port):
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
