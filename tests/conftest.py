"""Suite-wide hooks."""

import gc
import importlib.util
import platform
import sys

import pytest

# Tests that drive the UR arm through ur-rtde.  ur-rtde publishes wheels only for CPython <= 3.12
# on x86-64 Linux, so the `test` extra installs it only there; elsewhere these tests skip with
# the reason instead of failing.  Selected by the fixtures that build a URArm, by node id, or by
# a parameter naming the emulated/real UR (contract and soak tests).
UR_RTDE_FIXTURES = {"arm", "module_arm"}
UR_RTDE_NODES = (
    "tests/ur/test_daemon.py::",
    "tests/ur/test_driver.py::",
    "tests/ur/test_faults.py::",
    "tests/ur/test_fresh_state.py::",
    "tests/ur/test_driver_config.py::test_open_",
    "tests/ur/test_emulator_protocol.py::test_cb3_controller_streams",
    "tests/ur/test_emulator_protocol.py::test_movel_movej_and_stopl",
    "tests/ur/test_emulator_protocol.py::test_servol_mode",
)
UR_RTDE_PARAMS = {"impl": ("ur-emulated", "ur-real"), "robot": ("ur",)}  # parameter name: values


def _needs_ur_rtde(item) -> bool:
    if UR_RTDE_FIXTURES & set(getattr(item, "fixturenames", ())):
        return True
    if item.nodeid.startswith(UR_RTDE_NODES):
        return True
    params = getattr(getattr(item, "callspec", None), "params", {})
    return any(getattr(params[k], "name", params[k]) in values for k, values in UR_RTDE_PARAMS.items()
               if k in params)


def pytest_collection_modifyitems(config, items):
    if importlib.util.find_spec("rtde_control") is not None:
        return
    skip = pytest.mark.skip(reason=(
        f"ur-rtde is not installed (no wheel for CPython {sys.version_info.major}.{sys.version_info.minor} "
        f"on {platform.machine()}; `pip install 'vsd[ur]'` builds it from source, see the README)"))
    for item in items:
        if _needs_ur_rtde(item):
            item.add_marker(skip)


def pytest_sessionfinish(session, exitstatus):
    # Collect cycles holding ruckig (nanobind) objects before interpreter exit, which would
    # otherwise be reported as leaks on stderr.
    gc.collect()
