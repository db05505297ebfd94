"""With the Kalman observer the compiled control step still gives the numpy step's command (the
observer's measurement, predicted to now, goes through both the same way)."""

import numpy as np
import pytest

from tests.test_kernels_step import run_pair
from vsd.bench.step import max_relative_difference


@pytest.mark.parametrize("law", ["ibvs", "pbvs", "ptu"])
def test_compiled_step_with_the_observer_gives_the_numpy_command(law):
    ref, fast, modes, rig = run_pair(law, cycles=400, control={"target_motion": "kalman"})
    assert np.any(np.abs(ref) > 1e-6)
    assert all(c.observer is not None and c.observer.accepted > 0 for c in rig.controllers)
    assert max_relative_difference(fast, ref) <= 1e-12
