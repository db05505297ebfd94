"""Suite-wide hooks."""

import gc


def pytest_sessionfinish(session, exitstatus):
    # Collect cycles holding ruckig (nanobind) objects before interpreter exit, which would
    # otherwise be reported as leaks on stderr.
    gc.collect()
