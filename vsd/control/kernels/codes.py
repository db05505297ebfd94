"""Status codes of the fused servo command (:mod:`vsd.control.kernels.step`), importable
without numba."""

COMMAND = 0        # ``out`` holds the command
BEHIND_CAMERA = 1  # a predicted point at depth <= 1 mm: no command
LAW_REFUSED = 2    # the law refused its input (the reference raises LawInputError)
NOT_FINITE = 3     # the law ran but its twist is not finite (error and rank are valid)
